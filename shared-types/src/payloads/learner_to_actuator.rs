//! learner-service → actuator-service: the action chosen on a sample.

use iceoryx2::prelude::*;

/// The learner's answer to sample `seq`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("phototaxis::Action::v1")]
#[repr(C)]
pub struct Action {
    /// The sequence number of the sample this action answers.
    pub seq: u64,
    pub stamp_ns: u64,
    pub sample_stamp_ns: u64,
    /// The learner generation that chose it; the actuator obeys only the highest it accepted.
    pub generation: u64,
    /// Index into the action table (0..5), or [`ACTION_STOP`].
    pub action: u32,
    /// `ACTION_*` bits.
    pub flags: u32,
}

/// No motion: the learner had no valid input to act on.
pub const ACTION_STOP: u32 = u32::MAX;
/// The action was an exploration step, not the greedy choice.
pub const ACTION_EXPLORED: u32 = 1 << 0;

/// Number of actions of the paper's robot.
pub const ACTION_COUNT: usize = 5;
/// Names of the actions, in table order.
pub const ACTION_NAMES: [&str; ACTION_COUNT] = [
    "forward",
    "turn-left",
    "turn-right",
    "spin-left",
    "spin-right",
];
