//! Harness for system tests that start the real binaries as OS processes.
//!
//! The binaries are built by `cargo build --workspace --bins` (the README's test command does
//! it first) and found in the target folder, the fixtures of `tests/fixtures/` among them.
//! Every test gets its own robot name, so its own iceoryx2 prefix. Whatever a test starts
//! dies with the test process ([`children`]); [`LauncherGuard`] ends a set on every exit
//! path of the test and removes the robot's files, and [`assert_no_leftovers`] checks
//! /dev/shm before that cleanup hides a leak.
//!
//! - [`children`]: starting children that die with the test process.
//! - [`launcher`]: a `phototaxis run` started by a test.
//! - [`observer`]: watching a running robot's status and streams.
//! - [`fake_robot`]: a fake EV3 robot for `hw-bridge`.
//! - [`fixtures`]: sets with misbehaving processes.
//! - [`fleet`]: a fleet file brought up and down by a test.
//! - [`network`]: two hosts (network namespaces) for the tests that cross a network.
//! - [`recorder`]: a `phototaxis record` started by a test.
//! - [`remote`]: a fleet's keys, a remote learner, a link the test can cut.

pub mod children;
pub mod fake_robot;
pub mod fixtures;
pub mod fleet;
pub mod foxglove;
pub mod kill;
pub mod launcher;
pub mod network;
pub mod observer;
pub mod recorder;
pub mod remote;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use phototaxis_runtime::ipc;
use phototaxis_types::names;
use phototaxis_types::Role;

pub use children::{spawn_tied, TiedCommand, TEST_PID_ENV};
pub use fake_robot::{Bridge, FakeRobot};
pub use fixtures::{fixture_starts, FixtureConfig};
pub use launcher::LauncherGuard;
pub use network::{Host, TwoHosts};
pub use observer::{handed_over, Observer, StreamRecorder};
pub use phototaxis_launcher::EpisodeRow;
pub use phototaxis_runtime::liveness::{children_of, exe_name, is_alive};
pub use phototaxis_types::clock::monotonic_ns;
pub use recorder::{count_before, mcap_counts_by_python, reported_counts, Recorder};
pub use remote::{realtime_on_fleet, realtime_on_fleet_with, CutProxy, Fleet, LearnerServer};

/// Folder holding the workspace's binaries.
pub fn bin_dir() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../target"));
    let profile = if cfg!(debug_assertions) {
        "debug"
    } else {
        "release"
    };
    target.join(profile)
}

/// Path of a workspace binary; panics with the command that builds it.
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is missing: build the binaries first (cargo build --workspace --bins)",
        path.display()
    );
    path
}

/// `python3` with the repository's Python package (`python/`) on its path.
pub fn python3() -> Command {
    let mut command = Command::new("python3");
    command.env(
        "PYTHONPATH",
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../python"),
    );
    command
}

/// The repository's Python learner executable (the paper's learner in the learner slot).
pub fn python_learner_exe() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../python/bin/phototaxis-python-learner")
        .canonicalize()
        .expect("python/bin/phototaxis-python-learner")
}

/// A robot config file in `dir` whose learner slot holds the Python learner, with `more`
/// TOML after its `[supervisor.executables]` table.
pub fn python_learner_config(dir: &Path, more: &str) -> PathBuf {
    let path = dir.join("python-learner.toml");
    let text = format!(
        "[supervisor.executables]\nlearner = {:?}\n{more}",
        python_learner_exe().display().to_string()
    );
    std::fs::write(&path, text).expect("write the config");
    path
}

/// A robot name no other test (or repetition of this one) uses at the same time.
pub fn unique_robot(tag: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = format!("t{}-{n}-{tag}", std::process::id());
    names::validate_robot_name(&name).expect("test robot names are valid");
    name
}

