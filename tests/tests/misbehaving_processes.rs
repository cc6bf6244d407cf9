//! Misbehaving processes, the fixtures of `tests/fixtures/` started in place of a process
//! of the set through `[supervisor.executables]`: what the set does with a learner that
//! answers with a stale sequence number or a wrong generation, a process that refuses its
//! config, and one that ignores SIGTERM.

use std::time::Duration;

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_actuator::ActionCounters;
use phototaxis_runtime::motor_log::{self, MotorEvent};
use phototaxis_system_tests::*;
use phototaxis_types::{exit, Role};

const PERIOD_MS: u64 = 20;
const BOUND: Duration = Duration::from_secs(60);

/// Restart limits that a test reaches in seconds: two restarts, 20 ms apart.
const TWO_RESTARTS: &str = "max_restarts = 2\nbackoff_initial_ms = 20\nbackoff_max_ms = 20";

/// Runs a real-time set with `learner` as its learner until it stops by itself; its exit
/// status code, stderr, the fixture's starts and the motor log.
fn run_until_stopped(tag: &str, learner: &str) -> (LauncherGuard, i32, String, Vec<u32>) {
    let robot = unique_robot(tag);
    let config = FixtureConfig::new(&[(Role::Learner, learner)], TWO_RESTARTS, "");
    let mut set = LauncherGuard::realtime_with(&robot, PERIOD_MS, &config.run_args());
    let (status, stdout, stderr) = set.wait(BOUND);
    let code = status.code().unwrap_or(-1);
    let starts = fixture_starts(set.out.path(), learner, Role::Learner);
    eprintln!("{learner}: exit {code}, {} starts\n{stdout}", starts.len());
    assert_no_leftovers(&robot);
    (set, code, stderr, starts)
}

#[test]
fn a_learner_answering_with_a_stale_sequence_number_drives_nothing_and_stops_the_set() {
    let learner = "fixture-stale-seq";
    let (set, code, stderr, starts) = run_until_stopped("stale-seq", learner);
    // Each start answers every sample with the number of its first: the bridge never has a
    // command for the frame it holds, and the launcher takes the learner for hung.
    assert_eq!(code, exit::RUNTIME_FAILURE, "{stderr}");
    assert_eq!(
        starts.len(),
        3,
        "one start and two restarts: {starts:?}\n{stderr}"
    );
    for pid in &starts {
        let named = format!("learner (pid {pid}) hung: no answer to sample ");
        assert!(stderr.contains(&named), "no {named:?}...:\n{stderr}");
    }
    assert!(
        stderr.contains(&format!("learner ({learner}) hung (no answer to sample"))
            && stderr.contains("more than 2 restarts within 60 s; the set was stopped"),
        "the set did not stop naming the learner and the restart limit:\n{stderr}"
    );
    let log = motor_log::read(set.out.path()).expect("motor log");
    let drives = log.iter().filter(|e| e.event == MotorEvent::Drive).count();
    assert_eq!(drives, 0, "a stale answer was driven: {log:?}");
}

#[test]
fn a_learner_of_a_wrong_generation_is_fenced_named_and_stops_the_set() {
    let learner = "fixture-wrong-generation";
    let (set, code, stderr, starts) = run_until_stopped("wrong-gen", learner);
    assert_eq!(code, exit::RUNTIME_FAILURE, "{stderr}");
    assert_eq!(
        starts.len(),
        3,
        "one start and two restarts: {starts:?}\n{stderr}"
    );
    for pid in &starts {
        let named = format!("learner (pid {pid}) hung: no action of generation 1 for ");
        assert!(stderr.contains(&named), "no {named:?}...:\n{stderr}");
    }
    assert!(
        stderr.contains("its actions carry generation 0, which the actuator fences")
            && stderr.contains("more than 2 restarts within 60 s; the set was stopped"),
        "{stderr}"
    );
    // Each start answers 25 samples as generation 1, then as 0: only those 25 can move the
    // robot, and the actuator fenced the rest.
    let log = motor_log::read(set.out.path()).expect("motor log");
    let drives = log.iter().filter(|e| e.event == MotorEvent::Drive).count();
    assert!(
        drives <= 3 * 25,
        "{drives} drives from 3 x 25 actions of the right generation"
    );
    let counters: ActionCounters =
        phototaxis_runtime::resume::read(&set.out.path().join("actuator-counters.toml"))
            .expect("actuator counters");
    assert!(
        counters.fenced > 0 && counters.highest_generation == 1,
        "the actuator fenced nothing: {counters:?}"
    );
    eprintln!("{drives} drives; actuator counters {counters:?}");
}

