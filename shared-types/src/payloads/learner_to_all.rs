//! learner-service → anyone: the learner's state, for monitoring, checkpoints and hand-over.

use iceoryx2::prelude::*;

/// Weights and counters of one learner generation.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("phototaxis::LearnerState::v4")]
#[repr(C)]
pub struct LearnerState {
    pub generation: u64,
    pub stamp_ns: u64,
    /// The sequence number of the last sample answered.
    pub last_answered_seq: u64,
    /// NLMS updates applied so far.
    pub updates: u64,
    /// Actions chosen so far, and how many of them were exploration.
    pub decisions: u64,
    pub explorations: u64,
    /// Row-major 5x3 weights: row = action, column = input (left, forward, right).
    pub weights: [f64; 15],
    /// Inputs of the pending transition (chosen on, not yet learned from).
    pub pending_inputs: [f64; 3],
    /// The exploration generator (ChaCha12): its 32-byte seed, little-endian words...
    pub rng_seed: [u32; 8],
    /// ...and its position in the stream (a u128, low word first), so a learner restored
    /// from this state draws exactly what this one would have drawn next.
    pub rng_word_pos: [u32; 4],
    /// Action of the pending transition, or `u32::MAX` when nothing is pending.
    pub pending_action: u32,
    /// `LEARNER_*` bits.
    pub flags: u32,
    /// The run of the set these weights were learned in (a new run starts fresh).
    pub run: u32,
    pub reserved: u32,
}

/// This is the learner's last state: it handed over to its successor and ended.
pub const LEARNER_HANDED_OVER: u32 = 1 << 0;
