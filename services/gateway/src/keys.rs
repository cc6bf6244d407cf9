//! The key expressions of a robot on Zenoh: every key starts with `phototaxis/<robot>/`, so
//! an access-control rule on that prefix covers everything the robot publishes and answers.

use phototaxis_types::names::Stream;

/// The streams a gateway publishes: what a recording holds, so a recording made from
/// them (`record --zenoh`) has every channel a local one has.
pub use phototaxis_recording::session::RECORDED as PUBLISHED;

/// The remote commands, each a queryable `phototaxis/<robot>/cmd/<verb>`.
pub const VERBS: [&str; 3] = ["stop", "resume", "swap-learner"];

pub fn stream(robot: &str, stream: Stream) -> String {
    format!("phototaxis/{robot}/{}", stream.as_str())
}

/// The liveliness token a robot's gateway holds while it runs.
pub fn alive(robot: &str) -> String {
    format!("phototaxis/{robot}/alive")
}

/// Every robot's liveliness token.
pub const ALL_ALIVE: &str = "phototaxis/*/alive";

pub fn status(robot: &str) -> String {
    format!("phototaxis/{robot}/status")
}

pub fn config(robot: &str) -> String {
    format!("phototaxis/{robot}/config")
}

pub fn command(robot: &str, verb: &str) -> String {
    format!("phototaxis/{robot}/cmd/{verb}")
}

/// The robot a key belongs to (`phototaxis/<robot>/...`).
pub fn robot_of(key: &str) -> Option<&str> {
    let mut parts = key.split('/');
    (parts.next() == Some("phototaxis"))
        .then(|| parts.next())
        .flatten()
        .filter(|r| !r.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_carry_the_robot_first() {
        assert_eq!(
            stream("r1", Stream::LearnerState),
            "phototaxis/r1/learner-state"
        );
        assert_eq!(command("r1", "stop"), "phototaxis/r1/cmd/stop");
        assert_eq!(robot_of(&alive("r-2")), Some("r-2"));
        assert_eq!(robot_of("other/r1/alive"), None);
    }
}