#[test]
fn a_process_that_refuses_its_config_is_not_restarted_and_the_set_says_why() {
    let fixture = "fixture-bad-config";
    for role in [Role::Sensor, Role::Watchdog] {
        let robot = unique_robot(&format!("bad-config-{}", role.as_str()));
        let config = FixtureConfig::new(&[(role, fixture)], "", "");
        let mut args = config.run_args();
        args.extend(["--episodes", "2"].map(String::from));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let mut set = LauncherGuard::run(&robot, &args);
        let (status, _, stderr) = set.wait(BOUND);
        assert_eq!(
            status.code(),
            Some(exit::RUNTIME_FAILURE),
            "{role}: {stderr}"
        );
        assert!(
            stderr.contains(&format!(
                "{role} ({fixture}) exit status 2 (invalid configuration) before it was ready"
            )) && stderr.contains("this configuration is refused"),
            "{role}: the set did not say which process refused what:\n{stderr}"
        );
        let starts = fixture_starts(set.out.path(), fixture, role);
        assert_eq!(starts.len(), 1, "{role} was restarted: {starts:?}");
        assert_no_leftovers(&robot);
    }
}

/// Kills process `pid` when dropped, so a failing test leaves no orphan behind.
struct KillOnDrop(u32);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if is_alive(self.0) {
            let _ = kill(Pid::from_raw(self.0 as i32), Signal::SIGKILL);
        }
    }
}

#[test]
fn a_process_ignoring_sigterm_stops_on_the_launchers_command_and_is_ended_after_a_crash() {
    let fixture = "fixture-ignore-sigterm";
    let robot = unique_robot("no-sigterm");
    let config = FixtureConfig::new(&[(Role::Sensor, fixture)], "", "");

    // Ctrl-C once the set runs: the launcher's stop ends it, SIGTERM is not needed.
    let mut set = LauncherGuard::realtime_with(&robot, PERIOD_MS, &config.run_args());
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    let up = obs.wait_for(BOUND, |o| o.all_running() && o.samples.latest().is_some());
    assert!(up, "the set did not come up: {:?}", obs.status.latest());
    drop(obs);
    set.signal(Signal::SIGINT);
    let (status, _, stderr) = set.wait(BOUND);
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(!stderr.contains("did not end within"), "{stderr}");
    assert_no_leftovers(&robot);

    // The launcher dies: its other children end on the SIGTERM that sends them, this one
    // does not, and holds the robot's name.
    let set = LauncherGuard::realtime_with(&robot, PERIOD_MS, &config.run_args());
    set.wait_up(BOUND);
    let children = children_of(set.pid());
    let starts = fixture_starts(set.out.path(), fixture, Role::Sensor);
    let sensor = *starts.last().expect("the fixture started");
    let _orphan = KillOnDrop(sensor);
    set.signal(Signal::SIGKILL);
    for pid in children.iter().filter(|pid| **pid != sensor) {
        assert!(
            wait_until(BOUND, || !is_alive(*pid)),
            "child {pid} ({:?}) outlived the launcher",
            exe_name(*pid)
        );
    }
    std::thread::sleep(Duration::from_secs(1));
    assert!(
        is_alive(sensor),
        "the fixture (pid {sensor}) did not ignore SIGTERM"
    );

    // The next run of the robot ends it, says so, and runs.
    let mut again = LauncherGuard::run(&robot, &["--episodes", "2"]);
    let (status, stdout, stderr) = again.wait(BOUND);
    assert!(status.success(), "{status}\n{stdout}\n{stderr}");
    assert!(
        !is_alive(sensor),
        "the orphaned sensor (pid {sensor}) lives on"
    );
    // It says what it ended. Mostly the orphan ignores this SIGTERM too and is killed
    // ("ignored SIGTERM: killing it"); in about one run in four here it ends within the
    // grace period instead, so only the ending itself is required.
    assert!(
        stderr.contains(&format!(
            "sensor (pid {sensor}) outlived the launcher of a run of {robot:?}"
        )),
        "the new run did not say what it ended:\n{stderr}"
    );
    assert_eq!(read_episodes(&again.episodes_csv()).len(), 2);
    assert_no_leftovers(&robot);
    drop(set);
}
