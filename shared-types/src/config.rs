//! The one config schema of a robot's service set, read from TOML.
//!
//! Defaults are the paper's experiment on the reference world of
//! `shared/paper/REFERENCE-MODEL.md`; every number of that model is a field here. The launcher
//! resolves defaults, the robot's TOML file and command-line overrides into one
//! [`RobotConfig`], writes it to the run folder, and every process of the set reads that file,
//! so all of them see the same values.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::names;
use crate::payloads::CHANNEL_NAMES;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Robot name: `[A-Za-z0-9-]`, names every service and the iceoryx2 prefix.
    pub robot: String,
    pub run: RunConfig,
    pub world: WorldConfig,
    pub sensor: SensorConfig,
    pub learner: LearnerConfig,
    pub actuator: ActuatorConfig,
    pub watchdog: WatchdogConfig,
    pub supervisor: SupervisorConfig,
    pub ipc: IpcConfig,
    pub bridge: BridgeConfig,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            robot: "robot1".into(),
            run: RunConfig::default(),
            world: WorldConfig::default(),
            sensor: SensorConfig::default(),
            learner: LearnerConfig::default(),
            actuator: ActuatorConfig::default(),
            watchdog: WatchdogConfig::default(),
            supervisor: SupervisorConfig::default(),
            ipc: IpcConfig::default(),
            bridge: BridgeConfig::default(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// Frame n+1 is produced only once frame n is answered: as fast as the processes go,
    /// deterministic for a seed.
    Lockstep,
    /// One frame per `run.period_ms` of wall time.
    Realtime,
}

impl fmt::Display for Clock {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Clock::Lockstep => "lockstep",
            Clock::Realtime => "realtime",
        })
    }
}

/// The shortest real-time control period, in ms: 50 us, about what one step takes through
/// a blocking set.
pub const MIN_PERIOD_MS: f64 = 0.05;
/// The longest real-time control period, in ms: an hour.
pub const MAX_PERIOD_MS: f64 = 3_600_000.0;

/// The most runs a set takes at once (`run.in_flight`); the lockstep streams are sized for
/// one sample per run in flight.
pub const MAX_IN_FLIGHT: u32 = 8;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub episodes: u32,
    /// Independent runs the set does back to back, each from a fresh world and a fresh
    /// learner: run `i` is seeded `seed + i`, so it equals a set started with that seed.
    pub runs: u32,
    /// Lockstep, simulated world: how many of the runs go through the set at once, one per
    /// lane (run `i` in lane `i % in_flight`, each lane's runs back to back). While one run
    /// waits for the hop to the next process, the others keep every process busy: the set's
    /// throughput grows, every run stays exactly what it is alone. A dead bridge, learner or
    /// watchdog is then not resumed (their state is per lane): the set stops.
    pub in_flight: u32,
    /// Seeds every random choice of the run (world noise, learner init and exploration).
    pub seed: u64,
    pub clock: Clock,
    /// Control period in real-time mode (the paper's actions take 450 ms); a fraction of a
    /// millisecond is allowed, down to [`MIN_PERIOD_MS`].
    pub period_ms: f64,
    /// An episode that has not reached the goal after this many steps ends as capped.
    pub max_steps_per_episode: u32,
    /// Lockstep: the bridge publishes its current frame again when it is not answered within
    /// this time (a sample lost while a process was being respawned); every service answers
    /// a repeated frame with its earlier answer.
    pub lockstep_resend_ms: u64,
}

