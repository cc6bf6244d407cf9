//! The one config schema of a robot's service set, read from TOML.
//!
//! Defaults are the paper's experiment on the reference world (`docs/paper.md`); every
//! number of that model is a field here. The launcher resolves defaults, the robot's TOML
//! file and command-line overrides into one [`RobotConfig`], writes it to the run folder, and
//! every process of the set reads that file, so all of them see the same values.
//!
//! Each section of the file (`[run]`, `[world]`, `[sensor]`, ...) has its own submodule, and
//! one more holds the checks of [`RobotConfig::validate`]. Every type is re-exported here:
//! users name them `config::X` and need not know which section file defines them.

mod actuator;
mod bridge;
mod ipc;
mod learner;
mod mujoco;
mod run;
mod sensor;
mod share;
mod supervisor;
mod validation;
mod world;
mod zenoh;

#[cfg(test)]
mod bad_input;

pub use actuator::ActuatorConfig;
pub use bridge::{BridgeConfig, BridgeKind};
pub use ipc::{IpcConfig, WaitMode, WaitSettings, Wake};
pub use learner::{
    Algorithm, LearnerConfig, NamedLearner, Placement, Policy, SarsaConfig, WeightInit,
};
pub use mujoco::{MujocoConfig, MujocoLight};
pub use run::{Clock, RunConfig, SeedStream, MAX_IN_FLIGHT, MAX_PERIOD_MS, MIN_PERIOD_MS};
pub use sensor::{Channel, FaultConfig, SensorConfig};
pub use share::{ShareConfig, DEFAULT_SHARE_WAIT_MS, MAX_FLEET_ROBOTS, MAX_HOLD_SHARE};
pub use supervisor::{RestartPolicy, SupervisorConfig, WatchdogConfig};
pub use validation::{FieldError, MAX_WAIT_S};
pub use world::{LampMove, LightConfig, MotionConfig, ScanConfig, WorldConfig};
pub use zenoh::{
    ros_name, validate_ros_namespace, Ros2Config, ZenohConfig, ZenohRates, MAX_ROS_DOMAIN_ID,
};

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::names;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Robot name: `[A-Za-z0-9-]`, names every service and the iceoryx2 prefix.
    pub robot: String,
    pub run: RunConfig,
    pub world: WorldConfig,
    pub sensor: SensorConfig,
    pub learner: LearnerConfig,
    /// The learners a swap may name (`swap-learner --learner NAME`, and the only ones a
    /// remote swap may choose).
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub learners: std::collections::BTreeMap<String, NamedLearner>,
    pub actuator: ActuatorConfig,
    pub watchdog: WatchdogConfig,
    pub supervisor: SupervisorConfig,
    pub ipc: IpcConfig,
    pub bridge: BridgeConfig,
    /// The robot on the network; no gateway runs without it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub zenoh: Option<ZenohConfig>,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            robot: "robot1".into(),
            run: RunConfig::default(),
            world: WorldConfig::default(),
            sensor: SensorConfig::default(),
            learner: LearnerConfig::default(),
            learners: Default::default(),
            actuator: ActuatorConfig::default(),
            watchdog: WatchdogConfig::default(),
            supervisor: SupervisorConfig::default(),
            ipc: IpcConfig::default(),
            bridge: BridgeConfig::default(),
            zenoh: None,
        }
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

    /// How long a process of the set (or the launcher, for the watchdog) may leave what it
    /// was sent unanswered, with no sign of life, before it is taken for hung: `supervisor.hang_timeout_ms`, or else in real time
    /// [`HANG_STALE_DEADLINES`] sample deadlines and at least [`HANG_MIN_MS`] (a stopped
    /// shell job or a host's hiccup is not a hang), in lockstep twice the generous
    /// `watchdog.lockstep_stale_ms`. The same for every process: one that waits longer
    /// on something outside the set (a hw bridge on its operator's placement or its robot)
    /// says so with [`crate::payloads::LifecycleState::Waiting`] reports, each of which
    /// gives it this long again.
    pub fn hang_timeout_ms(&self) -> u64 {
        match (self.supervisor.hang_timeout_ms, self.run.clock) {
            (0, Clock::Lockstep) => 2 * self.watchdog.lockstep_stale_ms,
            (0, Clock::Realtime) => {
                (HANG_STALE_DEADLINES * self.sample_stale_ms()).max(HANG_MIN_MS)
            }
            (ms, _) => ms,
        }
    }
}

