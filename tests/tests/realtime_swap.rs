//! Learner hand-overs in real time: every swap hands over, no sample is answered twice or
//! skipped. Whether a swap misses a control period is a timing figure, measured by
//! `phototaxis swap-learner --repeat N` against a release build (docs/safety.md), not asserted here:
//! a debug build's process start on two shared cores can starve the loop by itself. Alone in
//! its test binary so that no other test competes for the cores.

use std::time::Duration;

use phototaxis_actuator::ActionCounters;
use phototaxis_system_tests::*;

const BOUND: Duration = Duration::from_secs(60);

#[test]
fn real_time_swaps_hand_over_every_sample_exactly_once() {
    let robot = unique_robot("rtswap");
    let set = LauncherGuard::realtime(&robot, 20);
    set.wait_up(BOUND);
    let obs = Observer::new(&robot);
    let before = read_episodes(&set.episodes_csv()).len();
    let out = phototaxis_ok(&["swap-learner", "--robot", &robot, "--repeat", "10"]);
    assert_eq!(out.matches("(handed over)").count(), 10, "{out}");
    eprintln!("{out}");
    // Wait for two more finished episodes, so one ran entirely after the swaps began.
    let csv = set.episodes_csv();
    assert!(
        wait_until(BOUND, || read_episodes(&csv).len() >= before + 2),
        "episodes stopped"
    );
    drop(obs);
    let set = set.interrupt(BOUND);
    let episodes = read_episodes(&set.episodes_csv());
    let idle: u32 = episodes.iter().map(|e| e.idle_steps).sum();
    eprintln!(
        "periods without a drive (any cause) in {} episodes: {idle}",
        episodes.len()
    );
    let c: ActionCounters =
        phototaxis_runtime::resume::read(&set.out.path().join("actuator-counters.toml"))
            .expect("actuator counters");
    assert_eq!(
        (c.duplicates, c.gaps, c.highest_generation),
        (0, 0, 11),
        "{c:?}"
    );
}
