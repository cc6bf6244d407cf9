//! Chaos with freezes, with real processes: `phototaxis chaos` kills processes of the set,
//! freezes them (SIGSTOP, then SIGCONT after a pause shorter or longer than the hang bound)
//! and freezes the launcher, on a fixed seed, in lockstep and in real time; every planned
//! fault happens and every invariant holds, among them no drive interval on an expired
//! command and none while a stop is held. And a launcher freeze whose helper is killed does
//! not leave the launcher stopped.

use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_system_tests::*;

/// A chaos run's bound: CI has two shared cores, and these runs take 5 to 20 s there.
const BOUND: Duration = Duration::from_secs(60);

/// `phototaxis chaos --robot ROBOT --quiet --out OUT ARGS...`, its output read as it runs.
fn start_chaos(
    robot: &str,
    out: &Path,
    args: &[&str],
) -> (Child, [std::sync::mpsc::Receiver<String>; 2]) {
    let mut command = Command::new(bin("phototaxis"));
    command
        .args(["chaos", "--robot", robot, "--quiet", "--out"])
        .arg(out)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = spawn_tied(command, Signal::SIGTERM).expect("start phototaxis chaos");
    let reader = |mut pipe: Box<dyn Read + Send>| {
        let (done, read) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = pipe.read_to_string(&mut text);
            let _ = done.send(text);
        });
        read
    };
    let stdout = reader(Box::new(child.stdout.take().expect("stdout")));
    let stderr = reader(Box::new(child.stderr.take().expect("stderr")));
    (child, [stdout, stderr])
}

/// Waits for the run to end within [`BOUND`]; its status, stdout and stderr.
fn finish(
    mut child: Child,
    output: [std::sync::mpsc::Receiver<String>; 2],
) -> (ExitStatus, String, String) {
    let ended = wait_until(BOUND, || matches!(child.try_wait(), Ok(Some(_))));
    if !ended {
        let _ = child.kill();
    }
    let status = child.wait().expect("wait");
    let [stdout, stderr] =
        output.map(|r| r.recv_timeout(Duration::from_secs(10)).unwrap_or_default());
    assert!(
        ended,
        "chaos did not end within {BOUND:?}\nstdout:\n{stdout}\nstderr:\n{stderr}"
    );
    (status, stdout, stderr)
}

/// Runs chaos to its end and checks that every planned fault happened and every invariant
/// held.
fn chaos_keeps_every_invariant(tag: &str, args: &[&str], planned: &[&str]) {
    let robot = unique_robot(tag);
    let out = tempfile::tempdir().unwrap();
    let started = Instant::now();
    let (child, output) = start_chaos(&robot, out.path(), args);
    let (status, stdout, stderr) = finish(child, output);
    let took = started.elapsed();
    eprintln!("{robot}: chaos took {took:.1?}\n{stdout}");
    assert!(
        status.success(),
        "chaos failed: {status}\n{stdout}\n{stderr}"
    );
    for line in planned {
        assert!(stdout.contains(line), "no {line:?} in\n{stdout}");
    }
    assert_chaos_held(
        &stdout,
        &[
            "no motor interval ran on a command past its deadline",
            "no motor interval ran while a stop was held",
            "every short freeze went on without a restart",
            "every long freeze was killed as hung before its SIGCONT",
            "the launcher went on after every freeze",
            "no process is left over",
        ],
    );
    assert_no_leftovers(&robot);
}

#[test]
fn lockstep_chaos_with_freezes_keeps_every_invariant() {
    chaos_keeps_every_invariant(
        "chaos-freeze",
        &[
            "--kills",
            "4",
            "--freezes",
            "6",
            "--launcher-freezes",
            "2",
            "--seed",
            "11",
        ],
        &[
            "[ok] every planned kill happened: 4 of 4 kills",
            "[ok] every planned freeze happened: 4 of 4 short, 2 of 2 long, 2 of 2 launcher freezes",
        ],
    );
}

#[test]
fn realtime_chaos_with_freezes_keeps_every_invariant() {
    chaos_keeps_every_invariant(
        "chaos-freeze-rt",
        &[
            "--clock",
            "realtime",
            "--period-ms",
            "20",
            "--episodes",
            "12",
            "--kills",
            "2",
            "--freezes",
            "3",
            "--launcher-freezes",
            "2",
            "--seed",
            "5",
        ],
        &[
            "[ok] every planned kill happened: 2 of 2 kills",
            "[ok] every planned freeze happened: 2 of 2 short, 1 of 1 long, 2 of 2 launcher freezes",
        ],
    );
}

/// The state letter of process `pid` (`T` while it is stopped).
fn state_of(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit(')')
        .next()?
        .split_whitespace()
        .next()?
        .chars()
        .next()
}

#[test]
fn a_launcher_freeze_whose_helper_is_killed_does_not_leave_the_launcher_stopped() {
    let robot = unique_robot("chaos-helper");
    let out = tempfile::tempdir().unwrap();
    // A hang bound of 10 s lets a launcher freeze last seconds (in real time: a lockstep one
    // lasts two episodes' time at most); seed 2 draws 3.5 s.
    let config = out.path().join("long-hang.toml");
    std::fs::write(&config, "[supervisor]\nhang_timeout_ms = 10000\n").unwrap();
    let config = config.to_string_lossy().into_owned();
    let run_dir = out.path().join("run");
    let args = [
        "--config",
        &config,
        "--clock",
        "realtime",
        "--period-ms",
        "20",
        "--kills",
        "0",
        "--freezes",
        "0",
        "--launcher-freezes",
        "1",
        "--episodes",
        "4",
        "--seed",
        "2",
    ];
    let (child, output) = start_chaos(&robot, &run_dir, &args);
    let launcher = child.id();
    let stopped = wait_until(BOUND, || state_of(launcher) == Some('T'));
    assert!(stopped, "the launcher was never stopped");
    let helpers: Vec<u32> = children_of(launcher)
        .into_iter()
        .filter(|p| exe_name(*p).as_deref() == Some("phototaxis"))
        .collect();
    assert_eq!(helpers.len(), 1, "one helper: {helpers:?}");
    let guards = children_of(helpers[0]);
    assert_eq!(guards.len(), 1, "the helper's guard: {guards:?}");
    kill(Pid::from_raw(helpers[0] as i32), Signal::SIGKILL).expect("kill the helper");
    let killed = Instant::now();
    let going_on = wait_until(Duration::from_secs(2), || state_of(launcher) != Some('T'));
    let after = killed.elapsed();
    assert!(
        going_on,
        "the launcher stayed stopped after its helper was killed"
    );
    // The guard polls every millisecond; the pause had seconds to go.
    assert!(
        after < Duration::from_millis(500),
        "the launcher went on {after:?} after its helper was killed"
    );
    let (status, stdout, stderr) = finish(child, output);
    assert_eq!(status.code(), Some(1), "{status}\n{stdout}\n{stderr}");
    assert!(
        stdout.contains(
            "[BROKEN] the launcher went on after every freeze: 0 of 1 helpers stopped and \
             continued it: the helper was killed by SIGKILL"
        ),
        "{stdout}"
    );
    assert_eq!(stdout.matches("BROKEN").count(), 1, "{stdout}");
    assert!(
        stdout.contains("[ok] the run completed its episodes: 4 of 4"),
        "{stdout}"
    );
    assert!(!is_alive(guards[0]), "the guard outlived the freeze");
    assert_no_leftovers(&robot);
}
