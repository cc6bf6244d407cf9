//! The reference world: arena, lamp, light readings, motion and contacts.
//!
//! Per-step code ([`World::scan`], [`World::drive`], [`World::contact`]) allocates nothing.
//! All randomness comes from one seeded generator, so a seed fixes the whole run.

use phototaxis_types::config::WorldConfig;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

/// Where the robot's axle is and where it faces (degrees, counter-clockwise from +x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub heading_deg: f64,
}

/// What the robot touches after a move.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Contact {
    pub touch_front: bool,
    pub touch_rear: bool,
    /// Left the arena without touching (passed behind the lamp).
    pub out_of_bounds: bool,
}

impl Contact {
    pub fn any(&self) -> bool {
        self.touch_front || self.touch_rear || self.out_of_bounds
    }
}

#[derive(Debug)]
pub struct World {
    config: WorldConfig,
    rng: StdRng,
    pose: Pose,
}

/// Wraps an angle in degrees to (-180, 180].
pub fn wrap_deg(angle: f64) -> f64 {
    let mut a = angle % 360.0;
    if a > 180.0 {
        a -= 360.0;
    } else if a <= -180.0 {
        a += 360.0;
    }
    a
}

impl World {
    /// A world with the robot at the nominal start pose (no placement noise yet).
    pub fn new(config: WorldConfig, seed: u64) -> Self {
        let [x, y, heading_deg] = config.start_pose;
        Self {
            config,
            rng: StdRng::seed_from_u64(seed),
            pose: Pose { x, y, heading_deg },
        }
    }

    pub fn config(&self) -> &WorldConfig {
        &self.config
    }

    pub fn pose(&self) -> Pose {
        self.pose
    }

    /// Moves the lamp (a non-stationary goal).
    pub fn set_lamp(&mut self, position: [f64; 2]) {
        self.config.lamp_position = position;
    }

    pub fn lamp(&self) -> [f64; 2] {
        self.config.lamp_position
    }

    pub fn set_pose(&mut self, pose: Pose) {
        self.pose = pose;
    }

    fn gauss(&mut self, sd: f64) -> f64 {
        if sd == 0.0 {
            return 0.0;
        }
        let z: f64 = self.rng.sample(StandardNormal);
        sd * z
    }

    /// Places the robot at the start pose with the configured placement noise (episode start
    /// and every reset).
    pub fn place_at_start(&mut self) {
        let [x, y, h] = self.config.start_pose;
        let xy = self.config.start_noise_xy_cm;
        let hd = self.config.start_noise_heading_deg;
        self.pose = Pose {
            x: x + self.gauss(xy),
            y: y + self.gauss(xy),
            heading_deg: wrap_deg(h + self.gauss(hd)),
        };
    }

    /// Mean light reading (no noise, unrounded) of a sensor on an axle at (x, y) facing
    /// `direction_deg`.
    pub fn mean_reading(&self, x: f64, y: f64, direction_deg: f64) -> f64 {
        let c = &self.config;
        let l = &c.light;
        let dir = direction_deg.to_radians();
        let sx = x + c.sensor_offset_cm * dir.cos();
        let sy = y + c.sensor_offset_cm * dir.sin();
        let dx = c.lamp_position[0] - sx;
        let dy = c.lamp_position[1] - sy;
        let d = ((dx * dx + dy * dy).sqrt() - c.lamp_radius_cm).max(0.0);
        let phi = wrap_deg(dy.atan2(dx).to_degrees() - direction_deg);
        let g = (-(phi * phi) / (2.0 * l.cone_deg * l.cone_deg)).exp();
        l.ambient
            + l.gain
                * (1.0 + g * l.intensity * l.intensity / (d * d + l.softening_cm * l.softening_cm))
                    .ln()
    }

    /// One noisy, rounded, clamped reading.
    pub fn reading(&mut self, x: f64, y: f64, direction_deg: f64) -> f64 {
        let mu = self.mean_reading(x, y, direction_deg);
        let noise = self.gauss(self.config.light.noise_sd);
        (mu + noise)
            .round()
            .clamp(0.0, self.config.light.max_reading)
    }

    /// The three-reading scan (left, forward, right) at the current pose, then the heading
    /// drift the scan manoeuvre leaves behind.
    pub fn scan(&mut self) -> [f64; 3] {
        let Pose {
            x,
            y,
            heading_deg: h,
        } = self.pose;
        let side = self.config.scan.side_angle_deg;
        let side_noise = self.config.scan.side_angle_noise_deg;
        let left_dir = h + side + self.gauss(side_noise);
        let left = self.reading(x, y, left_dir);
        let forward = self.reading(x, y, h);
        let right_dir = h - side + self.gauss(side_noise);
        let right = self.reading(x, y, right_dir);
        let drift = self.gauss(self.config.scan.heading_drift_deg);
        self.pose.heading_deg = wrap_deg(h + drift);
        [left, forward, right]
    }

