//! The fleet file: the robots `phototaxis up` starts on this machine, each a robot config
//! made of the file's `[defaults]` with the robot's own table on top.
//!
//! ```toml
//! [fleet]
//! out = "phototaxis-runs/fleet"   # run folders: <out>/<robot>
//!
//! [defaults]                      # any robot config field (docs/configuration.md)
//! run.clock = "realtime"
//!
//! [[robot]]
//! name = "paper1"                 # the robot's name; the rest overrides the defaults
//! run.seed = 1
//! ```
//!
//! Tables merge field by field, everything else (a list of faults, the CPUs) replaces the
//! default. Under both lies what a fleet needs that a lone robot does not: its robots block
//! on their samples ([`FLEET_WAIT`]) unless the file says otherwise. Every robot's config is
//! checked as `phototaxis run` checks one, and each error names the file, the robot, the
//! field and the value.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Duration;

use phototaxis_types::config::{RobotConfig, WaitMode, MAX_WAIT_S};
use phototaxis_types::names;
use serde::Deserialize;

/// How a fleet's robots wait for their samples when the file does not say. A lone robot
/// spins briefly after each sample before it blocks (`adaptive`), which buys microseconds
/// of latency with a tenth of a core; many robots on one host would spend the host's CPUs
/// on it, and at a fleet's periods of milliseconds the latency is not worth it.
pub const FLEET_WAIT: WaitMode = WaitMode::Block;

/// How long `up` waits for a robot to run when the file does not say.
pub const DEFAULT_START_TIMEOUT_S: u64 = 60;

/// The robots of one fleet file, every config resolved and checked.
#[derive(Debug, Clone)]
pub struct Fleet {
    /// The file they came from.
    pub file: PathBuf,
    /// The folder holding every robot's run folder.
    pub out: PathBuf,
    /// How long `up` waits for each robot to run.
    pub start_timeout: Duration,
    /// In the file's order.
    pub robots: Vec<FleetRobot>,
}

/// One robot of a fleet.
#[derive(Debug, Clone)]
pub struct FleetRobot {
    pub config: RobotConfig,
    /// Its run folder, `<out>/<robot>`.
    pub run_dir: PathBuf,
}

impl FleetRobot {
    pub fn name(&self) -> &str {
        &self.config.robot
    }
}

