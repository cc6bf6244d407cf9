//! Fault injection with real processes: kill each process of a running set (and the
//! launcher) with SIGKILL and check that the robot stops, the process comes back, samples
//! flow again and learning goes on where it was. The per-process kills run against both
//! bridges: the simulated robot and `hw-bridge` with an `ev3-agent` on a fake brick.

use std::time::Duration;

use nix::sys::signal::Signal;
use phototaxis_runtime::motor_log::{self, MotorEvent};
use phototaxis_system_tests::*;
use phototaxis_types::Role;

use phototaxis_system_tests::kill::{kill_and_recover, stop_and_read_motor_log, BOUND, PERIOD_MS};

/// Each process of the set killed on each bridge, the simulated robot and `hw-bridge` with
/// an `ev3-agent` on a fake brick: the same checks for every row.
#[test]
fn each_killed_process_stops_the_robot_and_recovers_on_both_bridges() {
    let rows = [
        (Role::Sensor, Bridge::Sim, "the robot stops and recovers"),
        (Role::Sensor, Bridge::Hw, "the robot stops and recovers"),
        (Role::Actuator, Bridge::Sim, "the robot stops and recovers"),
        (Role::Actuator, Bridge::Hw, "the robot stops and recovers"),
        (Role::Learner, Bridge::Sim, "the learner keeps its weights"),
        (Role::Learner, Bridge::Hw, "the learner keeps its weights"),
        (Role::Watchdog, Bridge::Sim, "the episode counts are kept"),
        (Role::Watchdog, Bridge::Hw, "the episode counts are kept"),
        (Role::Bridge, Bridge::Sim, "the robot resumes where it was"),
        (Role::Bridge, Bridge::Hw, "the robot resumes where it was"),
    ];
    check_each_row(&rows, |&(role, bridge, _)| {
        kill_and_recover(role, bridge, &[])
    });
}

#[test]
fn killing_the_launcher_stops_every_child_and_a_new_run_cleans_up() {
    let robot = unique_robot("kill-launcher");
    let scratch = tempfile::tempdir().expect("scratch folder");
    let recording = scratch.path().join("run.mcap");
    // The recorder and the gateway too: every child of the launcher goes with it.
    let more = [
        "--record".to_string(),
        recording.display().to_string(),
        "--zenoh-listen".to_string(),
        "local".to_string(),
    ];
    let mut set = LauncherGuard::realtime_with(&robot, PERIOD_MS, &more);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    let up = obs.wait_for(BOUND, |o| o.all_running() && o.samples.latest().is_some());
    assert!(
        up,
        "set did not come up: {:?} {:?}",
        obs.status.latest(),
        obs.samples.latest()
    );
    let mut children = Vec::new();
    let all = wait_until(BOUND, || {
        children = children_of(set.pid());
        children.len() == 7
    });
    let names: Vec<_> = children.iter().map(|p| exe_name(*p)).collect();
    assert!(all, "not the set, recorder and gateway: {names:?}");
    drop(obs);
    set.signal(Signal::SIGKILL);
    let killed = std::time::Instant::now();
    let mut ended: Vec<(u32, u128)> = Vec::new();
    let gone = wait_until(Duration::from_secs(1), || {
        for pid in &children {
            if !is_alive(*pid) && !ended.iter().any(|(p, _)| p == pid) {
                ended.push((*pid, killed.elapsed().as_millis()));
            }
        }
        ended.len() == children.len()
    });
    eprintln!("ended (pid, ms after the kill): {ended:?}");
    let left: Vec<_> = children
        .iter()
        .filter(|pid| is_alive(**pid))
        .map(|pid| (pid, exe_name(*pid)))
        .collect();
    assert!(
        gone,
        "children alive 1 s after the launcher's SIGKILL: {left:?}"
    );
    eprintln!(
        "every child of the killed launcher ({names:?}) ended within {} ms",
        killed.elapsed().as_millis()
    );
    let (status, _, _) = set.wait(BOUND);
    assert!(status.code().is_none(), "the launcher was killed: {status}");
    let log = motor_log::read(set.out.path()).expect("motor log");
    assert_eq!(
        log.last().map(|e| e.event),
        Some(MotorEvent::Stop),
        "the bridge stopped the motors last"
    );

    // The crash left the launcher's iceoryx2 files; the next run of the robot removes them.
    let mut again = LauncherGuard::run(&robot, &["--episodes", "2"]);
    let (status, stdout, stderr) = again.wait(BOUND);
    assert!(status.success(), "{status}\n{stdout}\n{stderr}");
    assert_eq!(read_episodes(&again.episodes_csv()).len(), 2);
    assert_no_leftovers(&robot);
}