impl RunConfig {
    /// The real-time control period.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.period_ms / 1e3)
    }

    /// `periods` control periods in whole milliseconds, rounded up: what the millisecond
    /// timeouts derived from the period (command validity, no-action timeout, stale
    /// samples) count in. Counted in nanoseconds, so 25 x 0.28 ms is 7 ms, not 8.
    fn periods_ms(&self, periods: u32) -> u64 {
        (self.period().as_nanos() * periods as u128).div_ceil(1_000_000) as u64
    }
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            episodes: 10,
            runs: 1,
            in_flight: 1,
            seed: 1,
            clock: Clock::Lockstep,
            period_ms: 450.0,
            max_steps_per_episode: 1000,
            lockstep_resend_ms: 100,
        }
    }
}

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

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum WeightInit {
    /// U[0, 1) per weight, like the paper.
    Uniform,
    Zero,
    /// Every weight 2/3: at the start pose every action predicts about 120, more than any
    /// reading can be, so each action is tried before the learner settles (optimism in the
    /// face of uncertainty).
    Optimistic,
}

/// How the learner picks its action from the predicted values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Policy {
    /// The paper's: a uniformly random action with probability `epsilon`, else the best.
    EpsilonGreedy,
    /// Boltzmann: P(a) proportional to exp(value_a / tau).
    Softmax,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// NLMS step size: w += alpha / |s|^2 * (t - w.s) * s.
    pub alpha: f64,
    pub policy: Policy,
    /// Probability of a uniformly random action (epsilon-greedy).
    pub epsilon: f64,
    /// Temperature in reading units (softmax).
    pub tau: f64,
    pub init: WeightInit,
    /// Generation of the learner the launcher starts; a hand-over increments it.
    pub generation: u64,
    /// Publish the learner state every this many steps (and at every episode end).
    pub state_every_steps: u64,
    /// Write the checkpoint every this many steps (and on exit).
    pub checkpoint_every_steps: u64,
    /// A successor waits this long for the running learner's hand-over, then starts from
    /// the last checkpoint.
    pub handover_timeout_ms: u64,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            alpha: 0.5,
            policy: Policy::EpsilonGreedy,
            epsilon: 0.2,
            tau: 1.0,
            init: WeightInit::Uniform,
            generation: 1,
            state_every_steps: 1,
            checkpoint_every_steps: 500,
            handover_timeout_ms: 1000,
        }
    }
}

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

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WatchdogConfig {
    /// The episode's goal: forward reading after an action at least this.
    pub goal_reading: f64,
    /// Lockstep: a sample stream silent this long (wall time) is stale. Generous, so a slow
    /// shared machine does not cause false safe stops.
    pub lockstep_stale_ms: u64,
    /// Real-time: a sample stream silent for this many periods (rounded up to whole ms) is
    /// stale. Below a millisecond per period, three periods are shorter than a shared
    /// host's hiccups: raise it.
    pub realtime_stale_periods: u32,
    /// How often the watchdog checks that every process of the set is alive.
    pub liveness_check_ms: u64,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            goal_reading: 80.0,
            lockstep_stale_ms: 5000,
            realtime_stale_periods: 3,
            liveness_check_ms: 20,
        }
    }
}

/// When the launcher restarts a process of the set that exited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    Never,
    /// After a crash: killed by a signal or a non-zero exit status.
    OnFailure,
    /// After any exit while the run goes on.
    Always,
}

/// The restart policy of the set, in one place. A process is restarted after
/// `backoff_initial_ms`, doubling with each restart inside `window_s` up to
/// `backoff_max_ms`; more than `max_restarts` restarts of one process inside `window_s`
/// stop the whole set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorConfig {
    pub policy: RestartPolicy,
    /// Per-process policies, by process name (bridge, sensor, learner, actuator, watchdog).
    pub overrides: std::collections::BTreeMap<String, RestartPolicy>,
    pub backoff_initial_ms: u64,
    pub backoff_max_ms: u64,
    pub max_restarts: u32,
    pub window_s: u64,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            policy: RestartPolicy::OnFailure,
            overrides: Default::default(),
            backoff_initial_ms: 20,
            backoff_max_ms: 2000,
            max_restarts: 10,
            window_s: 60,
        }
    }
}

impl SupervisorConfig {
    pub fn policy_for(&self, role: crate::Role) -> RestartPolicy {
        self.overrides
            .get(role.as_str())
            .copied()
            .unwrap_or(self.policy)
    }

