//! A robot on Zenoh. The `zenoh-gateway` process ([`gateway`]) publishes a robot's streams
//! under `phototaxis/<robot>/<stream>`, holds its liveliness token, answers its `status`
//! and `config` queries and takes remote commands ([`commands`]); [`remote`] is the other
//! side, the verbs of `phototaxis --zenoh ENDPOINT` on another host. [`session`] opens
//! both kinds of session and refuses an endpoint off loopback without TLS or
//! user/password; [`keys`] names every key; [`fleet`] makes a fleet's keys and configs;
//! [`ros2`] is the robot as a ROS 2 node (`[zenoh.ros2]`); [`learning`] carries the rounds
//! of fleet learning between hosts (`[learner.share]`).

pub mod commands;
#[cfg(test)]
mod commands_bad_input;
pub mod fleet;
pub mod gateway;
pub mod keys;
pub mod learning;
pub mod remote;
#[cfg(test)]
mod remote_bad_input;
pub mod ros2;
pub mod session;