#[test]
fn chaos_run_of_fifty_kills_keeps_every_invariant() {
    let robot = unique_robot("chaos");
    let out = tempfile::tempdir().unwrap();
    let output = std::process::Command::new(bin("phototaxis"))
        .args([
            "chaos", "--robot", &robot, "--kills", "50", "--seed", "3", "--quiet", "--out",
        ])
        .arg(out.path())
        .output_tied()
        .expect("run chaos");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "chaos failed: {}\n{stdout}",
        output.status
    );
    assert!(
        stdout.contains("[ok] every planned kill happened: 50 of 50 kills"),
        "{stdout}"
    );
    assert_chaos_held(&stdout, &[]);
    eprintln!("{stdout}");
    assert_no_leftovers(&robot);
}

#[test]
fn a_stopped_and_resumed_process_goes_on_without_a_restart() {
    use nix::sys::signal::kill;
    use nix::unistd::Pid;
    let robot = unique_robot("stop-cont");
    let set = LauncherGuard::realtime(&robot, PERIOD_MS);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    let up = obs.wait_for(BOUND, |o| o.all_running() && o.samples.latest().is_some());
    assert!(up, "set did not come up: {:?}", obs.status.latest());
    // What Ctrl-Z and `fg` (or a debugger) do to a process: it waits, stopped, far past
    // every deadline, then goes on. Its interrupted wait must not end it.
    let mut paused = vec![(None, set.pid())];
    paused.extend(Role::SERVICE_SET.map(|role| {
        let pid = obs.process(role).expect("a status").pid;
        (Some(role), pid)
    }));
    for (role, pid) in paused {
        let what = role.map_or("launcher", Role::as_str);
        kill(Pid::from_raw(pid as i32), Signal::SIGSTOP).expect("SIGSTOP");
        std::thread::sleep(Duration::from_millis(300));
        kill(Pid::from_raw(pid as i32), Signal::SIGCONT).expect("SIGCONT");
        let resumed_ns = monotonic_ns();
        let updates = obs.state_log.last().map_or(0, |s| s.updates);
        let goes_on = obs.wait_for(BOUND, |o| {
            o.samples.latest().is_some_and(|s| s.stamp_ns > resumed_ns)
                && o.state_log
                    .last()
                    .is_some_and(|s| s.updates >= updates + 10)
        });
        assert!(
            goes_on,
            "the set did not go on after {what} was stopped and resumed: {:?}",
            obs.status.latest()
        );
        assert!(is_alive(pid), "{what} (pid {pid}) ended after SIGCONT");
        for role in Role::SERVICE_SET {
            let p = obs.process(role).expect("a status");
            assert_eq!(
                p.restarts, 0,
                "{role} restarted after {what} was stopped and resumed: {p:?}"
            );
        }
    }
    drop(obs);
    stop_and_read_motor_log(set);
}

/// Complete rows `episodes.csv` holds so far (it is being written).
fn episodes_written(path: &std::path::Path) -> usize {
    std::fs::read_to_string(path).map_or(0, |text| text.matches('\n').count().saturating_sub(1))
}

/// Starts a lockstep set with three runs in flight and waits until it has finished a few
/// episodes.
fn runs_in_flight(tag: &str, episodes: u32) -> (String, LauncherGuard) {
    let robot = unique_robot(tag);
    let episodes = episodes.to_string();
    let args = ["--runs", "3", "--in-flight", "3", "--episodes", &episodes];
    let set = LauncherGuard::run(&robot, &args);
    let csv = set.episodes_csv();
    assert!(
        wait_until(Duration::from_secs(60), || episodes_written(&csv) >= 3),
        "{robot}: no episodes after 60 s: {} rows",
        episodes_written(&csv)
    );
    (robot, set)
}