    /// Delay before restart number `restarts_in_window` (1-based) of a process.
    pub fn backoff_ms(&self, restarts_in_window: u32) -> u64 {
        let doublings = restarts_in_window.saturating_sub(1).min(20);
        (self.backoff_initial_ms << doublings).min(self.backoff_max_ms)
    }
}

/// How a process of the set waits for its next sample. On two cores the way processes wait,
/// not copying, is what a step costs (see the README's performance section).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum WaitMode {
    /// Block in an iceoryx2 WaitSet until notified: no CPU while idle, one kernel wake-up per
    /// sample.
    Block,
    /// Poll the inboxes, `sched_yield` between polls: the fastest hand-over, but the process
    /// keeps a core busy while it waits.
    Yield,
    /// Poll and yield for `ipc.spin_us` after the last sample, then block: fast while samples
    /// keep coming, idle when they stop.
    Adaptive,
}

impl fmt::Display for WaitMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            WaitMode::Block => "block",
            WaitMode::Yield => "yield",
            WaitMode::Adaptive => "adaptive",
        })
    }
}

/// What wakes a blocked process when a sample is sent to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Wake {
    /// iceoryx2's event services: the process sleeps in a WaitSet on its inboxes'
    /// listeners, a sender notifies (a Unix datagram to each listener that may sleep).
    Event,
    /// A futex on each stream's send count (in shared memory beside the stream): the
    /// process sleeps in one `futex_waitv` on its inboxes' counts, a sender wakes them only
    /// when a receiver sleeps on one (Linux 5.16 or later).
    Futex,
}

impl fmt::Display for Wake {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Wake::Event => "event",
            Wake::Futex => "futex",
        })
    }
}

/// How one process waits: its mode, for [`WaitMode::Adaptive`] how long it polls, and what
/// wakes it when it blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WaitSettings {
    pub mode: WaitMode,
    pub spin: std::time::Duration,
    pub wake: Wake,
}

impl WaitSettings {
    pub const BLOCK: WaitSettings = WaitSettings {
        mode: WaitMode::Block,
        spin: std::time::Duration::ZERO,
        wake: Wake::Event,
    };
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// iceoryx2 file prefix; default `px_<robot>_`.
    pub prefix: Option<String>,
    /// How the set's processes wait for samples.
    pub wait: WaitMode,
    /// Per-process wait modes, by process name (bridge, sensor, learner, actuator, watchdog).
    pub wait_overrides: std::collections::BTreeMap<String, WaitMode>,
    /// Adaptive mode: how long a process polls after its last sample before it blocks.
    pub spin_us: u64,
    /// What wakes a blocked process (block and adaptive modes).
    pub wake: Wake,
    /// The CPUs the robot's processes run on (the launcher and every process it starts);
    /// empty: any. A blocking set runs several times faster on one CPU of a VM, where
    /// waking a process on an idle virtual CPU costs more than the step itself.
    pub cpus: Vec<usize>,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            prefix: None,
            wait: WaitMode::Adaptive,
            wait_overrides: Default::default(),
            spin_us: 200,
            wake: Wake::Futex,
            cpus: Vec::new(),
        }
    }
}

impl IpcConfig {
    pub fn wait_for(&self, role: crate::Role) -> WaitSettings {
        WaitSettings {
            mode: self
                .wait_overrides
                .get(role.as_str())
                .copied()
                .unwrap_or(self.wait),
            spin: std::time::Duration::from_micros(self.spin_us),
            wake: self.wake,
        }
    }
}

/// Which bridge drives the robot: both publish and take the same samples under the same
/// service names, so the rest of the set does not know which one runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum BridgeKind {
    /// `sim-bridge`: the simulated reference world (`[world]`).
    Sim,
    /// `hw-bridge`: a real robot through its `ev3-agent`, over the robot link.
    Hw,
    /// `sim-bridge` playing the frames of a recording (`bridge.recording`) instead of a
    /// world: one recorded frame per step, whatever the set answers.
    Replay,
}

