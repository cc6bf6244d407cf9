//! learner-service → the learners of its fleet (on this host through the fleet's iceoryx2
//! stream, on other hosts through the gateways): the weights of one round of fleet
//! learning (`[learner.share]`, docs/fleet-learning.md).
//!
//! A learner publishes once per round of a run (`round` = samples answered in the run /
//! `learner.share.every_steps`), and once more with [`FLEET_RUN_DONE`] when its run has
//! ended, so that no peer waits for a round it will never send.

use iceoryx2::prelude::*;

/// Across hosts the gateways carry it as JSON of these fields (serde).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("phototaxis::FleetWeights::v1")]
#[repr(C)]
pub struct FleetWeights {
    pub stamp_ns: u64,
    /// The round of the run these weights end (from 1); 0 with [`FLEET_RUN_DONE`].
    pub round: u64,
    /// Row-major 5x3, like [`super::LearnerState::weights`]: the publisher's weights at the
    /// round's boundary, before it merges the round.
    pub weights: [f64; 15],
    /// The publisher's run (its set's run index: robots of a fleet pair their runs by it).
    pub run: u32,
    /// The publisher's `learner.share.index`.
    pub index: u32,
    /// `FLEET_*` bits.
    pub flags: u32,
    pub reserved: u32,
}

/// The publisher's run has ended: it sends no more rounds of `run`.
pub const FLEET_RUN_DONE: u32 = 1 << 0;
/// A gateway brought the message from another host: a gateway sends it on to no one else.
pub const FLEET_RELAYED: u32 = 1 << 1;

/// The largest weight a round may carry. A learner's weights map light readings (0 to
/// 100) to expected readings, so they stay within a few units; a bound far above that
/// keeps any mean of the fleet's rounds finite (two rounds of 1e308 would sum to infinity).
pub const MAX_FLEET_WEIGHT: f64 = 1e6;

impl FleetWeights {
    /// Why a learner must not merge this (one that came over the network), naming the field.
    pub fn unusable(&self) -> Option<String> {
        self.weights
            .iter()
            .position(|w| !w.is_finite() || w.abs() > MAX_FLEET_WEIGHT)
            .map(|i| {
                format!(
                    "weights[{i}] = {} is not a finite number of magnitude at most {MAX_FLEET_WEIGHT:e}",
                    self.weights[i]
                )
            })
    }
}
