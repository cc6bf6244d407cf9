//! Sets with misbehaving processes: a robot config whose `[supervisor.executables]` run the
//! fixtures of `tests/fixtures/` in place of some of the set's processes.

use std::path::{Path, PathBuf};

use phototaxis_types::Role;

use crate::bin;

/// A robot config file in a folder of its own, kept while the value lives.
#[derive(Debug)]
pub struct FixtureConfig {
    pub path: PathBuf,
    _dir: tempfile::TempDir,
}

impl FixtureConfig {
    /// Runs `fixtures` (role, fixture binary) in place of those roles' processes; `more` is
    /// TOML added to the file (sections after `[supervisor]`, or keys of it first).
    pub fn new(fixtures: &[(Role, &str)], supervisor: &str, more: &str) -> Self {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("robot.toml");
        let mut text = format!("[supervisor]\n{supervisor}\n[supervisor.executables]\n");
        for (role, name) in fixtures {
            text += &format!("{role} = {:?}\n", bin(name).display().to_string());
        }
        text += more;
        std::fs::write(&path, text).expect("write the robot config");
        Self { path, _dir: dir }
    }

    /// The `phototaxis run` arguments that use it.
    pub fn run_args(&self) -> Vec<String> {
        vec!["--config".into(), self.path.display().to_string()]
    }
}

/// The pids of every start of fixture `name` as `role` in the run folder `run_dir`, in
/// order.
pub fn fixture_starts(run_dir: &Path, name: &str, role: Role) -> Vec<u32> {
    let path = phototaxis_fixtures::starts_file(run_dir, name, role);
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| l.trim().parse().ok())
        .collect()
}