impl fmt::Display for BridgeKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            BridgeKind::Sim => "sim",
            BridgeKind::Hw => "hw",
            BridgeKind::Replay => "replay",
        })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    pub kind: BridgeKind,
    /// hw: the agent's address (`host:port`).
    pub link: String,
    /// hw: how long one connection attempt may take.
    pub connect_timeout_ms: u64,
    /// hw: how long the agent may take to answer a scan, drive or stop.
    pub reply_timeout_ms: u64,
    /// hw: how long a placement may wait for the operator (the agent's own limit should be
    /// shorter).
    pub place_timeout_s: u64,
    /// hw: reconnect attempts after a lost link start at 100 ms apart and back off to this.
    pub reconnect_max_ms: u64,
    /// replay: the MCAP file (`phototaxis run --record`) whose frames are played.
    pub recording: String,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            kind: BridgeKind::Sim,
            link: "127.0.0.1:7010".into(),
            connect_timeout_ms: 2000,
            reply_timeout_ms: 5000,
            place_timeout_s: 900,
            reconnect_max_ms: 2000,
            recording: String::new(),
        }
    }
}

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

/// Why a config could not be used; the message names the file, the field and the value.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config file {path}: cannot read it: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config file {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config {origin}: {error}")]
    Invalid { origin: String, error: FieldError },
}

fn field_error(field: &str, value: impl fmt::Display, reason: &str) -> FieldError {
    FieldError {
        field: field.into(),
        value: value.to_string(),
        reason: reason.into(),
    }
}