/// Real time: a process is hung after this many sample deadlines without an answer.
pub const HANG_STALE_DEADLINES: u64 = 10;
/// Real time: a process is never taken for hung before this (ms).
pub const HANG_MIN_MS: u64 = 1000;

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn defaults_are_valid_and_round_trip() {
        let config = RobotConfig::default();
        config.validate().unwrap();
        let again = RobotConfig::parse(&config.to_toml(), Path::new("x.toml")).unwrap();
        assert_eq!(config, again);
    }

    #[test]
    fn a_remote_learner_needs_zenoh_and_a_fallback_before_the_hang_timeout() {
        let refused = |text: &str| match RobotConfig::parse(text, Path::new("r.toml")) {
            Err(ConfigError::Invalid { error, .. }) => error,
            other => panic!("{text:?} was not refused: {other:?}"),
        };
        let no_zenoh = refused("[learner]\nplacement = \"remote\"\n");
        assert_eq!(no_zenoh.field, "learner.placement");
        assert!(no_zenoh.reason.contains("[zenoh]"), "{no_zenoh}");
        let zenoh = "[zenoh]\nlisten = [\"tcp/127.0.0.1:7447\"]\n";
        let late = refused(&format!(
            "[run]\nclock = \"realtime\"\nperiod_ms = 20\n\
             [learner]\nplacement = \"remote\"\nremote_fallback_ms = 1000\n{zenoh}"
        ));
        assert_eq!(
            (late.field.as_str(), late.value.as_str()),
            ("learner.remote_fallback_ms", "1000")
        );
        assert!(late.reason.contains("1000 ms"), "{late}");
        let fine = format!("[learner]\nplacement = \"remote\"\n{zenoh}");
        let config = RobotConfig::parse(&fine, Path::new("r.toml")).expect("valid");
        assert_eq!(config.learner.placement, Placement::Remote);
        assert_eq!(config.learner.remote_fallback_ms, 500);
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
    fn executables_and_the_hang_timeout_are_checked_and_resolved() {
        let parse = |text: &str| RobotConfig::parse(text, Path::new("x.toml"));
        let me = std::env::current_exe().unwrap();
        let config = parse(&format!(
            "[supervisor.executables]\nwatchdog = {:?}\n",
            me.display().to_string()
        ))
        .unwrap();
        assert_eq!(config.supervisor.executables.get("watchdog"), Some(&me));
        let back = RobotConfig::parse(&config.to_toml(), Path::new("x.toml")).unwrap();
        assert_eq!(back, config);
        for (text, field, names) in [
            (
                "[supervisor.executables]\nplanner = \"/bin/sh\"\n",
                "supervisor.executables.planner",
                "not a process of the set",
            ),
            (
                "[supervisor.executables]\nsensor = \"/no/such/fixture\"\n",
                "supervisor.executables.sensor",
                "no such file",
            ),
            (
                concat!(
                    "[supervisor.executables]\nsensor = \"",
                    env!("CARGO_MANIFEST_DIR"),
                    "/Cargo.toml\"\n"
                ),
                "supervisor.executables.sensor",
                "not executable",
            ),
            (
                "[run]\nclock = \"realtime\"\nperiod_ms = 20\n[supervisor]\nhang_timeout_ms = 50\n",
                "supervisor.hang_timeout_ms",
                "60 ms",
            ),
        ] {
            let msg = parse(text).unwrap_err().to_string();
            assert!(
                msg.contains("x.toml") && msg.contains(field) && msg.contains(names),
                "{text}: {msg}"
            );
        }
        let realtime = |period: f64| RobotConfig {
            run: RunConfig {
                clock: Clock::Realtime,
                period_ms: period,
                ..RunConfig::default()
            },
            ..RobotConfig::default()
        };
        // 20 ms: three periods are 60 ms, ten of those less than the floor.
        assert_eq!(realtime(20.0).hang_timeout_ms(), 1000);
        assert_eq!(realtime(450.0).hang_timeout_ms(), 13_500);
        let lockstep = RobotConfig::default();
        assert_eq!(lockstep.hang_timeout_ms(), 10_000);
        // A hw bridge's placements and replies add nothing: it reports while it waits.
        let mut hw = realtime(20.0);
        hw.bridge.kind = BridgeKind::Hw;
        assert_eq!(hw.hang_timeout_ms(), 1000);
        hw.supervisor.hang_timeout_ms = 300;
        assert_eq!(hw.hang_timeout_ms(), 300);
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

    #[test]
    fn a_python_learner_class_is_module_and_class_or_an_existing_file_and_class() {
        let parse = |spec: &str| {
            RobotConfig::parse(
                &format!("[learner]\npython = {spec:?}\n"),
                Path::new("p.toml"),
            )
        };
        let config = parse("mylearners.tabular:Tabular").unwrap();
        assert_eq!(
            config.learner.python.as_deref(),
            Some("mylearners.tabular:Tabular")
        );
        let file = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../examples/softmax_learner.py"
        );
        assert!(parse(&format!("{file}:SoftmaxLearner")).is_ok());
        let back = RobotConfig::parse(&config.to_toml(), Path::new("p.toml")).unwrap();
        assert_eq!(back, config);
        for (spec, names) in [
            ("Tabular", "MODULE:CLASS"),
            ("mylearners:", "MODULE:CLASS"),
            (":Tabular", "MODULE:CLASS"),
            ("mylearners:9lives", "MODULE:CLASS"),
            (
                "/no/such/learner.py:Tabular",
                "no such file /no/such/learner.py",
            ),
        ] {
            let message = parse(spec).unwrap_err().to_string();
            assert!(
                message.contains("p.toml")
                    && message.contains("learner.python")
                    && message.contains(names),
                "{spec}: {message}"
            );
        }
    }
}
