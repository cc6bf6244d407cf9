//! Validation of a [`RobotConfig`]: every value a process relies on is checked once, when the
//! config is read, so a bad file stops the launcher with the field and value named instead of
//! a process failing later.

use std::fmt;

use super::{
    ActuatorConfig, BridgeConfig, BridgeKind, Clock, IpcConfig, LearnerConfig, RobotConfig,
    RunConfig, SensorConfig, SupervisorConfig, WatchdogConfig, WorldConfig, ZenohConfig,
    MAX_IN_FLIGHT, MAX_PERIOD_MS, MIN_PERIOD_MS,
};
use crate::names;
use crate::payloads::CHANNEL_NAMES;

/// A field whose value is not acceptable.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub field: String,
    pub value: String,
    pub reason: String,
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "field `{}` = {}: {}",
            self.field, self.value, self.reason
        )
    }
}

fn field_error(field: &str, value: impl fmt::Display, reason: &str) -> FieldError {
    FieldError {
        field: field.into(),
        value: value.to_string(),
        reason: reason.into(),
    }
}

pub(super) fn check(
    ok: bool,
    field: &str,
    value: impl fmt::Display,
    reason: &str,
) -> Result<(), FieldError> {
    if ok {
        Ok(())
    } else {
        Err(field_error(field, value, reason))
    }
}

/// Keys of a per-process table (`table.<name>`) must name a process of the set.
fn check_process_names<'a>(
    table: &str,
    names: impl Iterator<Item = &'a String>,
) -> Result<(), FieldError> {
    for name in names {
        let ok = name
            .parse::<crate::Role>()
            .is_ok_and(|r| r != crate::Role::Launcher);
        check(
            ok,
            &format!("{table}.{name}"),
            format!("{name:?}"),
            "not a process of the set (bridge, sensor, learner, actuator, watchdog)",
        )?;
    }
    Ok(())
}

fn finite_positive(field: &str, value: f64) -> Result<(), FieldError> {
    check(
        value.is_finite() && value > 0.0,
        field,
        value,
        "must be a finite number above 0",
    )
}

fn finite(field: &str, value: f64) -> Result<(), FieldError> {
    check(value.is_finite(), field, value, "must be a finite number")
}

fn non_negative(field: &str, value: f64) -> Result<(), FieldError> {
    check(
        value.is_finite() && value >= 0.0,
        field,
        value,
        "must be a finite number, 0 or above",
    )
}

/// The longest wait of any kind a config may ask for, in seconds: a day.
pub const MAX_WAIT_S: u64 = 86_400;

impl RobotConfig {
    /// Checks every value a process relies on.
    ///
    /// Only the first bad field is reported, so the order of the checks decides which one a
    /// file with several mistakes is rejected for; it follows the file's sections.
    pub fn validate(&self) -> Result<(), FieldError> {
        validate_robot(&self.robot)?;
        validate_run(&self.run)?;
        validate_world(&self.world)?;
        validate_sensor(&self.sensor)?;
        validate_learner(&self.learner)?;
        self.learner.share.validate(
            self.run.clock,
            self.learner.placement == super::Placement::Local && self.learner.python.is_none(),
            self.watchdog.lockstep_stale_ms,
        )?;
        super::learner::validate_named(&self.learners)?;
        validate_actuator(&self.actuator)?;
        validate_watchdog(&self.watchdog, &self.run)?;
        validate_supervisor(&self.supervisor, self.sample_stale_ms())?;
        check_process_names("ipc.wait_overrides", self.ipc.wait_overrides.keys())?;
        validate_bridge(&self.bridge, &self.run)?;
        validate_ipc(&self.ipc)?;
        if let Some(zenoh) = &self.zenoh {
            validate_zenoh(zenoh)?;
            if let Some(ros2) = &zenoh.ros2 {
                ros2.validate(&self.robot)?;
            }
        }
        self.validate_waits()?;
        self.validate_placement()
    }

