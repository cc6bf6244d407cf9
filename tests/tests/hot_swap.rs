//! Hot-swapping the learner process while the robot runs: state hand-over, generation
//! fencing, no lost or doubled step, policy changes, checkpoints that survive kill -9.

use std::time::Duration;

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_actuator::ActionCounters;
use phototaxis_experiment::inprocess;
use phototaxis_learner::checkpoint;
use phototaxis_system_tests::*;
use phototaxis_types::config::RobotConfig;
use phototaxis_types::payloads::{Handover, HandoverKind, LearnerState};
use phototaxis_types::Role;
use rand::{Rng, SeedableRng};

const BOUND: Duration = Duration::from_secs(60);

fn counters(set: &LauncherGuard) -> ActionCounters {
    phototaxis_runtime::resume::read(&set.out.path().join("actuator-counters.toml"))
        .expect("actuator counters")
}

fn stop(set: LauncherGuard) -> LauncherGuard {
    set.interrupt(BOUND)
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = values.collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

#[test]
fn fifty_swaps_during_a_lockstep_run_lose_no_step_and_keep_the_weights() {
    let robot = unique_robot("swap50");
    let set = LauncherGuard::run(&robot, &["--episodes", "100000", "--seed", "5"]);
    set.wait_up(BOUND);
    let recorder = StreamRecorder::<Handover>::start(&robot);
    let mut obs = Observer::new(&robot);
    for i in 0..50u64 {
        let out = phototaxis_ok(&["swap-learner", "--robot", &robot]);
        assert!(
            out.contains(&format!("generation {} active (handed over)", i + 2)),
            "swap {i}: {out}"
        );
        obs.poll();
    }
    assert!(obs.wait_for(BOUND, |o| o
        .state_log
        .last()
        .is_some_and(|s| s.generation == 51)));
    let handovers = recorder.finish();
    drop(obs);
    let set = stop(set);

    // Every sample answered by exactly one learner: the actuator saw no sample answered by
    // two generations and none skipped.
    let c = counters(&set);
    assert_eq!(
        (c.duplicates, c.gaps, c.fenced, c.highest_generation),
        (0, 0, 0, 51),
        "{c:?}"
    );

    // Each new learner starts with exactly the old learner's last state.
    for generation in 2..=51u64 {
        handed_over(&handovers, generation);
    }

    // The learning curve is the one of a run without swaps (same seed, same episodes).
    let episodes = read_episodes(&set.episodes_csv());
    assert!(
        episodes.len() >= 20,
        "too few episodes to compare: {}",
        episodes.len()
    );
    let mut config = RobotConfig::default();
    config.run.seed = 5;
    config.run.episodes = episodes.len() as u32;
    let reference = inprocess::run(&config).0;
    let swapped_mean = mean(episodes[1..].iter().map(|e| e.steps as f64));
    let reference_mean = mean(reference[1..].iter().map(|s| s.steps as f64));
    assert!(
        (swapped_mean - reference_mean).abs() < 0.25 * reference_mean,
        "mean steps over episodes 2..{}: {swapped_mean:.1} with swaps, {reference_mean:.1} without",
        episodes.len()
    );
}

/// The counters of `generation`'s learner: when it became active and the newest seen.
fn counters_of(obs: &mut Observer, generation: u64) -> (LearnerState, LearnerState) {
    let got = obs.wait_for(BOUND, |o| {
        let active = o
            .handover_log
            .iter()
            .any(|h| h.kind == HandoverKind::Active as u32 && h.from_generation == generation);
        let later = o
            .state_log
            .iter()
            .filter(|s| s.generation == generation)
            .count()
            > 0;
        active
            && later
            && o.state_log
                .last()
                .is_some_and(|s| s.generation == generation && s.decisions > 0)
    });
    assert!(got, "generation {generation} did not become active");
    let start = obs
        .handover_log
        .iter()
        .find(|h| h.kind == HandoverKind::Active as u32 && h.from_generation == generation)
        .map(|h| h.state)
        .unwrap();
    // Let it decide a few hundred times.
    let decided = obs.wait_for(BOUND, |o| {
        o.state_log
            .last()
            .is_some_and(|s| s.decisions >= start.decisions + 300)
    });
    assert!(decided, "generation {generation} made too few decisions");
    (start, *obs.state_log.last().unwrap())
}

fn exploration_rate(start: &LearnerState, end: &LearnerState) -> f64 {
    (end.explorations - start.explorations) as f64 / (end.decisions - start.decisions) as f64
}

#[test]
fn swapping_to_another_policy_changes_it_from_the_next_step() {
    let robot = unique_robot("policy");
    let set = LauncherGuard::run(&robot, &["--episodes", "100000", "--seed", "6"]);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);

    phototaxis_ok(&["swap-learner", "--robot", &robot, "--epsilon", "1.0"]);
    let (a, b) = counters_of(&mut obs, 2);
    let random = exploration_rate(&a, &b);
    assert!(
        random > 0.6,
        "epsilon 1: {random:.2} of the actions explored"
    );

    phototaxis_ok(&["swap-learner", "--robot", &robot, "--epsilon", "0"]);
    let (a, b) = counters_of(&mut obs, 3);
    assert_eq!(b.explorations, a.explorations, "epsilon 0 never explores");

    phototaxis_ok(&[
        "swap-learner",
        "--robot",
        &robot,
        "--policy",
        "softmax",
        "--tau",
        "1000000",
    ]);
    let (a, b) = counters_of(&mut obs, 4);
    let hot = exploration_rate(&a, &b);
    assert!(
        hot > 0.6,
        "softmax at a huge temperature is uniform: {hot:.2} explored"
    );

    phototaxis_ok(&[
        "swap-learner",
        "--robot",
        &robot,
        "--policy",
        "softmax",
        "--tau",
        "0.000001",
    ]);
    let (a, b) = counters_of(&mut obs, 5);
    assert_eq!(
        b.explorations, a.explorations,
        "softmax near zero temperature is greedy"
    );
    drop(obs);
    stop(set);
}

