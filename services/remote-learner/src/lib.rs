//! The learner on another host, the safety loop on the robot. In the robot's learner slot,
//! `learner-proxy` ([`proxy`]) forwards each sample over Zenoh to a learner served by
//! `phototaxis learner serve` ([`serve`]) and sends its answers on as the learner's actions
//! and states; the actuator's fencing and deadlines treat them as any learner's. The two
//! speak the messages of [`link`].

pub mod link;
#[cfg(test)]
mod link_bad_input;
pub mod proxy;
pub mod serve;
