//! actuator-service → bridge: motor commands.

use iceoryx2::prelude::*;

/// Wheel speeds to drive for `duration_ms`, valid until `deadline_ns`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("phototaxis::MotorCommand::v2")]
#[repr(C)]
pub struct MotorCommand {
    /// The sequence number of the frame (and action) this command answers.
    pub seq: u64,
    pub stamp_ns: u64,
    /// After this monotonic instant the bridge must not drive on this command.
    pub deadline_ns: u64,
    pub generation: u64,
    /// When the sensor-service published the sample and the learner the action this command
    /// carries out (0 for a stop without an action): the bridge times every hop with them.
    pub sample_stamp_ns: u64,
    pub action_stamp_ns: u64,
    /// Wheel speeds (left, right) in cm/s; positive is forward.
    pub wheel_speed: [f64; 2],
    pub duration_ms: u32,
    /// `MOTOR_*` bits.
    pub flags: u32,
}

/// Stop both motors (speeds are zero).
pub const MOTOR_STOP: u32 = 1 << 0;
/// The stop was commanded by the watchdog's safe stop.
pub const MOTOR_SAFE_STOP: u32 = 1 << 1;
/// The stop was caused by a missing or stale action.
pub const MOTOR_NO_ACTION: u32 = 1 << 2;

impl MotorCommand {
    pub fn is_stop(&self) -> bool {
        self.flags & MOTOR_STOP != 0
    }
}