fn check(ok: bool, field: &str, value: impl fmt::Display, reason: &str) -> Result<(), FieldError> {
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

impl RobotConfig {
    /// Reads a TOML file; fields it does not set keep their defaults.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses TOML text that came from `path` (used in messages only).
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let config: RobotConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            message: e.to_string().trim_end().to_string(),
        })?;
        config.validate().map_err(|error| ConfigError::Invalid {
            origin: format!("file {}", path.display()),
            error,
        })?;
        Ok(config)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a RobotConfig always serialises")
    }

    /// The iceoryx2 file prefix of this robot.
    pub fn prefix(&self) -> String {
        self.ipc
            .prefix
            .clone()
            .unwrap_or_else(|| names::default_prefix(&self.robot))
    }

    /// Command validity in ms (resolved default).
    pub fn command_validity_ms(&self) -> u64 {
        match self.actuator.command_validity_ms {
            0 => (2 * self.actuator.action_ms).max(self.run.periods_ms(2)),
            v => v,
        }
    }

    /// Actuator's no-action timeout in ms (resolved default).
    pub fn action_timeout_ms(&self) -> u64 {
        match self.actuator.action_timeout_ms {
            0 => self.run.periods_ms(2),
            v => v,
        }
    }

    /// How long the sample stream may be silent before the watchdog commands a safe stop.
    pub fn sample_stale_ms(&self) -> u64 {
        match self.run.clock {
            Clock::Lockstep => self.watchdog.lockstep_stale_ms,
            Clock::Realtime => self.run.periods_ms(self.watchdog.realtime_stale_periods),
        }
    }

    /// Checks every value a process relies on.
    pub fn validate(&self) -> Result<(), FieldError> {
        names::validate_robot_name(&self.robot).map_err(|reason| FieldError {
            field: "robot".into(),
            value: format!("{:?}", self.robot),
            reason,
        })?;
        let run = &self.run;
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
        )?;

        let w = &self.world;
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
        non_negative("world.motion.wheel_noise", w.motion.wheel_noise)?;

        let s = &self.sensor;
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

        let l = &self.learner;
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

        let a = &self.actuator;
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

        let wd = &self.watchdog;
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
        )?;
        let sup = &self.supervisor;
        check_process_names("supervisor.overrides", sup.overrides.keys())?;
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
        )?;
        check_process_names("ipc.wait_overrides", self.ipc.wait_overrides.keys())?;
        let bridge = &self.bridge;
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
        check(
            bridge.kind != BridgeKind::Replay || !bridge.recording.is_empty(),
            "bridge.recording",
            "\"\"",
            "must name the MCAP file to play when bridge.kind is \"replay\"",
        )?;
        let mut cpus = self.ipc.cpus.clone();
        cpus.sort_unstable();
        cpus.dedup();
        check(
            cpus.len() == self.ipc.cpus.len(),
            "ipc.cpus",
            format!("{:?}", self.ipc.cpus),
            "names a CPU twice",
        )?;
        check(
            (1..=1_000_000).contains(&self.ipc.spin_us),
            "ipc.spin_us",
            self.ipc.spin_us,
            "must be 1 to 1000000 (1 us to 1 s)",
        )?;
        if let Some(prefix) = &self.ipc.prefix {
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip() {
        let config = RobotConfig::default();
        config.validate().unwrap();
        let again = RobotConfig::parse(&config.to_toml(), Path::new("x.toml")).unwrap();
        assert_eq!(config, again);
    }

    #[test]
    fn wait_modes_come_from_the_run_and_each_process_override() {
        let config = RobotConfig::parse(
            "[ipc]\nwait = \"block\"\nspin_us = 50\n[ipc.wait_overrides]\nlearner = \"yield\"\n",
            Path::new("w.toml"),
        )
        .unwrap();
        let learner = config.ipc.wait_for(crate::Role::Learner);
        assert_eq!(learner.mode, WaitMode::Yield);
        assert_eq!(learner.spin, std::time::Duration::from_micros(50));
        assert_eq!(
            config.ipc.wait_for(crate::Role::Sensor).mode,
            WaitMode::Block
        );
        assert_eq!(RobotConfig::default().ipc.wait, WaitMode::Adaptive);
        let bad = RobotConfig::parse(
            "[ipc.wait_overrides]\nplanner = \"yield\"\n",
            Path::new("w.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(bad.contains("ipc.wait_overrides.planner"), "{bad}");
        let bad = RobotConfig::parse("[ipc]\nspin_us = 0\n", Path::new("w.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            bad.contains("ipc.spin_us") && bad.contains("w.toml"),
            "{bad}"
        );
        let bad = RobotConfig::parse("[run]\nruns = 0\n", Path::new("w.toml"))
            .unwrap_err()
            .to_string();
        assert!(bad.contains("run.runs"), "{bad}");
        for (text, names) in [
            ("[run]\nin_flight = 9\n", "1 to 8"),
            ("[run]\nin_flight = 0\n", "1 to 8"),
            ("[run]\nin_flight = 2\nclock = \"realtime\"\n", "lockstep"),
            (
                "[run]\nin_flight = 2\n[bridge]\nkind = \"hw\"\n",
                "hw bridge",
            ),
        ] {
            let bad = RobotConfig::parse(text, Path::new("w.toml"))
                .unwrap_err()
                .to_string();
            assert!(
                bad.contains("run.in_flight") && bad.contains(names) && bad.contains("w.toml"),
                "{text}: {bad}"
            );
        }
    }

    #[test]
    fn partial_file_keeps_defaults() {
        let config = RobotConfig::parse(
            "robot = \"r2\"\n[run]\nepisodes = 3\n",
            Path::new("r2.toml"),
        )
        .unwrap();
        assert_eq!(config.robot, "r2");
        assert_eq!(config.run.episodes, 3);
        assert_eq!(config.learner.alpha, 0.5);
    }

    #[test]
    fn bad_value_names_file_field_and_value() {
        let err =
            RobotConfig::parse("[learner]\nepsilon = 1.5\n", Path::new("bad.toml")).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("bad.toml"), "{msg}");
        assert!(msg.contains("learner.epsilon"), "{msg}");
        assert!(msg.contains("1.5"), "{msg}");
    }

    #[test]
    fn a_replay_bridge_needs_its_recording() {
        let msg = RobotConfig::parse("[bridge]\nkind = \"replay\"\n", Path::new("r.toml"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("bridge.recording"), "{msg}");
        let config = RobotConfig::parse(
            "[bridge]\nkind = \"replay\"\nrecording = \"run.mcap\"\n",
            Path::new("r.toml"),
        )
        .unwrap();
        assert_eq!(config.bridge.kind, BridgeKind::Replay);
    }

    #[test]
    fn a_period_may_be_a_fraction_of_a_millisecond_and_its_timeouts_round_up() {
        let parse = |text: &str| RobotConfig::parse(text, Path::new("p.toml"));
        // Whole milliseconds, as every config before fractions were allowed wrote them.
        let whole = parse("[run]\nclock = \"realtime\"\nperiod_ms = 450\n").unwrap();
        assert_eq!(whole.run.period(), Duration::from_millis(450));
        assert_eq!(whole.sample_stale_ms(), 1350);
        let fine = parse("[run]\nclock = \"realtime\"\nperiod_ms = 0.14\n").unwrap();
        assert_eq!(fine.run.period(), Duration::from_micros(140));
        // Three periods of 140 us: a stale stream is one whole millisecond.
        assert_eq!(fine.sample_stale_ms(), 1);
        assert_eq!(fine.action_timeout_ms(), 1);
        // 25 x 0.28 ms is 7 ms (in floating point 7.000000000000001).
        let odd = parse(
            "[run]\nclock = \"realtime\"\nperiod_ms = 0.28\n[watchdog]\nrealtime_stale_periods = 25\n",
        )
        .unwrap();
        assert_eq!(odd.sample_stale_ms(), 7);
        let back = RobotConfig::parse(&fine.to_toml(), Path::new("p.toml")).unwrap();
        assert_eq!(back.run.period_ms, 0.14);
        for bad in ["0.01", "0", "-1", "nan", "inf", "1e23"] {
            let msg = parse(&format!("[run]\nperiod_ms = {bad}\n"))
                .unwrap_err()
                .to_string();
            assert!(
                msg.contains("p.toml") && msg.contains("run.period_ms") && msg.contains("0.05"),
                "{bad}: {msg}"
            );
        }
    }

    #[test]
    fn unknown_field_and_wrong_type_are_named() {
        let msg = RobotConfig::parse("[run]\nepisodez = 3\n", Path::new("a.toml"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("a.toml") && msg.contains("episodez"), "{msg}");
        let msg = RobotConfig::parse("[run]\nepisodes = \"ten\"\n", Path::new("b.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("b.toml") && msg.contains("episodes") && msg.contains("ten"),
            "{msg}"
        );
    }

    #[test]
    fn fault_plan_parses() {
        let config = RobotConfig::parse(
            "[[sensor.faults]]\nchannel = \"left\"\ngain = 0.1\nfrom_episode = 4\n",
            Path::new("f.toml"),
        )
        .unwrap();
        assert_eq!(
            config.sensor.faults,
            vec![FaultConfig {
                channel: Channel::Left,
                gain: 0.1,
                from_episode: 4
            }]
        );
    }
}

/// Independent seeds for each random source of a run, all fixed by `run.seed`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeedStream {
    World = 1,
    Learner = 2,
}

impl RunConfig {
    /// How many lanes the set's runs go through at once: `in_flight`, at most `runs`.
    pub fn lanes(&self) -> usize {
        self.in_flight.min(self.runs) as usize
    }

    /// The lane run `run` goes through (each lane's runs follow one another).
    pub fn lane_of(&self, run: u32) -> usize {
        run as usize % self.lanes()
    }

    /// The seed of one random source of the set's first run.
    pub fn seed_for(&self, stream: SeedStream) -> u64 {
        self.seed_for_run(stream, 0)
    }

    /// The seed of one random source of run `run` (SplitMix64 of the run's seed and the
    /// source).
    pub fn seed_for_run(&self, stream: SeedStream, run: u32) -> u64 {
        let seed = self.seed.wrapping_add(run as u64);
        let mut z = seed ^ (stream as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}