#[test]
fn kill_9_of_the_learner_never_leaves_an_unreadable_checkpoint() {
    let robot = unique_robot("ckpt");
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("robot.toml");
    // A checkpoint on every step: the kills land in the middle of writes.
    std::fs::write(&config, "[learner]\ncheckpoint_every_steps = 1\n[supervisor]\nmax_restarts = 50\nbackoff_max_ms = 50\n").unwrap();
    let config = config.to_string_lossy().into_owned();
    let set = LauncherGuard::run(&robot, &["--config", &config, "--episodes", "100000"]);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    let path = checkpoint::path(set.out.path());
    let mut rng = rand::rngs::StdRng::seed_from_u64(17);
    // A learner killed before its first step has written no checkpoint yet: nothing to read
    // is not an unreadable file, so the kills start once there is one.
    assert!(
        wait_until(BOUND, || matches!(
            checkpoint::load(&path, &robot),
            Ok(Some(_))
        )),
        "no checkpoint written: {:?}",
        checkpoint::load(&path, &robot)
    );
    for i in 0..20 {
        assert!(obs.wait_for(BOUND, |o| o
            .process(Role::Learner)
            .is_some_and(|p| p.restarts == i && p.state == 2)));
        std::thread::sleep(Duration::from_millis(rng.random_range(0..30)));
        let pid = obs.process(Role::Learner).unwrap().pid;
        kill(Pid::from_raw(pid as i32), Signal::SIGKILL).unwrap();
        assert!(wait_until(BOUND, || !is_alive(pid)));
        let loaded = checkpoint::load(&path, &robot);
        assert!(matches!(loaded, Ok(Some(_))), "after kill {i}: {loaded:?}");
    }
    assert!(obs.wait_for(BOUND, |o| o
        .process(Role::Learner)
        .is_some_and(|p| p.restarts == 20 && p.state == 2)));
    drop(obs);
    let _kept = stop(set);
    let aside: Vec<_> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("unreadable"))
        .collect();
    assert!(
        aside.is_empty(),
        "checkpoints were found unreadable: {aside:?}"
    );
    assert!(checkpoint::load(&path, &robot).unwrap().is_some());
}

#[test]
fn a_hung_learner_is_replaced_from_the_last_checkpoint() {
    let robot = unique_robot("hung");
    let set = LauncherGuard::run(&robot, &["--episodes", "100000"]);
    set.wait_up(BOUND);
    let mut obs = Observer::new(&robot);
    let path = checkpoint::path(set.out.path());
    assert!(
        wait_until(BOUND, || matches!(
            checkpoint::load(&path, &robot),
            Ok(Some(_))
        )),
        "no checkpoint written"
    );
    assert!(obs.wait_for(BOUND, |o| o.process(Role::Learner).is_some()));
    let hung = obs.process(Role::Learner).unwrap().pid;
    kill(Pid::from_raw(hung as i32), Signal::SIGSTOP).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let saved = checkpoint::load(&path, &robot).unwrap().unwrap();
    let out = phototaxis_ok(&[
        "swap-learner",
        "--robot",
        &robot,
        "--handover-timeout-ms",
        "300",
    ]);
    assert!(
        out.contains("generation 2 active (from the last checkpoint)"),
        "{out}"
    );
    assert!(obs.wait_for(BOUND, |o| o
        .handover_log
        .iter()
        .any(|h| h.kind == HandoverKind::Active as u32)));
    let active = obs
        .handover_log
        .iter()
        .find(|h| h.kind == HandoverKind::Active as u32)
        .unwrap()
        .state;
    assert_eq!(
        active.weights, saved.weights,
        "the new learner starts from the checkpoint"
    );
    assert!(obs
        .wait_for(BOUND, |o| o.state_log.last().is_some_and(|s| s.generation
            == 2
            && s.updates > saved.updates + 10)));
    drop(obs);
    stop(set);
    assert!(!is_alive(hung), "the hung learner was ended");
}

#[test]
fn a_swap_is_refused_while_several_runs_are_in_flight_and_the_set_goes_on() {
    let robot = unique_robot("swap-lanes");
    let args = ["--runs", "3", "--in-flight", "3", "--episodes", "100000"];
    let set = LauncherGuard::run(&robot, &args);
    set.wait_up(BOUND);
    let output = std::process::Command::new(bin("phototaxis"))
        .args(["swap-learner", "--robot", &robot])
        .output_tied()
        .expect("run phototaxis swap-learner");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(
        output.status.code(),
        Some(phototaxis_types::exit::RUNTIME_FAILURE),
        "{stderr}"
    );
    assert!(
        stderr.contains("swap refused") && stderr.contains("run.in_flight"),
        "{stderr}"
    );
    // The learner that refused goes on answering: samples keep coming.
    let mut obs = Observer::new(&robot);
    let first = obs.wait_for(BOUND, |o| o.samples.latest().is_some());
    let seen = obs.samples.latest().map(|s| s.seq);
    let flowing = obs.wait_for(BOUND, |o| {
        first && o.samples.latest().map(|s| s.seq) > seen && o.all_running()
    });
    assert!(
        flowing,
        "the set stopped after the refused swap: {:?}",
        obs.status.latest()
    );
    drop(obs);
    let set = stop(set);
    assert_no_leftovers(&set.robot);
}
