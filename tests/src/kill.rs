//! Killing one process of a running real-time set with SIGKILL, and what must follow: the
//! robot stops, the process comes back from where it was, samples flow again and learning
//! goes on (for the fault-injection tests and the Python learner's).

use std::time::Duration;

use phototaxis_runtime::motor_log::{self, MotorEvent};
use phototaxis_runtime::resume;
use phototaxis_types::payloads::bridge_to_sensor::FRAME_PLACED;
use phototaxis_types::payloads::{ProcessState, RawFrame};
use phototaxis_types::Role;

use crate::*;

pub const PERIOD_MS: u64 = 20;
/// The sample deadline of a real-time run: `watchdog.realtime_stale_periods` (3) periods.
pub const SAMPLE_DEADLINE_MS: u64 = 3 * PERIOD_MS;
pub const BOUND: Duration = Duration::from_secs(20);

/// Kills `role` of a running real-time set driven by `bridge` (with `more` arguments of
/// `phototaxis run`) and checks what must follow.
pub fn kill_and_recover(role: Role, bridge: Bridge, more: &[String]) {
    let robot = unique_robot(&format!("kill-{}", role.as_str()));
    let fake_robot = (bridge == Bridge::Hw).then(FakeRobot::start);
    let mut args = fake_robot.as_ref().map_or(Vec::new(), FakeRobot::run_args);
    args.extend_from_slice(more);
    let set = LauncherGuard::realtime_with(&robot, PERIOD_MS, &args);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    let learning = obs.wait_for(BOUND, |o| {
        o.all_running() && o.state_log.last().is_some_and(|s| s.updates >= 20)
    });
    assert!(
        learning,
        "{robot}: the set did not come up and learn: status {:?}",
        obs.status.latest()
    );

    let before = *obs.state_log.last().expect("a learner state");
    let frame_before = *obs.frame_log.last().expect("a frame");
    let pid = kill_via_cli(&robot, role);
    // Taken when `phototaxis kill` has returned, so the process is surely dead from here on
    // (the kill itself was a little earlier).
    let kill_ns = monotonic_ns();
    assert!(
        wait_until(BOUND, || !is_alive(pid)),
        "{role} (pid {pid}) survived SIGKILL"
    );

    let respawned = obs.wait_for(BOUND, |o| {
        o.process(role).is_some_and(|p| {
            p.restarts == 1 && p.state == ProcessState::Running as u32 && p.pid != pid
        })
    });
    assert!(
        respawned,
        "{role} was not respawned: {:?}",
        obs.process(role)
    );
    // `phototaxis status --json`, from another process, shows the restart.
    let json = phototaxis_ok(&["status", "--robot", &robot, "--json"]);
    let name = format!("\"name\":\"{}\"", role.as_str());
    let entry = json.split("{\"last_exit\"").find(|e| e.contains(&name));
    let entry = entry.unwrap_or_else(|| panic!("{role} missing from {json}"));
    assert!(
        entry.contains("\"restarts\":1") && entry.contains("\"state\":\"running\""),
        "{json}"
    );
    let flowing = obs.wait_for(BOUND, |o| {
        o.samples.latest().is_some_and(|s| s.stamp_ns > kill_ns)
    });
    assert!(flowing, "no sample after the kill of {role}");
    let goes_on = obs.wait_for(BOUND, |o| {
        o.state_log
            .last()
            .is_some_and(|s| s.updates >= before.updates + 10)
    });
    assert!(
        goes_on,
        "learning did not go on after the kill of {role}: last {:?}",
        obs.state_log.last().map(|s| s.updates)
    );

    // The learner keeps its weights: the first state after the kill continues the last one
    // before it, changed at most by one NLMS update of the pending action's row.
    let last_before = obs
        .state_log
        .iter()
        .rev()
        .find(|s| s.stamp_ns < kill_ns)
        .copied()
        .unwrap_or(before);
    let first_after = obs
        .state_log
        .iter()
        .find(|s| s.stamp_ns > kill_ns)
        .copied()
        .expect("a state after");
    assert!(
        first_after.updates == last_before.updates
            || first_after.updates == last_before.updates + 1,
        "{role}: updates {} before the kill, {} after",
        last_before.updates,
        first_after.updates
    );
    for (i, (a, b)) in last_before
        .weights
        .iter()
        .zip(first_after.weights.iter())
        .enumerate()
    {
        let in_learned_row = first_after.updates > last_before.updates
            && i / 3 == last_before.pending_action as usize;
        assert!(
            in_learned_row || a == b,
            "{role}: weight {i} changed across the kill: {a} -> {b}"
        );
    }

    if role == Role::Bridge {
        // The respawned bridge comes back with the robot where it was: the frame it resumes
        // from is the last one its predecessor published (the launcher's resume file), at
        // most one step after the last one this test saw, and it publishes it again first.
        let resume: RawFrame =
            phototaxis_runtime::resume::read(&resume::path(set.out.path(), Role::Bridge))
                .expect("the launcher wrote the bridge's resume file");
        let first_new = obs
            .frame_log
            .iter()
            .find(|f| f.stamp_ns > kill_ns)
            .copied()
            .expect("a frame after");
        let last_old = obs
            .frame_log
            .iter()
            .rev()
            .find(|f| f.stamp_ns < kill_ns)
            .copied()
            .unwrap_or(frame_before);
        // (Bits: a real robot's pose is unknown, NaN.)
        assert_eq!(
            (
                first_new.seq,
                first_new.pose.map(f64::to_bits),
                first_new.episode
            ),
            (resume.seq, resume.pose.map(f64::to_bits), resume.episode)
        );
        assert!(
            resume.seq == last_old.seq || resume.seq == last_old.seq + 1,
            "resumed at {} after {}",
            resume.seq,
            last_old.seq
        );
        let moved = ((resume.pose[0] - last_old.pose[0]).powi(2)
            + (resume.pose[1] - last_old.pose[1]).powi(2))
        .sqrt();
        assert!(
            moved.is_nan() || moved < 8.0 || resume.flags & FRAME_PLACED != 0,
            "the robot jumped {moved:.1} cm across the respawn"
        );
    }
    let ready_again_ns = obs.process(role).map(|p| p.ready_stamp_ns).unwrap_or(0);
    assert!(
        ready_again_ns > kill_ns,
        "{role}: ready stamp {ready_again_ns} is not after the kill"
    );
    drop(obs);
    let (set, log) = stop_and_read_motor_log(set);

    // The motor log: stopped after the kill, never driven between the sample deadline (plus
    // one period) and the moment the respawned process was ready.
    let quiet_from = kill_ns + (SAMPLE_DEADLINE_MS + PERIOD_MS) * 1_000_000;
    let drove: Vec<_> = log
        .iter()
        .filter(|e| {
            e.event == MotorEvent::Drive && e.time_ns > quiet_from && e.time_ns < ready_again_ns
        })
        .collect();
    assert!(
        drove.is_empty(),
        "{role}: motors driven while the set was broken: {drove:?}"
    );
    // The stop is lifted as soon as the set is whole again: the watchdog looks for the
    // replacement on every check while a process is missing (it once waited for its 5 s
    // full list, so this failed for about half the kills).
    let driving_again = log
        .iter()
        .find(|e| e.event == MotorEvent::Drive && e.time_ns > ready_again_ns)
        .unwrap_or_else(|| panic!("{role}: never driven after the respawn: {log:?}"));
    let lift_ms = (driving_again.time_ns - ready_again_ns) as f64 / 1e6;
    eprintln!("{role}: respawned and ready -> driving again {lift_ms:.1} ms");
    assert!(
        lift_ms < 2500.0,
        "{role}: driven again only {lift_ms:.0} ms after the respawned process was ready"
    );
    if role != Role::Bridge && role != Role::Watchdog {
        let stop = log
            .iter()
            .find(|e| e.event == MotorEvent::Stop && e.time_ns > kill_ns);
        let stop =
            stop.unwrap_or_else(|| panic!("{role}: no stop in the motor log after the kill"));
        eprintln!(
            "{role}: kill -> stop at the bridge {:.1} ms",
            (stop.time_ns - kill_ns) as f64 / 1e6
        );
    }
    let episodes = read_episodes(&set.episodes_csv());
    for (i, e) in episodes.iter().enumerate() {
        assert_eq!(
            e.episode as usize,
            i + 1,
            "episodes are numbered without gaps or repeats: {episodes:?}"
        );
    }
}

/// Stops the set; its motor log, which must show no drive on an expired command.
pub fn stop_and_read_motor_log(
    set: LauncherGuard,
) -> (LauncherGuard, Vec<motor_log::MotorLogEntry>) {
    let set = set.interrupt(BOUND);
    let log = motor_log::read(set.out.path()).expect("motor log");
    assert!(
        log.iter().all(|e| !e.drove_on_expired_command()),
        "a command was driven past its deadline"
    );
    (set, log)
}
