//! Names of robots, processes, streams and iceoryx2 services.
//!
//! Every service name is built by [`service_name`] and every node name by [`node_name`]; no
//! other code formats them. A robot name is restricted to `[A-Za-z0-9-]` so that the iceoryx2
//! file prefix built from it (`px_<robot>_`) can never be the prefix of another robot's.

use std::fmt;
use std::str::FromStr;

/// Longest robot name accepted (keeps service and file names well inside iceoryx2's limits).
pub const MAX_ROBOT_NAME_LEN: usize = 48;

/// Checks a robot name; the error says what is wrong with it.
pub fn validate_robot_name(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("robot name is empty".into());
    }
    if name.len() > MAX_ROBOT_NAME_LEN {
        return Err(format!(
            "robot name {name:?} is {} characters long, at most {MAX_ROBOT_NAME_LEN} are allowed",
            name.len()
        ));
    }
    if let Some(bad) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '-'))
    {
        return Err(format!(
            "robot name {name:?} contains {bad:?}; only letters, digits and '-' are allowed"
        ));
    }
    Ok(())
}

/// The processes of one robot's service set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u32)]
pub enum Role {
    Bridge = 1,
    Sensor = 2,
    Learner = 3,
    Actuator = 4,
    Watchdog = 5,
    Launcher = 6,
}

impl Role {
    /// Every role, the launcher included.
    pub const ALL: [Role; 6] = [
        Role::Bridge,
        Role::Sensor,
        Role::Learner,
        Role::Actuator,
        Role::Watchdog,
        Role::Launcher,
    ];

    /// The five processes the launcher starts, in start order (consumers before producers).
    pub const SERVICE_SET: [Role; 5] = [
        Role::Watchdog,
        Role::Actuator,
        Role::Learner,
        Role::Sensor,
        Role::Bridge,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Role::Bridge => "bridge",
            Role::Sensor => "sensor",
            Role::Learner => "learner",
            Role::Actuator => "actuator",
            Role::Watchdog => "watchdog",
            Role::Launcher => "launcher",
        }
    }

    pub fn from_u32(value: u32) -> Option<Role> {
        Self::ALL.into_iter().find(|r| *r as u32 == value)
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Role {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Role::ALL
            .into_iter()
            .find(|r| r.as_str() == s)
            .ok_or_else(|| {
                format!(
                    "unknown process {s:?}; expected bridge, sensor, learner, actuator or watchdog"
                )
            })
    }
}

/// The streams of one robot, each an iceoryx2 publish-subscribe service plus an event service
/// of the same name that wakes its subscribers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stream {
    /// bridge → sensor: raw frames.
    Frame,
    /// sensor → learner, watchdog: validated, calibrated samples.
    Sample,
    /// learner → actuator: chosen actions.
    Action,
    /// actuator → bridge: motor commands.
    Motor,
    /// watchdog → actuator, bridge: safe-stop state.
    Safety,
    /// watchdog → bridge (and anyone): the episode verdict on every sample.
    Episode,
    /// watchdog → launcher: one summary per finished episode.
    Summary,
    /// learner → anyone: weights and counters.
    LearnerState,
    /// launcher → every process: run commands.
    Control,
    /// every process → launcher: ready / stopping reports.
    Lifecycle,
    /// launcher → anyone: the set's process table.
    Status,
    /// learner ↔ learner: hand-over requests and final states.
    Handover,
    /// tool → launcher: administrative requests.
    AdminRequest,
    /// learner ↔ the learners of its fleet: one round's weights (`[learner.share]`); its
    /// "robot" is the fleet.
    FleetLearning,
    /// launcher → tool: their replies.
    AdminReply,
}

impl Stream {
    pub fn as_str(self) -> &'static str {
        match self {
            Stream::Frame => "frame",
            Stream::Sample => "sample",
            Stream::Action => "action",
            Stream::Motor => "motor",
            Stream::Safety => "safety",
            Stream::Episode => "episode",
            Stream::Summary => "summary",
            Stream::LearnerState => "learner-state",
            Stream::Control => "control",
            Stream::Lifecycle => "lifecycle",
            Stream::Status => "status",
            Stream::Handover => "handover",
            Stream::AdminRequest => "admin-request",
            Stream::AdminReply => "admin-reply",
            Stream::FleetLearning => "fleet-learning",
        }
    }
}

/// The iceoryx2 service name of `stream` for `robot`.
pub fn service_name(robot: &str, stream: Stream) -> String {
    format!("phototaxis/{robot}/{}", stream.as_str())
}

/// The shared-memory object (`shm_open` name) that counts the samples sent on `stream` of
/// `robot`: it starts with the robot's file prefix, so it goes with the robot's other files.
pub fn send_count_name(prefix: &str, robot: &str, stream: Stream) -> String {
    format!("/{prefix}{robot}_{}.sent", stream.as_str())
}

/// The iceoryx2 node name of `role` for `robot`.
pub fn node_name(robot: &str, role: Role) -> String {
    format!("phototaxis/{robot}/{}", role.as_str())
}

/// The iceoryx2 file prefix of `robot`: every shared-memory file of the robot starts with it.
pub fn default_prefix(robot: &str) -> String {
    format!("px_{robot}_")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_names_are_checked() {
        assert!(validate_robot_name("robot-1").is_ok());
        assert!(validate_robot_name("").is_err());
        assert!(validate_robot_name("a_b").unwrap_err().contains("'_'"));
        assert!(validate_robot_name(&"x".repeat(49)).is_err());
    }

    #[test]
    fn prefixes_of_different_robots_never_nest() {
        // '_' ends every prefix and cannot occur in a robot name.
        let a = default_prefix("a");
        let ab = default_prefix("a-b");
        assert!(!ab.starts_with(&a));
    }

    #[test]
    fn service_names_carry_robot_and_stream() {
        assert_eq!(service_name("r1", Stream::Frame), "phototaxis/r1/frame");
        assert_eq!(node_name("r1", Role::Sensor), "phototaxis/r1/sensor");
        assert_eq!("learner".parse::<Role>().unwrap(), Role::Learner);
    }
}
