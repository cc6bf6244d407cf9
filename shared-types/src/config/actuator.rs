//! `[actuator]`: what each action makes the wheels do, and how long a motor command
//! stays valid.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorConfig {
    /// Duration of one action.
    pub action_ms: u64,
    /// Wheel travel (left, right) in cm per action, in action order: forward, turn left,
    /// turn right, spin left, spin right.
    pub wheel_travel_cm: [[f64; 2]; 5],
    /// Commanded wheel speeds are clamped to this magnitude.
    pub max_wheel_speed_cm_s: f64,
    /// Real-time mode: without a fresh action for this long the motors are stopped
    /// (0: two control periods, rounded up to whole ms).
    pub action_timeout_ms: u64,
    /// A motor command is valid this long after the action it starts (0: twice the action).
    pub command_validity_ms: u64,
}

impl Default for ActuatorConfig {
    fn default() -> Self {
        Self {
            action_ms: 450,
            wheel_travel_cm: [
                [5.0, 5.0],
                [0.0, 4.0],
                [4.0, 0.0],
                [-5.334, 5.334],
                [5.334, -5.334],
            ],
            max_wheel_speed_cm_s: 25.0,
            action_timeout_ms: 0,
            command_validity_ms: 0,
        }
    }
}