    /// Every timeout, period and window of the config is at most [`MAX_WAIT_S`]: each
    /// becomes a deadline (a clock reading plus the wait) in some process, and one far
    /// enough in the future overflows the clock.
    fn validate_waits(&self) -> Result<(), FieldError> {
        let (a, b, l, s) = (
            &self.actuator,
            &self.bridge,
            &self.learner,
            &self.supervisor,
        );
        let w = &self.watchdog;
        let max_ms = MAX_WAIT_S * 1000;
        for (field, ms) in [
            ("run.lockstep_resend_ms", self.run.lockstep_resend_ms),
            ("sensor.stale_ms", self.sensor.stale_ms),
            ("learner.handover_timeout_ms", l.handover_timeout_ms),
            ("learner.remote_fallback_ms", l.remote_fallback_ms),
            ("actuator.action_ms", a.action_ms),
            ("actuator.action_timeout_ms", a.action_timeout_ms),
            ("actuator.command_validity_ms", a.command_validity_ms),
            ("watchdog.lockstep_stale_ms", w.lockstep_stale_ms),
            ("watchdog.liveness_check_ms", w.liveness_check_ms),
            ("supervisor.backoff_initial_ms", s.backoff_initial_ms),
            ("supervisor.backoff_max_ms", s.backoff_max_ms),
            ("supervisor.hang_timeout_ms", s.hang_timeout_ms),
            ("bridge.connect_timeout_ms", b.connect_timeout_ms),
            ("bridge.reply_timeout_ms", b.reply_timeout_ms),
            ("bridge.reconnect_max_ms", b.reconnect_max_ms),
            ("bridge.link_quiet_ms", b.link_quiet_ms),
        ] {
            check(
                ms <= max_ms,
                field,
                ms,
                &format!("must be at most {max_ms} ms (a day)"),
            )?;
        }
        for (field, seconds) in [
            ("supervisor.window_s", s.window_s),
            ("bridge.place_timeout_s", b.place_timeout_s),
        ] {
            check(
                seconds <= MAX_WAIT_S,
                field,
                seconds,
                &format!("must be at most {MAX_WAIT_S} s (a day)"),
            )?;
        }
        Ok(())
    }

    /// A remote learner is reached through the robot's gateway, and must be given up (or
    /// not) before the launcher takes its silent proxy for hung.
    fn validate_placement(&self) -> Result<(), FieldError> {
        let l = &self.learner;
        if l.placement != super::Placement::Remote {
            return Ok(());
        }
        check(
            self.zenoh.is_some(),
            "learner.placement",
            "\"remote\"",
            "a remote learner is reached over Zenoh: the config needs a [zenoh] section",
        )?;
        let hang_ms = self.hang_timeout_ms();
        check(
            l.remote_fallback_ms < hang_ms,
            "learner.remote_fallback_ms",
            l.remote_fallback_ms,
            &format!(
                "must be below the learner's hang timeout ({hang_ms} ms), or the launcher \
                 kills the proxy before it falls back"
            ),
        )
    }
}

fn validate_robot(robot: &str) -> Result<(), FieldError> {
    names::validate_robot_name(robot).map_err(|reason| FieldError {
        field: "robot".into(),
        value: format!("{robot:?}"),
        reason,
    })
}

fn validate_run(run: &RunConfig) -> Result<(), FieldError> {
    check(
        run.episodes >= 1,
        "run.episodes",
        run.episodes,
        "must be at least 1",
    )?;
    check(run.runs >= 1, "run.runs", run.runs, "must be at least 1")?;
    check(
        (1..=MAX_IN_FLIGHT).contains(&run.in_flight),
        "run.in_flight",
        run.in_flight,
        &format!("must be 1 to {MAX_IN_FLIGHT} (the lockstep streams hold that many samples)"),
    )?;
    check(
        (MIN_PERIOD_MS..=MAX_PERIOD_MS).contains(&run.period_ms),
        "run.period_ms",
        run.period_ms,
        &format!(
            "must be a number of ms from {MIN_PERIOD_MS} ({} us) to {MAX_PERIOD_MS} (an hour)",
            MIN_PERIOD_MS * 1e3
        ),
    )?;
    check(
        run.max_steps_per_episode >= 1,
        "run.max_steps_per_episode",
        run.max_steps_per_episode,
        "must be at least 1",
    )
}