#[test]
fn with_runs_in_flight_a_killed_sensor_comes_back_and_every_run_finishes() {
    let (robot, mut set) = runs_in_flight("lanes-sensor", 150);
    let pid = kill_via_cli(&robot, Role::Sensor);
    assert!(
        wait_until(BOUND, || !is_alive(pid)),
        "sensor (pid {pid}) survived SIGKILL"
    );
    let (status, stdout, stderr) = set.wait(Duration::from_secs(180));
    assert!(
        status.success(),
        "{status}\nstdout:\n{stdout}\nstderr:\n{stderr}"
    );
    assert!(
        stdout.contains(", 1 restarts;"),
        "the sensor was restarted once: {stdout}"
    );
    let rows = read_episodes(&set.episodes_csv());
    for run in 0..3 {
        let episodes: Vec<u32> = rows
            .iter()
            .filter(|r| r.run == run)
            .map(|r| r.episode)
            .collect();
        assert_eq!(
            episodes,
            (1..=150).collect::<Vec<u32>>(),
            "run {run}: every episode once, in order"
        );
    }
    let log = motor_log::read(set.out.path()).expect("motor log");
    assert_eq!(log.last().map(|e| e.event), Some(MotorEvent::Stop));
    assert_no_leftovers(&robot);
}

#[test]
fn with_runs_in_flight_a_killed_learner_stops_the_set_and_keeps_the_finished_episodes() {
    let (robot, mut set) = runs_in_flight("lanes-learner", 1000);
    let pid = kill_via_cli(&robot, Role::Learner);
    let (status, stdout, stderr) = set.wait(BOUND);
    assert_eq!(
        status.code(),
        Some(phototaxis_types::exit::RUNTIME_FAILURE),
        "stdout:\n{stdout}\nstderr:\n{stderr}"
    );
    assert!(
        stderr.contains("learner") && stderr.contains("run.in_flight"),
        "the reason names the learner and run.in_flight: {stderr}"
    );
    assert!(!is_alive(pid), "the learner {pid} is dead");
    // Every episode finished before the kill is in the file, whole.
    let rows = read_episodes(&set.episodes_csv());
    assert!(rows.len() >= 3, "{rows:?}");
    let log = motor_log::read(set.out.path()).expect("motor log");
    assert_eq!(
        log.last().map(|e| e.event),
        Some(MotorEvent::Stop),
        "the robot was left stopped"
    );
    assert_no_leftovers(&robot);
}

/// A lockstep set finishes episodes faster than a frozen launcher could keep their summaries
/// (the stream holds 256): the watchdog holds its verdicts while the launcher lags, and
/// every episode reaches `episodes.csv`.
#[test]
fn a_frozen_launcher_loses_no_episode_of_a_lockstep_run() {
    use std::time::Instant;
    const EPISODES: usize = 1500;
    let robot = unique_robot("frozen-lockstep");
    let episodes = EPISODES.to_string();
    let mut set = LauncherGuard::run(&robot, &["--episodes", &episodes, "--seed", "5", "--quiet"]);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    let running = obs.wait_for(BOUND, |o| o.frame_log.len() >= 100);
    assert!(running, "{robot}: no frames");
    drop(obs);
    // Long enough for a debug build's set to finish more episodes than the stream holds.
    set.signal(Signal::SIGSTOP);
    let frozen = Instant::now();
    std::thread::sleep(Duration::from_secs(8));
    set.signal(Signal::SIGCONT);
    eprintln!(
        "the launcher was frozen {} ms",
        frozen.elapsed().as_millis()
    );
    let (status, stdout, stderr) = set.wait(Duration::from_secs(300));
    assert!(status.success(), "{status}\n{stdout}\n{stderr}");
    let rows = read_episodes(&set.episodes_csv());
    assert_eq!(rows.len(), EPISODES, "episodes lost: {stderr}");
    assert_no_leftovers(&robot);
}
