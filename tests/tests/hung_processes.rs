//! Hung processes: a process of a real-time set that stops answering (frozen with SIGSTOP,
//! or a fixture that hangs once it has reported ready) is named by the launcher, killed and
//! restarted, and the run goes on; the motors stay stopped meanwhile. A pause shorter than
//! the bound is no hang (`fault_injection.rs` stops every process for 300 ms).

use std::time::Duration;

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_runtime::motor_log::{self, MotorEvent, MotorLogEntry};
use phototaxis_system_tests::*;
use phototaxis_types::payloads::ProcessState;
use phototaxis_types::Role;

const PERIOD_MS: u64 = 20;
/// The sample deadline of a real-time run: `watchdog.realtime_stale_periods` (3) periods.
const SAMPLE_DEADLINE_MS: u64 = 3 * PERIOD_MS;
/// How long a process is frozen: longer than the bound at 20 ms (1 s, the floor).
const FROZEN: Duration = Duration::from_secs(3);
const BOUND: Duration = Duration::from_secs(30);

/// What the launcher says `role` did not send.
fn output_of(role: Role) -> &'static str {
    match role {
        Role::Bridge => "frame",
        Role::Sensor => "sample",
        Role::Learner => "action",
        Role::Actuator => "motor command",
        Role::Watchdog | Role::Launcher => "verdict",
    }
}

/// Waits until the set runs whole and learns.
fn learning(robot: &str) -> Observer {
    let mut obs = Observer::new(robot);
    let up = obs.wait_for(BOUND, |o| {
        o.all_running() && o.state_log.last().is_some_and(|s| s.updates >= 20)
    });
    assert!(
        up,
        "{robot}: the set did not come up and learn: status {:?}",
        obs.status.latest()
    );
    obs
}

/// After `role` (pid `pid`) was replaced at `ready_ns`: samples flow, learning goes on.
fn goes_on(obs: &mut Observer, role: Role, pid: u32, ready_ns: u64) {
    assert!(!is_alive(pid), "the hung {role} (pid {pid}) is still alive");
    let updates = obs.state_log.last().map_or(0, |s| s.updates);
    let on = obs.wait_for(BOUND, |o| {
        o.samples.latest().is_some_and(|s| s.stamp_ns > ready_ns)
            && o.state_log
                .last()
                .is_some_and(|s| s.updates >= updates + 10)
    });
    assert!(
        on,
        "the run did not go on after the hung {role} was replaced: {:?}",
        obs.status.latest()
    );
}

/// Stops the set with Ctrl-C; its stderr and motor log.
fn stop(mut set: LauncherGuard) -> (LauncherGuard, String, Vec<MotorLogEntry>) {
    set.signal(Signal::SIGINT);
    let (status, stdout, stderr) = set.wait(BOUND);
    assert_eq!(
        status.code(),
        Some(130),
        "{}: stdout:\n{stdout}\nstderr:\n{stderr}",
        set.robot
    );
    assert_no_leftovers(&set.robot);
    let log = motor_log::read(set.out.path()).expect("motor log");
    assert!(
        log.iter().all(|e| !e.drove_on_expired_command()),
        "a command was driven past its deadline"
    );
    (set, stderr, log)
}

/// Drives in the motor log from `from_ns` to `to_ns`.
fn drives_between(log: &[MotorLogEntry], from_ns: u64, to_ns: u64) -> Vec<&MotorLogEntry> {
    log.iter()
        .filter(|e| e.event == MotorEvent::Drive && e.time_ns > from_ns && e.time_ns < to_ns)
        .collect()
}