fn validate_world(w: &WorldConfig) -> Result<(), FieldError> {
    for (i, v) in w.start_pose.iter().enumerate() {
        finite(&format!("world.start_pose[{i}]"), *v)?;
    }
    non_negative("world.start_noise_xy_cm", w.start_noise_xy_cm)?;
    non_negative("world.start_noise_heading_deg", w.start_noise_heading_deg)?;
    finite("world.lamp_position[0]", w.lamp_position[0])?;
    finite("world.lamp_position[1]", w.lamp_position[1])?;
    if let Some(m) = &w.lamp_moves {
        finite("world.lamp_moves.position[0]", m.position[0])?;
        finite("world.lamp_moves.position[1]", m.position[1])?;
        check(
            m.from_episode >= 2,
            "world.lamp_moves.from_episode",
            m.from_episode,
            "must be at least 2",
        )?;
    }
    non_negative("world.lamp_radius_cm", w.lamp_radius_cm)?;
    non_negative("world.sensor_offset_cm", w.sensor_offset_cm)?;
    non_negative("world.body_radius_cm", w.body_radius_cm)?;
    for (field, v) in [
        ("world.left_wall_y", w.left_wall_y),
        ("world.right_wall_y", w.right_wall_y),
        ("world.back_wall_x", w.back_wall_x),
        ("world.behind_lamp_x", w.behind_lamp_x),
    ] {
        finite(field, v)?;
    }
    check(
        w.left_wall_y > w.right_wall_y,
        "world.left_wall_y",
        w.left_wall_y,
        "must be above world.right_wall_y",
    )?;
    non_negative("world.lamp_bump_distance_cm", w.lamp_bump_distance_cm)?;
    finite("world.light.ambient", w.light.ambient)?;
    non_negative("world.light.gain", w.light.gain)?;
    non_negative("world.light.intensity", w.light.intensity)?;
    finite_positive("world.light.softening_cm", w.light.softening_cm)?;
    finite_positive("world.light.cone_deg", w.light.cone_deg)?;
    non_negative("world.light.noise_sd", w.light.noise_sd)?;
    finite_positive("world.light.max_reading", w.light.max_reading)?;
    finite("world.scan.side_angle_deg", w.scan.side_angle_deg)?;
    non_negative(
        "world.scan.side_angle_noise_deg",
        w.scan.side_angle_noise_deg,
    )?;
    non_negative("world.scan.heading_drift_deg", w.scan.heading_drift_deg)?;
    finite_positive("world.motion.track_cm", w.motion.track_cm)?;
    non_negative("world.motion.wheel_noise", w.motion.wheel_noise)
}

fn validate_sensor(s: &SensorConfig) -> Result<(), FieldError> {
    for i in 0..3 {
        finite(&format!("sensor.gain[{i}]"), s.gain[i])?;
        finite(&format!("sensor.offset[{i}]"), s.offset[i])?;
    }
    finite("sensor.valid_min", s.valid_min)?;
    finite("sensor.valid_max", s.valid_max)?;
    check(
        s.valid_max > s.valid_min,
        "sensor.valid_max",
        s.valid_max,
        "must be above sensor.valid_min",
    )?;
    check(
        s.stuck_limit >= 2,
        "sensor.stuck_limit",
        s.stuck_limit,
        "must be at least 2",
    )?;
    for (i, fault) in s.faults.iter().enumerate() {
        check(
            fault.gain.is_finite(),
            &format!("sensor.faults[{i}].gain"),
            fault.gain,
            "must be a finite number",
        )?;
        check(
            fault.from_episode >= 1,
            &format!("sensor.faults[{i}].from_episode"),
            fault.from_episode,
            "episodes count from 1",
        )?;
        let _ = CHANNEL_NAMES[fault.channel.index()];
    }
    Ok(())
}

fn validate_learner(l: &LearnerConfig) -> Result<(), FieldError> {
    check(
        l.alpha.is_finite() && l.alpha > 0.0 && l.alpha < 2.0,
        "learner.alpha",
        l.alpha,
        "NLMS is stable only for 0 < alpha < 2",
    )?;
    check(
        (0.0..=1.0).contains(&l.epsilon),
        "learner.epsilon",
        l.epsilon,
        "must be between 0 and 1",
    )?;
    // The softmax policy divides by it: 0 or NaN would make every choice NaN.
    finite_positive("learner.tau", l.tau)?;
    check(
        l.generation >= 1,
        "learner.generation",
        l.generation,
        "must be at least 1",
    )?;
    check(
        l.state_every_steps >= 1,
        "learner.state_every_steps",
        l.state_every_steps,
        "must be at least 1",
    )?;
    if let Some(spec) = &l.python {
        super::learner::check_python("learner.python", spec)?;
    }
    super::learner::validate_algorithm(l)
}