/// Why a fleet file cannot be used; the message names the file (and the robot, field and
/// value where one is at fault).
#[derive(Debug, thiserror::Error)]
#[error("fleet file {}: {message}", file.display())]
pub struct FleetError {
    pub file: PathBuf,
    pub message: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Document {
    #[serde(default)]
    fleet: Section,
    #[serde(default)]
    defaults: toml::Table,
    #[serde(default)]
    robot: Vec<toml::Table>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Section {
    out: Option<PathBuf>,
    start_timeout_s: Option<u64>,
}

impl Fleet {
    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<Self, FleetError> {
        let failed = |message: String| FleetError {
            file: path.to_owned(),
            message,
        };
        let text =
            std::fs::read_to_string(path).map_err(|e| failed(format!("cannot read it: {e}")))?;
        Self::parse(&text, path)
    }

    /// Parses the text of the fleet file `path` (named in messages; relative paths in it
    /// are taken from its folder).
    pub fn parse(text: &str, path: &Path) -> Result<Self, FleetError> {
        let failed = |message: String| FleetError {
            file: path.to_owned(),
            message,
        };
        let doc: Document =
            toml::from_str(text).map_err(|e| failed(e.to_string().trim_end().to_string()))?;
        let beside = |p: &Path| match path.parent() {
            Some(dir) if p.is_relative() => dir.join(p),
            _ => p.to_owned(),
        };
        let out = doc
            .fleet
            .out
            .as_deref()
            .map_or_else(|| PathBuf::from("phototaxis-runs/fleet"), beside);
        let start_timeout_s = doc.fleet.start_timeout_s.unwrap_or(DEFAULT_START_TIMEOUT_S);
        if !(1..=MAX_WAIT_S).contains(&start_timeout_s) {
            return Err(failed(format!(
                "field `fleet.start_timeout_s` = {start_timeout_s}: must be 1 to {MAX_WAIT_S} seconds"
            )));
        }
        if doc.defaults.contains_key("robot") {
            return Err(failed(
                "field `defaults.robot`: each robot's name is its `name`, in its [[robot]] table"
                    .into(),
            ));
        }
        deserialize(&doc.defaults).map_err(|e| failed(format!("[defaults]: {e}")))?;
        if doc.robot.is_empty() {
            return Err(failed(
                "it names no robot: add a [[robot]] table with a `name`".into(),
            ));
        }
        let mut names_seen = BTreeSet::new();
        let mut prefixes_seen = BTreeSet::new();
        let mut robots = Vec::new();
        for (i, table) in doc.robot.iter().enumerate() {
            let which = format!("robot {}", i + 1);
            let name = match table.get("name") {
                Some(toml::Value::String(name)) => name.clone(),
                Some(other) => {
                    return Err(failed(format!(
                        "{which}: field `name` = {other}: must be a string"
                    )))
                }
                None => return Err(failed(format!("{which}: field `name` is missing"))),
            };
            names::validate_robot_name(&name)
                .map_err(|e| failed(format!("{which}: field `name` = {name:?}: {e}")))?;
            let which = format!("robot {name:?}");
            if table.contains_key("robot") {
                return Err(failed(format!(
                    "{which}: field `robot`: the robot's name is its `name`"
                )));
            }
            if !names_seen.insert(name.clone()) {
                return Err(failed(format!(
                    "{which}: field `name` = {name:?}: another robot of the file has this name"
                )));
            }
            let mut own = table.clone();
            own.remove("name");
            // The robot's own fields are checked alone first, so an error names them.
            deserialize(&own).map_err(|e| failed(format!("{which}: {e}")))?;
            let mut merged = fleet_base();
            merge(&mut merged, doc.defaults.clone());
            merge(&mut merged, own);
            merged.insert("robot".into(), toml::Value::String(name.clone()));
            let mut config = deserialize(&merged).map_err(|e| failed(format!("{which}: {e}")))?;
            resolve_paths(&mut config, &beside);
            config
                .validate()
                .map_err(|e| failed(format!("{which}: {e}")))?;
            if !prefixes_seen.insert(config.prefix()) {
                return Err(failed(format!(
                    "{which}: field `ipc.prefix` = {:?}: another robot of the file uses this prefix",
                    config.prefix()
                )));
            }
            robots.push(FleetRobot {
                run_dir: out.join(&name),
                config,
            });
        }
        Ok(Self {
            file: path.to_owned(),
            out,
            start_timeout: Duration::from_secs(start_timeout_s),
            robots,
        })
    }

    /// The robots named in `only`, in the file's order (all of them when `only` is empty);
    /// an error names a robot the file does not have.
    pub fn select(&self, only: &[String]) -> Result<Vec<&FleetRobot>, FleetError> {
        if let Some(unknown) = only
            .iter()
            .find(|name| !self.robots.iter().any(|r| r.name() == name.as_str()))
        {
            return Err(FleetError {
                file: self.file.clone(),
                message: format!("it has no robot {unknown:?}"),
            });
        }
        Ok(self
            .robots
            .iter()
            .filter(|r| only.is_empty() || only.iter().any(|n| n == r.name()))
            .collect())
    }
}

/// A robot config from a table; the error names the field (`field `run.seed`: ...`).
fn deserialize(table: &toml::Table) -> Result<RobotConfig, String> {
    toml::Value::Table(table.clone())
        .try_into::<RobotConfig>()
        .map_err(|e| {
            let text = e.to_string();
            let text = text.trim_end();
            match text.rsplit_once("\nin `") {
                Some((message, field)) => {
                    format!("field `{}`: {message}", field.trim_end_matches('`'))
                }
                None => text.to_string(),
            }
        })
}

/// `over` on top of `base`: tables merge key by key, any other value replaces.
/// What every robot of a fleet starts from, below the file's `[defaults]`.
fn fleet_base() -> toml::Table {
    let mut ipc = toml::Table::new();
    ipc.insert("wait".into(), toml::Value::String(FLEET_WAIT.to_string()));
    toml::Table::from_iter([("ipc".to_string(), toml::Value::Table(ipc))])
}

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Files a robot's config names are found beside the fleet file, as `phototaxis run`
/// finds them beside a robot's file.
fn resolve_paths(config: &mut RobotConfig, beside: &impl Fn(&Path) -> PathBuf) {
    if let Some(file) = config.zenoh.as_mut().and_then(|z| z.config_file.as_mut()) {
        *file = beside(file);
    }
    if let Some(file) = config.bridge.link_key_file.as_mut() {
        *file = beside(file);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Fleet, String> {
        Fleet::parse(text, Path::new("/srv/fleet.toml")).map_err(|e| e.to_string())
    }

    #[test]
    fn each_robot_is_the_defaults_with_its_own_fields_on_top() {
        let fleet = parse(
            r#"
            [fleet]
            out = "runs"
            [defaults]
            run.clock = "realtime"
            run.period_ms = 20
            run.seed = 7
            [[robot]]
            name = "a"
            [[robot]]
            name = "b"
            run.seed = 2
            ipc.wait = "adaptive"
            [[robot.sensor.faults]]
            channel = "left"
            gain = 0.1
            "#,
        )
        .unwrap();
        let [a, b] = &fleet.robots[..] else {
            panic!("two robots")
        };
        assert_eq!(fleet.out, Path::new("/srv/runs"));
        assert_eq!(a.run_dir, Path::new("/srv/runs/a"));
        assert_eq!((a.name(), a.config.run.seed), ("a", 7));
        assert_eq!((b.name(), b.config.run.seed), ("b", 2));
        assert_eq!(b.config.run.period_ms, 20.0);
        assert!(a.config.sensor.faults.is_empty());
        assert_eq!(b.config.sensor.faults.len(), 1);
        // A fleet's robots block unless they say otherwise.
        assert_eq!(a.config.ipc.wait, FLEET_WAIT);
        assert_eq!(b.config.ipc.wait, WaitMode::Adaptive);
        assert_ne!(RobotConfig::default().ipc.wait, FLEET_WAIT);
    }

    #[test]
    fn errors_name_the_file_the_robot_the_field_and_the_value() {
        let cases = [
            (
                "[[robot]]\nname = \"a\"\nrun.sed = 3",
                "fleet file /srv/fleet.toml: robot \"a\": field `run`: unknown field `sed`",
            ),
            (
                "[[robot]]\nname = \"a\"\n[[robot]]\nname = \"b\"\nrun.seed = \"x\"",
                "robot \"b\": field `run.seed`: invalid type: string \"x\"",
            ),
            (
                "[defaults]\nrun.clock = \"realtime\"\n[[robot]]\nname = \"a\"\nrun.period_ms = 0.01",
                "robot \"a\": field `run.period_ms` = 0.01",
            ),
            ("[[robot]]\nname = \"a b\"", "robot 1: field `name` = \"a b\""),
            (
                "[[robot]]\nname = \"a\"\n[[robot]]\nname = \"a\"",
                "robot \"a\": field `name` = \"a\": another robot",
            ),
            ("[[robot]]\nrun.seed = 1", "robot 1: field `name` is missing"),
            ("[defaults]\nipc.wait = \"spin\"\n[[robot]]\nname = \"a\"", "[defaults]: field `ipc.wait`: unknown variant `spin`"),
            ("[fleet]\nout = \"x\"", "names no robot"),
            ("[fleet]\nstart_timeout_s = 0\n[[robot]]\nname = \"a\"", "field `fleet.start_timeout_s` = 0"),
            ("[robots]\nname = 1", "unknown field `robots`"),
            (
                "[[robot]]\nname = \"a\"\nipc.prefix = \"px_same_\"\n[[robot]]\nname = \"b\"\nipc.prefix = \"px_same_\"",
                "robot \"b\": field `ipc.prefix` = \"px_same_\": another robot",
            ),
        ];
        for (text, expected) in cases {
            let error = parse(text).expect_err(text);
            assert!(
                error.contains(expected),
                "for\n{text}\nexpected {expected:?} in: {error}"
            );
            assert!(error.starts_with("fleet file /srv/fleet.toml: "), "{error}");
        }
    }

    #[test]
    fn select_names_a_robot_the_file_does_not_have() {
        let fleet = parse("[[robot]]\nname = \"a\"\n[[robot]]\nname = \"b\"").unwrap();
        let picked: Vec<&str> = fleet
            .select(&["b".into()])
            .unwrap()
            .iter()
            .map(|r| r.name())
            .collect();
        assert_eq!(picked, ["b"]);
        assert_eq!(fleet.select(&[]).unwrap().len(), 2);
        let error = fleet.select(&["c".into()]).unwrap_err().to_string();
        assert!(error.contains("no robot \"c\""), "{error}");
    }
}