    /// Drives the wheels by `travel_cm` (left, right), each with its multiplicative noise.
    pub fn drive(&mut self, travel_cm: [f64; 2]) {
        let noise = self.config.motion.wheel_noise;
        let dl = travel_cm[0] * (1.0 + self.gauss(noise));
        let dr = travel_cm[1] * (1.0 + self.gauss(noise));
        self.apply_wheel_travel(dl, dr);
    }

    /// Noise-free differential-drive kinematics (midpoint heading).
    pub fn apply_wheel_travel(&mut self, dl: f64, dr: f64) {
        let ds = (dl + dr) / 2.0;
        let dtheta = (dr - dl) / self.config.motion.track_cm;
        let h = self.pose.heading_deg.to_radians();
        self.pose.x += ds * (h + dtheta / 2.0).cos();
        self.pose.y += ds * (h + dtheta / 2.0).sin();
        self.pose.heading_deg = wrap_deg(self.pose.heading_deg + dtheta.to_degrees());
    }

    /// Contacts at the current pose. A wall or the lamp presses the front touch sensor when it
    /// lies ahead of the axle, the rear one otherwise.
    pub fn contact(&self) -> Contact {
        let c = &self.config;
        let Pose { x, y, heading_deg } = self.pose;
        let r = c.body_radius_cm;
        let h = heading_deg.to_radians();
        let (hx, hy) = (h.cos(), h.sin());
        let mut contact = Contact::default();
        let mut touch = |towards_x: f64, towards_y: f64| {
            if hx * towards_x + hy * towards_y >= 0.0 {
                contact.touch_front = true;
            } else {
                contact.touch_rear = true;
            }
        };
        if y + r > c.left_wall_y {
            touch(0.0, 1.0);
        }
        if y - r < c.right_wall_y {
            touch(0.0, -1.0);
        }
        if x - r < c.back_wall_x {
            touch(-1.0, 0.0);
        }
        let (lx, ly) = (c.lamp_position[0] - x, c.lamp_position[1] - y);
        if (lx * lx + ly * ly).sqrt() < c.lamp_bump_distance_cm {
            touch(lx, ly);
        }
        if x > c.behind_lamp_x {
            contact.out_of_bounds = true;
        }
        contact
    }
}

#[cfg(test)]
mod tests {
    //! The checks of the reference world's light and motion (docs/paper.md).
    use super::*;

    fn world() -> World {
        World::new(WorldConfig::default(), 7)
    }

    /// Axle x at which the sensor is `d` cm from the lamp's surface on the lamp's axis.
    fn axle_x_at_distance(d: f64) -> f64 {
        121.0 - 3.0 - d - 8.0
    }

    #[test]
    fn on_axis_mean_matches_the_reference_table() {
        let w = world();
        let at = |d: f64| w.mean_reading(axle_x_at_distance(d), 0.0, 0.0);
        assert!((at(110.0) - 60.0).abs() < 0.5, "110 cm: {}", at(110.0));
        assert!((at(50.0) - 67.0).abs() < 0.5, "50 cm: {}", at(50.0));
        assert!((at(15.0) - 78.0).abs() < 0.5, "15 cm: {}", at(15.0));
        assert!((at(12.0) - 80.0).abs() < 0.5, "12 cm: {}", at(12.0));
    }

    /// Distance to the lamp's surface at which the mean reading first reaches 80 when the
    /// sensor looks `off_axis_deg` away from the lamp.
    fn crossing_distance(w: &World, off_axis_deg: f64) -> f64 {
        // The sensor sits on the lamp's -x side, `d` cm from its surface, and looks
        // `off_axis_deg` away from it; the axle is 8 cm behind the sensor.
        let view = (-off_axis_deg).to_radians();
        let mut d = 60.0;
        while d > 0.0 {
            let sensor_x = 121.0 - 3.0 - d;
            let axle_x = sensor_x - 8.0 * view.cos();
            let axle_y = -8.0 * view.sin();
            if w.mean_reading(axle_x, axle_y, -off_axis_deg) >= 80.0 {
                return d;
            }
            d -= 0.01;
        }
        0.0
    }

    #[test]
    fn goal_reading_is_crossed_at_the_reference_distances() {
        let w = world();
        let on_axis = crossing_distance(&w, 0.0);
        assert!((10.0..=14.0).contains(&on_axis), "on axis: {on_axis}");
        let at45 = crossing_distance(&w, 45.0);
        assert!((2.0..=5.0).contains(&at45), "45 degrees: {at45}");
        let at30 = crossing_distance(&w, 30.0);
        assert!((5.0..=9.0).contains(&at30), "30 degrees: {at30}");
    }