fn validate_actuator(a: &ActuatorConfig) -> Result<(), FieldError> {
    check(
        a.action_ms >= 1,
        "actuator.action_ms",
        a.action_ms,
        "must be at least 1",
    )?;
    finite_positive("actuator.max_wheel_speed_cm_s", a.max_wheel_speed_cm_s)?;
    for (i, travel) in a.wheel_travel_cm.iter().enumerate() {
        for (j, v) in travel.iter().enumerate() {
            finite(&format!("actuator.wheel_travel_cm[{i}][{j}]"), *v)?;
        }
    }
    Ok(())
}

/// With `run.lockstep_resend_ms`: like the watchdog's stale limits, it times a lockstep
/// stream that has gone silent.
fn validate_watchdog(wd: &WatchdogConfig, run: &RunConfig) -> Result<(), FieldError> {
    finite("watchdog.goal_reading", wd.goal_reading)?;
    check(
        wd.lockstep_stale_ms >= 10,
        "watchdog.lockstep_stale_ms",
        wd.lockstep_stale_ms,
        "must be at least 10",
    )?;
    check(
        wd.realtime_stale_periods >= 1,
        "watchdog.realtime_stale_periods",
        wd.realtime_stale_periods,
        "must be at least 1",
    )?;
    check(
        wd.liveness_check_ms >= 1,
        "watchdog.liveness_check_ms",
        wd.liveness_check_ms,
        "must be at least 1",
    )?;
    check(
        run.lockstep_resend_ms >= 1,
        "run.lockstep_resend_ms",
        run.lockstep_resend_ms,
        "must be at least 1",
    )
}

/// With the sample deadline: a process is taken for hung only after the watchdog's safe
/// stop.
fn validate_supervisor(sup: &SupervisorConfig, stale_ms: u64) -> Result<(), FieldError> {
    check_process_names("supervisor.overrides", sup.overrides.keys())?;
    check_process_names("supervisor.executables", sup.executables.keys())?;
    for (name, path) in &sup.executables {
        let field = format!("supervisor.executables.{name}");
        let value = format!("{:?}", path.display().to_string());
        let metadata = std::fs::metadata(path);
        check(
            metadata.as_ref().is_ok_and(|m| m.is_file()),
            &field,
            &value,
            "no such file",
        )?;
        use std::os::unix::fs::PermissionsExt;
        check(
            metadata.is_ok_and(|m| m.permissions().mode() & 0o111 != 0),
            &field,
            &value,
            "not executable",
        )?;
    }
    check(
        sup.hang_timeout_ms == 0 || sup.hang_timeout_ms >= stale_ms,
        "supervisor.hang_timeout_ms",
        sup.hang_timeout_ms,
        &format!(
            "must be 0 (derived from the clock) or at least the sample deadline, {stale_ms} ms"
        ),
    )?;
    check(
        sup.backoff_max_ms >= sup.backoff_initial_ms,
        "supervisor.backoff_max_ms",
        sup.backoff_max_ms,
        "must be at least supervisor.backoff_initial_ms",
    )?;
    check(
        sup.window_s >= 1,
        "supervisor.window_s",
        sup.window_s,
        "must be at least 1",
    )
}