/// Freezes `role` of a 20 ms real-time set for three seconds and checks that the launcher
/// names it, kills it and brings it back while it is frozen, and that the robot did not
/// move in between.
fn frozen_for_three_seconds(role: Role) {
    let robot = unique_robot(&format!("frozen-{}", role.as_str()));
    let set = LauncherGuard::realtime(&robot, PERIOD_MS);
    set.wait_up(BOUND);
    let mut obs = learning(&robot);
    let pid = obs.process(role).expect("a status").pid;
    kill(Pid::from_raw(pid as i32), Signal::SIGSTOP).expect("SIGSTOP");
    let frozen_ns = monotonic_ns();
    let replaced = |o: &Observer| {
        o.process(role).is_some_and(|p| {
            p.restarts == 1 && p.state == ProcessState::Running as u32 && p.pid != pid
        })
    };
    let replaced_while_frozen = obs.wait_for(FROZEN, replaced);
    // Gone already when the launcher dealt with it, otherwise it goes on from here.
    let _ = kill(Pid::from_raw(pid as i32), Signal::SIGCONT);
    let status = obs.process(role);
    assert!(
        replaced_while_frozen || obs.wait_for(BOUND, replaced),
        "{role} (pid {pid}) frozen for {FROZEN:?} was not replaced: {status:?}"
    );
    let ready_ns = obs.process(role).map_or(0, |p| p.ready_stamp_ns);
    eprintln!(
        "{role}: frozen -> replaced and ready {:.0} ms",
        (ready_ns - frozen_ns) as f64 / 1e6
    );
    goes_on(&mut obs, role, pid, ready_ns);
    for other in Role::SERVICE_SET.into_iter().filter(|r| *r != role) {
        let p = obs.process(other).expect("a status");
        assert_eq!(p.restarts, 0, "{other} restarted when {role} hung: {p:?}");
    }
    drop(obs);
    let (_set, stderr, log) = stop(set);
    let named = format!("{role} (pid {pid}) hung: no {} for ", output_of(role));
    assert!(
        stderr.contains(&named) && stderr.contains("; killing it"),
        "the launcher did not say {named:?}...:\n{stderr}"
    );
    let quiet_from = frozen_ns + (SAMPLE_DEADLINE_MS + PERIOD_MS) * 1_000_000;
    let drove = drives_between(&log, quiet_from, ready_ns);
    assert!(
        drove.is_empty(),
        "{role}: motors driven while it was hung: {drove:?}"
    );
}

#[test]
fn each_process_frozen_for_three_seconds_is_named_killed_and_restarted() {
    check_each_row(&Role::SERVICE_SET, |&role| frozen_for_three_seconds(role));
}

#[test]
fn a_watchdog_that_hangs_once_ready_is_named_killed_and_replaced() {
    let robot = unique_robot("hung-watchdog");
    let fixture = "fixture-hang-after-ready";
    let config = FixtureConfig::new(&[(Role::Watchdog, fixture)], "", "");
    let set = LauncherGuard::realtime_with(&robot, PERIOD_MS, &config.run_args());
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    // The fixture's first start hangs; the launcher's restart runs the real watchdog.
    let replaced = obs.wait_for(BOUND, |o| {
        o.process(Role::Watchdog)
            .is_some_and(|p| p.restarts == 1 && p.state == ProcessState::Running as u32)
    });
    assert!(
        replaced,
        "the hung watchdog was not replaced: {:?}",
        obs.status.latest()
    );
    let ready_ns = obs.process(Role::Watchdog).map_or(0, |p| p.ready_stamp_ns);
    let starts = fixture_starts(set.out.path(), fixture, Role::Watchdog);
    let [hung, _replacement] = starts[..] else {
        panic!("the fixture was started {} times: {starts:?}", starts.len());
    };
    goes_on(&mut obs, Role::Watchdog, hung, ready_ns);
    drop(obs);
    let (_set, stderr, log) = stop(set);
    let named = format!("watchdog (pid {hung}) hung: no verdict for ");
    assert!(
        stderr.contains(&named),
        "the launcher did not say {named:?}...:\n{stderr}"
    );
    // Nothing is driven without the watchdog's verdict.
    let drove = drives_between(&log, 0, ready_ns);
    assert!(
        drove.is_empty(),
        "motors driven before there was a watchdog: {drove:?}"
    );
}
