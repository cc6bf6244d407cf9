//! `[world]`: the simulated reference world the sim bridge steps (arena, lamp, light model,
//! scan and motion); its defaults are the paper's numbers.

use serde::{Deserialize, Serialize};

/// The simulated arena, light and motion (cm, degrees, readings 0..100; left = +y).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldConfig {
    /// Start pose: x, y, heading.
    pub start_pose: [f64; 3],
    pub start_noise_xy_cm: f64,
    pub start_noise_heading_deg: f64,
    pub lamp_position: [f64; 2],
    /// A non-stationary goal: the lamp moves to another place from an episode on.
    pub lamp_moves: Option<LampMove>,
    pub lamp_radius_cm: f64,
    /// Distance of the light sensor ahead of the axle.
    pub sensor_offset_cm: f64,
    pub body_radius_cm: f64,
    /// Walls: y of the left wall, y of the right wall, x of the back wall.
    pub left_wall_y: f64,
    pub right_wall_y: f64,
    pub back_wall_x: f64,
    /// An axle x beyond this means the robot passed behind the lamp.
    pub behind_lamp_x: f64,
    /// An axle closer than this to the lamp centre bumped the lamp.
    pub lamp_bump_distance_cm: f64,
    pub light: LightConfig,
    pub scan: ScanConfig,
    pub motion: MotionConfig,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            start_pose: [0.0, 0.0, 0.0],
            start_noise_xy_cm: 1.0,
            start_noise_heading_deg: 3.0,
            lamp_position: [121.0, 0.0],
            lamp_moves: None,
            lamp_radius_cm: 3.0,
            sensor_offset_cm: 8.0,
            body_radius_cm: 8.0,
            left_wall_y: 80.0,
            right_wall_y: -40.0,
            back_wall_x: -50.0,
            behind_lamp_x: 121.0,
            lamp_bump_distance_cm: 11.0,
            light: LightConfig::default(),
            scan: ScanConfig::default(),
            motion: MotionConfig::default(),
        }
    }
}

/// The lamp moves to `position` at the start of episode `from_episode`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LampMove {
    pub from_episode: u32,
    pub position: [f64; 2],
}

/// `mu = ambient + gain * ln(1 + g * intensity^2 / (d^2 + softening^2))`,
/// `g = exp(-phi^2 / (2 * cone^2))`, reading = clamp(round(mu + N(0, noise^2)), 0, 100).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LightConfig {
    pub ambient: f64,
    pub gain: f64,
    pub intensity: f64,
    pub softening_cm: f64,
    pub cone_deg: f64,
    pub noise_sd: f64,
    pub max_reading: f64,
}

impl Default for LightConfig {
    fn default() -> Self {
        Self {
            ambient: 25.0,
            gain: 4.5,
            intensity: 5370.0,
            softening_cm: 2.0,
            cone_deg: 20.0,
            noise_sd: 2.0,
            max_reading: 100.0,
        }
    }
}

/// The three-reading scan: left and right readings off the heading, then a heading drift.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScanConfig {
    pub side_angle_deg: f64,
    pub side_angle_noise_deg: f64,
    pub heading_drift_deg: f64,
}

impl Default for ScanConfig {
    fn default() -> Self {
        Self {
            side_angle_deg: 15.0,
            side_angle_noise_deg: 3.0,
            heading_drift_deg: 2.0,
        }
    }
}

/// Differential drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionConfig {
    pub track_cm: f64,
    /// Each wheel's travel is multiplied by (1 + N(0, wheel_noise^2)).
    pub wheel_noise: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            track_cm: 15.28,
            wheel_noise: 0.1,
        }
    }
}
