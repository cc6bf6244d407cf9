//! `[sensor]`: how the sensor service calibrates and checks the raw readings, and the
//! faults it injects into the learner's inputs.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Channel {
    Left,
    Forward,
    Right,
}

impl Channel {
    pub fn index(self) -> usize {
        match self {
            Channel::Left => 0,
            Channel::Forward => 1,
            Channel::Right => 2,
        }
    }
}

/// "Channel x gain from episode N": the paper's faulty left sensor is
/// `{ channel = "left", gain = 0.1, from_episode = 1 }` (or 4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultConfig {
    pub channel: Channel,
    pub gain: f64,
    #[serde(default = "one")]
    pub from_episode: u32,
}

fn one() -> u32 {
    1
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Calibration: reading = raw * gain + offset, per channel (left, forward, right).
    pub gain: [f64; 3],
    pub offset: [f64; 3],
    /// A calibrated reading outside [valid_min, valid_max] is invalid.
    pub valid_min: f64,
    pub valid_max: f64,
    /// A channel that repeats the same raw value this many frames in a row is stuck.
    pub stuck_limit: u32,
    /// A frame older than this on arrival is stale (real-time mode only; 0 turns it off).
    pub stale_ms: u64,
    /// Faults injected into the learner's inputs.
    pub faults: Vec<FaultConfig>,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            gain: [1.0; 3],
            offset: [0.0; 3],
            valid_min: 0.0,
            valid_max: 100.0,
            stuck_limit: 50,
            stale_ms: 1000,
            faults: Vec::new(),
        }
    }
}