/// With `run.in_flight`: only the simulated world, in lockstep, takes more than one run at a
/// time.
fn validate_bridge(bridge: &BridgeConfig, run: &RunConfig) -> Result<(), FieldError> {
    check(
        bridge.link.rsplit_once(':').is_some_and(|(host, port)| {
            !host.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0)
        }),
        "bridge.link",
        format!("{:?}", bridge.link),
        "must be host:port (e.g. \"ev3dev.local:7010\")",
    )?;
    if run.in_flight > 1 {
        check(
            run.clock == Clock::Lockstep,
            "run.in_flight",
            run.in_flight,
            "needs run.clock = \"lockstep\" (real time has one robot, one run at a time)",
        )?;
        check(
            bridge.kind == BridgeKind::Sim,
            "run.in_flight",
            run.in_flight,
            &format!(
                "needs bridge.kind = \"sim\" (a {} bridge has one robot)",
                bridge.kind
            ),
        )?;
    }
    for (field, value) in [
        ("bridge.connect_timeout_ms", bridge.connect_timeout_ms),
        ("bridge.reply_timeout_ms", bridge.reply_timeout_ms),
        ("bridge.place_timeout_s", bridge.place_timeout_s),
        ("bridge.reconnect_max_ms", bridge.reconnect_max_ms),
    ] {
        check(value >= 1, field, value, "must be at least 1")?;
    }
    let min_quiet = 2 * BridgeConfig::LINK_HEARTBEAT_MS;
    check(
        bridge.link_quiet_ms >= min_quiet,
        "bridge.link_quiet_ms",
        bridge.link_quiet_ms,
        &format!(
            "must be at least {min_quiet} (twice the robot link's heartbeat of {} ms)",
            BridgeConfig::LINK_HEARTBEAT_MS
        ),
    )?;
    check(
        bridge.kind != BridgeKind::Replay || !bridge.recording.is_empty(),
        "bridge.recording",
        "\"\"",
        "must name the MCAP file to play when bridge.kind is \"replay\"",
    )?;
    super::mujoco::validate(&bridge.mujoco)
}

/// `ipc.wait_overrides` is checked with the other per-process table, `supervisor.overrides`.
fn validate_ipc(ipc: &IpcConfig) -> Result<(), FieldError> {
    let mut cpus = ipc.cpus.clone();
    cpus.sort_unstable();
    cpus.dedup();
    check(
        cpus.len() == ipc.cpus.len(),
        "ipc.cpus",
        format!("{:?}", ipc.cpus),
        "names a CPU twice",
    )?;
    check(
        (1..=1_000_000).contains(&ipc.spin_us),
        "ipc.spin_us",
        ipc.spin_us,
        "must be 1 to 1000000 (1 us to 1 s)",
    )?;
    if let Some(prefix) = &ipc.prefix {
        check(
            !prefix.is_empty()
                && prefix.len() <= 64
                && prefix
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-'),
            "ipc.prefix",
            format!("{prefix:?}"),
            "must be 1 to 64 letters, digits, '_' or '-'",
        )?;
    }
    Ok(())
}

fn validate_zenoh(z: &ZenohConfig) -> Result<(), FieldError> {
    for (name, rate) in z.rates.named() {
        check(
            rate.is_finite() && rate >= 0.0,
            &format!("zenoh.rates.{name}"),
            rate,
            "must be a number of Hz, 0 or more (0: every sample)",
        )?;
    }
    for (field, endpoints) in [("zenoh.connect", &z.connect), ("zenoh.listen", &z.listen)] {
        for endpoint in endpoints {
            check(
                endpoint.contains('/') || endpoint == "local",
                field,
                format!("{endpoint:?}"),
                "must be \"local\" or a Zenoh endpoint PROTOCOL/ADDRESS:PORT, e.g. \"tls/10.0.0.1:7447\"",
            )?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_quiet_limit_the_heartbeat_cannot_keep_is_refused_by_field_and_value() {
        let mut config = RobotConfig::default();
        assert_eq!(config.bridge.link_quiet_ms, 1000);
        config.validate().expect("the default config");
        for (bad, why) in [
            (
                0,
                "must be at least 500 (twice the robot link's heartbeat of 250 ms)",
            ),
            (499, "must be at least 500"),
            (MAX_WAIT_S * 1000 + 1, "must be at most 86400000 ms (a day)"),
        ] {
            config.bridge.link_quiet_ms = bad;
            let e = config.validate().expect_err("a bad quiet limit");
            assert_eq!(e.field, "bridge.link_quiet_ms", "{e}");
            assert_eq!(e.value, bad.to_string(), "{e}");
            assert!(e.reason.starts_with(why), "{bad}: {e}");
        }
        config.bridge.link_quiet_ms = 500;
        config.validate().expect("twice the heartbeat");
    }
}