    #[test]
    fn facing_away_reads_ambient() {
        let w = world();
        let mu = w.mean_reading(0.0, 0.0, 180.0);
        assert!((mu - 25.0).abs() < 0.5, "{mu}");
    }

    #[test]
    fn start_pose_readings_have_the_papers_spread() {
        let mut w = world();
        let readings: Vec<f64> = (0..150).map(|_| w.reading(0.0, 0.0, 0.0)).collect();
        let mean = readings.iter().sum::<f64>() / 150.0;
        let sd = (readings.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / 149.0).sqrt();
        let min = readings.iter().cloned().fold(f64::MAX, f64::min);
        let max = readings.iter().cloned().fold(f64::MIN, f64::max);
        assert!((mean - 60.0).abs() <= 1.0, "mean {mean}");
        assert!((1.6..=2.5).contains(&sd), "sd {sd}");
        assert!(min >= 50.0 && max <= 70.0, "range {min}..{max}");
        assert!(
            readings.iter().all(|r| r.fract() == 0.0),
            "readings are integers"
        );
    }

    #[test]
    fn mean_action_effects_are_within_five_percent_of_nominal() {
        let actions = [
            ([5.0, 5.0], 5.0, 0.0_f64),
            ([0.0, 4.0], 2.0, 15.0),
            ([4.0, 0.0], 2.0, -15.0),
            ([-5.334, 5.334], 0.0, 40.0),
            ([5.334, -5.334], 0.0, -40.0),
        ];
        for (travel, distance, turn) in actions {
            let mut w = world();
            let n = 4000;
            let (mut sum_d, mut sum_t) = (0.0, 0.0);
            for _ in 0..n {
                w.set_pose(Pose {
                    x: 0.0,
                    y: 0.0,
                    heading_deg: 0.0,
                });
                w.drive(travel);
                let p = w.pose();
                sum_d += (p.x * p.x + p.y * p.y).sqrt();
                sum_t += p.heading_deg;
            }
            let (mean_d, mean_t) = (sum_d / n as f64, sum_t / n as f64);
            if distance > 0.0 {
                assert!(
                    (mean_d - distance).abs() <= 0.05 * distance,
                    "{travel:?}: distance {mean_d}"
                );
            } else {
                assert!(
                    mean_d < 0.5,
                    "{travel:?}: spins on the spot, moved {mean_d}"
                );
            }
            let tolerance = if turn == 0.0 { 0.5 } else { 0.05 * turn.abs() };
            assert!(
                (mean_t - turn).abs() <= tolerance,
                "{travel:?}: turn {mean_t}"
            );
        }
    }

    #[test]
    fn identical_seeds_give_identical_runs() {
        let run = |seed| {
            let mut w = World::new(WorldConfig::default(), seed);
            w.place_at_start();
            let mut out = Vec::new();
            for i in 0..200 {
                out.push(w.scan());
                w.drive([[5.0, 5.0], [0.0, 4.0], [5.334, -5.334]][i % 3]);
            }
            (out, w.pose())
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    #[test]
    fn contacts_follow_the_reset_rules() {
        let mut w = world();
        let mut at = |x, y, h| {
            w.set_pose(Pose {
                x,
                y,
                heading_deg: h,
            });
            w.contact()
        };
        assert!(!at(0.0, 0.0, 0.0).any());
        assert!(at(0.0, 73.0, 90.0).touch_front, "left wall ahead");
        assert!(at(0.0, 73.0, -90.0).touch_rear, "left wall behind");
        assert!(at(0.0, -33.0, -90.0).touch_front, "right wall");
        assert!(at(-43.0, 0.0, 0.0).touch_rear, "back wall behind");
        assert!(at(111.0, 0.0, 0.0).touch_front, "bumped the lamp");
        assert!(at(122.0, 30.0, 0.0).out_of_bounds, "behind the lamp");
    }

    #[test]
    fn placement_noise_has_the_configured_spread() {
        let mut w = world();
        let n = 3000;
        let poses: Vec<Pose> = (0..n)
            .map(|_| {
                w.place_at_start();
                w.pose()
            })
            .collect();
        let sd = |f: &dyn Fn(&Pose) -> f64| {
            (poses.iter().map(|p| f(p).powi(2)).sum::<f64>() / n as f64).sqrt()
        };
        assert!((sd(&|p| p.x) - 1.0).abs() < 0.1);
        assert!((sd(&|p| p.y) - 1.0).abs() < 0.1);
        assert!((sd(&|p| p.heading_deg) - 3.0).abs() < 0.3);
    }
}