/// A loopback port nobody listens on now (the kernel's pick for port 0).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// Polls `condition` every 10 ms until it holds or `timeout` passes.
pub fn wait_until(timeout: Duration, mut condition: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if condition() {
            return true;
        }
        if Instant::now() > deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Asserts that `phototaxis chaos` printed each of `invariants` as held (`[ok] ...: `) and
/// that every invariant held, none broken.
pub fn assert_chaos_held(report: &str, invariants: &[&str]) {
    for invariant in invariants {
        assert!(
            report.contains(&format!("[ok] {invariant}: ")),
            "{invariant}: not held\n{report}"
        );
    }
    assert!(report.contains("every invariant held"), "{report}");
    assert!(!report.contains("BROKEN"), "{report}");
}

/// Asserts that no iceoryx2 file of `robot` is left in /dev/shm or iceoryx2's folder.
pub fn assert_no_leftovers(robot: &str) {
    let left = ipc::leftover_files(&names::default_prefix(robot));
    assert!(
        left.is_empty(),
        "files of robot {robot} left behind: {left:?}"
    );
}

/// Runs `check` on every row of a table-driven test, each row to its end also when an
/// earlier one failed; then fails naming every row that failed and why.
pub fn check_each_row<T: std::fmt::Debug>(rows: &[T], check: impl Fn(&T)) {
    let failed: Vec<String> = rows
        .iter()
        .filter_map(|row| {
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| check(row)));
            let panic = outcome.err()?;
            let why = panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or("(no message)");
            Some(format!("{row:?}: {why}"))
        })
        .collect();
    assert!(
        failed.is_empty(),
        "{} of {} rows failed:\n{}",
        failed.len(),
        rows.len(),
        failed.join("\n")
    );
}

/// Reads episodes.csv, checking its header; panics with the reason when it cannot.
pub fn read_episodes(path: &Path) -> Vec<EpisodeRow> {
    phototaxis_launcher::read_episodes(path).unwrap_or_else(|e| panic!("{e}"))
}

fn phototaxis_output(args: &[&str]) -> std::process::Output {
    Command::new(bin("phototaxis"))
        .args(args)
        .output_tied()
        .expect("run phototaxis")
}

/// Runs a `phototaxis` subcommand to its end; panics with its output when it fails.
pub fn phototaxis_ok(args: &[&str]) -> String {
    let output = phototaxis_output(args);
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "phototaxis {args:?} failed: {}\n{stdout}{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

/// Runs a `phototaxis` subcommand that must refuse to start (exit 2, a bad config or
/// argument); returns its stderr.
pub fn phototaxis_refused(args: &[&str]) -> String {
    let output = phototaxis_output(args);
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    stderr
}

/// `phototaxis swap-learner --robot ROBOT --to WHERE --handover-timeout-ms MS` on this
/// machine; what it printed.
pub fn swap_learner_to(robot: &str, to: &str, handover_timeout_ms: &str) -> String {
    phototaxis_ok(&[
        "swap-learner",
        "--robot",
        robot,
        "--to",
        to,
        "--handover-timeout-ms",
        handover_timeout_ms,
    ])
}

/// The lines a process prints, gathered as they come by a thread of their own.
pub fn gather_lines(
    stdout: impl std::io::Read + Send + 'static,
) -> std::sync::Arc<std::sync::Mutex<Vec<String>>> {
    use std::io::BufRead;
    let lines: std::sync::Arc<std::sync::Mutex<Vec<String>>> = Default::default();
    let sink = lines.clone();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            sink.lock().expect("lines").push(line);
        }
    });
    lines
}

/// `phototaxis kill --robot ROBOT ROLE`; returns the pid it killed.
pub fn kill_via_cli(robot: &str, role: Role) -> u32 {
    let output = phototaxis_output(&["kill", "--robot", robot, role.as_str()]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "phototaxis kill {role} failed: {}\n{stdout}{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    let pid = stdout
        .split("(pid ")
        .nth(1)
        .and_then(|rest| rest.split(')').next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no pid in {stdout:?}"));
    pid
}
