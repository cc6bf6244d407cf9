//! Misbehaving processes, the fixtures of `tests/fixtures/` started in place of a process
//! of the set through `[supervisor.executables]`: what the set does with a learner that
//! answers with a stale sequence number or a wrong generation, and a process that refuses
//! its config.

use std::time::Duration;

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
