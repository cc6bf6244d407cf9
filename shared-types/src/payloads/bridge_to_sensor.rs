//! bridge → sensor-service: one raw frame per step.

use iceoryx2::prelude::*;

/// Three raw light readings and the contact state, as the robot (or the simulation) saw them.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize)]
#[type_name("phototaxis::RawFrame::v2")]
#[repr(C)]
pub struct RawFrame {
    /// Step number, from 0, counting on across the set's runs; every answer downstream
    /// carries it.
    pub seq: u64,
    pub stamp_ns: u64,
    /// Light readings (left, forward, right), 0..100 for a healthy sensor.
    pub light: [f64; 3],
    /// Where the bridge believes the robot is (x cm, y cm, heading degrees); NaN if unknown.
    pub pose: [f64; 3],
    /// The episode this frame belongs to, from the watchdog's verdicts (1-based).
    pub episode: u32,
    /// `FRAME_*` bits.
    pub flags: u32,
    /// The run of the set this frame belongs to (0-based, see `run.runs`).
    pub run: u32,
    pub reserved: u32,
}

/// The robot was (re)placed at the start pose before this frame: it does not follow an action.
pub const FRAME_PLACED: u32 = 1 << 0;
/// No motor command was executed before this frame (stopped or missing): no action preceded it.
pub const FRAME_IDLE: u32 = 1 << 1;
/// A front touch sensor is pressed.
pub const FRAME_TOUCH_FRONT: u32 = 1 << 2;
/// A rear touch sensor is pressed.
pub const FRAME_TOUCH_REAR: u32 = 1 << 3;
/// The robot left the arena without touching anything (e.g. passed behind the lamp).
pub const FRAME_OUT_OF_BOUNDS: u32 = 1 << 4;

impl RawFrame {
    /// True when the frame is the outcome of an executed action (something to learn from).
    pub fn follows_action(&self) -> bool {
        self.flags & (FRAME_PLACED | FRAME_IDLE) == 0
    }
}
