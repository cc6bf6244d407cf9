//! Fleet learning (`[learner.share]`) through the process sets: a fleet of four that shares
//! its weights converges faster than four robots alone, over 30 seeds per robot; a robot
//! whose peer falls silent (its set frozen) goes on learning alone; two robots on two
//! "hosts" share through their Zenoh gateways, and learn on when one gateway is killed; a
//! robot that joins a running fleet starts from its weights; and the fleet experiment's CSV
//! is the same file for the same seed.

use std::time::{Duration, Instant};

use nix::sys::signal::Signal;
use phototaxis_runtime::ipc;
use phototaxis_system_tests::*;

const BOUND: Duration = Duration::from_secs(240);

/// Runs per robot of the convergence test (each robot's run k has its own seed).
const SEEDS: u32 = 30;
/// Sharing must take at most this fraction of the steps alone over episodes 1-5.
const FASTER: f64 = 0.9;

/// Mean steps per episode of one fleet from fleet.csv.
fn mean_steps(csv: &str, case: &str, robots: &str, sharing: &str, who: &str) -> Vec<f64> {
    csv.lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|r| r[0] == case && r[1] == robots && r[2] == sharing && r[3] == who)
        .map(|r| r[6].parse().expect("mean_steps"))
        .collect()
}

fn experiment(out: &std::path::Path, args: &[&str]) -> (String, String) {
    let dir = out.to_string_lossy().into_owned();
    let mut line = vec!["experiment", "fleet", "--out", &dir];
    line.extend(args);
    let stdout = phototaxis_ok(&line);
    let csv = std::fs::read_to_string(out.join("fleet.csv")).expect("fleet.csv");
    (stdout, csv)
}

#[test]
fn a_fleet_of_four_sharing_converges_faster_than_four_alone() {
    let out = tempfile::tempdir().unwrap();
    let seeds = SEEDS.to_string();
    let (stdout, csv) = experiment(
        out.path(),
        &[
            "--sizes",
            "4",
            "--runs",
            &seeds,
            "--seed",
            "300",
            "--healthy-only",
        ],
    );
    let alone = mean_steps(&csv, "healthy", "4", "off", "all");
    let shared = mean_steps(&csv, "healthy", "4", "on", "all");
    assert_eq!((alone.len(), shared.len()), (10, 10), "{csv}");
    let runs: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(5).unwrap())
        .collect();
    assert!(
        runs.iter().all(|r| *r == (4 * SEEDS).to_string()),
        "every episode over 4 x {SEEDS} runs: {runs:?}"
    );
    let early = |s: &[f64]| s[..5].iter().sum::<f64>();
    assert!(
        early(&shared) <= FASTER * early(&alone),
        "sharing: {:.1} steps over episodes 1-5, alone {:.1}: not at most {FASTER} x\n\
         sharing {shared:.1?}\nalone {alone:.1?}\n{stdout}",
        early(&shared),
        early(&alone)
    );
}

#[test]
fn the_fleet_experiments_csv_is_the_same_file_for_the_same_seed() {
    let args = [
        "--sizes",
        "1,2",
        "--runs",
        "3",
        "--episodes",
        "5",
        "--seed",
        "7",
    ];
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (_, first) = experiment(a.path(), &args);
    let (_, second) = experiment(b.path(), &args);
    assert!(
        first.contains("one-faulty,2,on,faulty,") && first.contains("healthy,2,on,all,"),
        "{first}"
    );
    assert_eq!(first, second, "two runs of seed 7 differ");
    for name in ["fleet-steps.png", "fleet-fault.png", "verdict.txt"] {
        assert!(a.path().join(name).is_file(), "{name} missing");
    }
}

/// A robot config of a two-robot fleet `fleet` (lockstep, one long run).
fn fleet_member(dir: &std::path::Path, fleet: &str, index: u32) -> std::path::PathBuf {
    let path = dir.join(format!("robot{index}.toml"));
    let text = format!(
        "[run]\nepisodes = 40\nseed = {}\n\
         [learner.share]\nfleet = {fleet:?}\nindex = {index}\nrobots = 2\nwait_ms = 300\n",
        10 + index
    );
    std::fs::write(&path, text).expect("write the config");
    path
}

/// Every process of a set: its launcher and the launcher's children.
fn set_processes(set: &LauncherGuard) -> Vec<u32> {
    let mut pids = vec![set.pid()];
    pids.extend(children_of(set.pid()));
    pids
}

fn signal_all(pids: &[u32], signal: Signal) {
    for pid in pids {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(*pid as i32), signal);
    }
}

#[test]
fn a_robot_whose_peer_vanishes_learns_on_alone() {
    let configs = tempfile::tempdir().unwrap();
    let fleet = unique_robot("fleet");
    let (a_name, b_name) = (unique_robot("fla"), unique_robot("flb"));
    let (a_config, b_config) = (
        fleet_member(configs.path(), &fleet, 0),
        fleet_member(configs.path(), &fleet, 1),
    );
    let mut a = LauncherGuard::run(&a_name, &["--config", a_config.to_str().unwrap()]);
    let b = LauncherGuard::run(&b_name, &["--config", b_config.to_str().unwrap()]);
    // Both learn together for a few episodes; then robot 1's set stops dead (SIGSTOP: no
    // farewell, no crash anyone could report): it is silent, as behind a cut link.
    let together = wait_until(BOUND, || {
        std::fs::read_to_string(a.episodes_csv()).is_ok_and(|t| t.lines().count() > 4)
    });
    assert!(
        together,
        "robot 0 did not finish 4 episodes within {BOUND:?}"
    );
    let b_episodes = std::fs::read_to_string(b.episodes_csv()).unwrap_or_default();
    assert!(
        b_episodes.lines().count() > 2,
        "robot 1 did not learn beside robot 0: {b_episodes}"
    );
    let frozen = set_processes(&b);
    signal_all(&frozen, Signal::SIGSTOP);
    let since = Instant::now();
    let (status, stdout, stderr) = a.wait(BOUND);
    let alone_for = since.elapsed();
    signal_all(&frozen, Signal::SIGKILL);
    drop(b);
    assert!(status.success(), "robot 0: {status}\n{stdout}\n{stderr}");
    let rows = read_episodes(&a.episodes_csv());
    assert_eq!(
        rows.len(),
        40,
        "robot 0 finished {} of 40 episodes",
        rows.len()
    );
    let silent = stderr.matches("fleet peer silent").count();
    assert_eq!(
        silent, 1,
        "robot 0 should have waited for its silent peer once, then gone on alone:\n{stderr}"
    );
    // It went on learning: its last ten episodes are shorter than its first three.
    let mean = |rows: &[EpisodeRow]| {
        rows.iter().map(|r| f64::from(r.steps)).sum::<f64>() / rows.len() as f64
    };
    let (first, last) = (mean(&rows[..3]), mean(&rows[30..]));
    assert!(
        last < first,
        "robot 0 did not go on learning: episodes 1-3 {first:.1} steps, 31-40 {last:.1}"
    );
    assert!(
        alone_for < BOUND / 2,
        "robot 0 took {alone_for:?} alone: it kept waiting for its peer"
    );
    // The dead peer's node is cleaned up by whoever comes next; then nothing is left.
    let fleet_prefix = format!("pxf_{fleet}_");
    ipc::clean_up_after_dead(&fleet_prefix);
    let left = ipc::leftover_files(&fleet_prefix);
    ipc::remove_leftover_files(&fleet_prefix);
    assert!(left.is_empty(), "the fleet's files were left: {left:?}");
    assert_no_leftovers(&a_name);
}

/// The rounds of robot `index` that reached the fleet stream of prefix `prefix` from
/// another host (relayed by a gateway), counted until `until` holds or `bound` passes.
fn count_relayed(
    fleet: &str,
    prefix: &str,
    index: u32,
    bound: Duration,
    mut until: impl FnMut(u64) -> bool,
) -> u64 {
    use phototaxis_types::payloads::learner_to_fleet::FLEET_RELAYED;
    use phototaxis_types::payloads::FleetWeights;
    let tool = ipc::RobotIpc::open_tool(fleet, prefix, "fleet-test").expect("a tool node");
    let inbox = tool.inbox::<FleetWeights>().expect("the fleet's stream");
    let mut seen = 0;
    wait_until(bound, || {
        let _ = inbox.drain(|m| {
            seen += u64::from(m.index == index && m.flags & FLEET_RELAYED != 0);
        });
        until(seen)
    });
    seen
}

#[test]
fn robots_on_two_hosts_share_through_their_gateways_and_learn_on_when_one_is_cut() {
    let configs = tempfile::tempdir().unwrap();
    let fleet = unique_robot("zfl");
    let port = free_port();
    // Two "hosts": each robot has its own fleet stream (its own prefix); only the gateways,
    // on loopback Zenoh, join them.
    let member = |index: u32, zenoh: String| {
        let path = configs.path().join(format!("robot{index}.toml"));
        let text = format!(
            "[run]\nepisodes = 40\nseed = {}\n\
             [learner.share]\nfleet = {fleet:?}\nindex = {index}\nrobots = 2\nwait_ms = 2000\n\
             prefix = \"pxf_{fleet}_h{index}_\"\n[zenoh]\ninsecure = true\n{zenoh}\n",
            20 + index
        );
        std::fs::write(&path, text).expect("write the config");
        path
    };
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let a_config = member(0, format!("listen = [{endpoint:?}]"));
    let b_config = member(1, format!("connect = [{endpoint:?}]"));
    let (a_name, b_name) = (unique_robot("zfa"), unique_robot("zfb"));
    let mut a = LauncherGuard::run(&a_name, &["--config", a_config.to_str().unwrap()]);
    let mut b = LauncherGuard::run(&b_name, &["--config", b_config.to_str().unwrap()]);
    let prefix_a = format!("pxf_{fleet}_h0_");
    let before = count_relayed(&fleet, &prefix_a, 1, BOUND, |n| n >= 5);
    assert!(
        before >= 5,
        "robot 1's rounds did not reach robot 0's host through the gateways: {before} seen"
    );
    // Cut the link: robot 1's gateway dies (its launcher may start another).
    let gateway = children_of(b.pid())
        .into_iter()
        .find(|pid| exe_name(*pid).is_some_and(|n| n == "zenoh-gateway"))
        .expect("robot 1's zenoh-gateway");
    let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(gateway as i32), Signal::SIGKILL);
    let (status, stdout, stderr) = a.wait(BOUND);
    assert!(status.success(), "robot 0: {status}\n{stdout}\n{stderr}");
    let rows = read_episodes(&a.episodes_csv());
    assert_eq!(
        rows.len(),
        40,
        "robot 0 finished {} of 40 episodes",
        rows.len()
    );
    let (b_status, b_stdout, b_stderr) = b.wait(BOUND);
    assert!(
        b_status.success(),
        "robot 1: {b_status}\n{b_stdout}\n{b_stderr}"
    );
    assert_eq!(
        read_episodes(&b.episodes_csv()).len(),
        40,
        "robot 1's episodes"
    );
    // A round sent while the gateway was down is lost: whoever waited for it went on
    // without it, after a wait (silent) or at the peer's next round (out of step); which
    // of the two depends on when the launcher's new gateway came up.
    let noticed =
        |log: &str| log.contains("fleet peer silent") || log.contains("fleet peer out of step");
    assert!(
        noticed(&stderr) || noticed(&b_stderr),
        "neither robot went on without its peer's lost round:\n{stderr}\n{b_stderr}"
    );
    for prefix in [prefix_a, format!("pxf_{fleet}_h1_")] {
        let left = ipc::leftover_files(&prefix);
        ipc::remove_leftover_files(&prefix);
        assert!(left.is_empty(), "the fleet's files were left: {left:?}");
    }
}

#[test]
fn a_robot_that_joins_a_running_fleet_starts_from_its_weights() {
    use phototaxis_experiment::inprocess;
    use phototaxis_types::config::RobotConfig;
    // Robot 1's seed: one whose first episode alone is long, so that starting from the
    // fleet's learned weights shows (the library path gives the same episodes as a set).
    let alone_first = |seed: u64| {
        let mut config = RobotConfig::default();
        config.run.seed = seed;
        config.run.episodes = 1;
        inprocess::run(&config).0[0].steps
    };
    let seed = (100..200)
        .find(|s| alone_first(*s) >= 150)
        .expect("a seed whose first episode takes 150 steps or more");
    let alone = alone_first(seed);
    let configs = tempfile::tempdir().unwrap();
    let fleet = unique_robot("jfl");
    // Robot 1 holds no round within its episode: what it knows at once is what it joined with.
    let member = |index: u32, seed: u64, episodes: u32, join: bool, every: u32| {
        let path = configs.path().join(format!("robot{index}.toml"));
        let text = format!(
            "[run]\nepisodes = {episodes}\nseed = {seed}\n\
             [learner.share]\nfleet = {fleet:?}\nindex = {index}\nrobots = 2\njoin = {join}\n\
             every_steps = {every}\n"
        );
        std::fs::write(&path, text).expect("write the config");
        path
    };
    let (a_name, b_name) = (unique_robot("jfa"), unique_robot("jfb"));
    let a_config = member(0, 1, 100_000, false, 10);
    let b_config = member(1, seed, 1, true, 100_000);
    let a = LauncherGuard::run(&a_name, &["--config", a_config.to_str().unwrap()]);
    let learned = wait_until(BOUND, || {
        std::fs::read_to_string(a.episodes_csv()).is_ok_and(|t| t.lines().count() > 10)
    });
    assert!(
        learned,
        "robot 0 did not finish 10 episodes within {BOUND:?}"
    );
    let mut b = LauncherGuard::run(&b_name, &["--config", b_config.to_str().unwrap()]);
    let (status, stdout, stderr) = b.wait(BOUND);
    assert!(status.success(), "robot 1: {status}\n{stdout}\n{stderr}");
    let joined = read_episodes(&b.episodes_csv())[0].steps;
    eprintln!("robot 1 (seed {seed}): first episode {joined} steps joined, {alone} alone");
    assert!(
        f64::from(joined) <= 0.6 * f64::from(alone),
        "robot 1 (seed {seed}) took {joined} steps in its first episode from the fleet's \
         weights, {alone} alone: not at most 0.6 x\n{stderr}"
    );
    drop(a);
    let fleet_prefix = format!("pxf_{fleet}_");
    ipc::clean_up_after_dead(&fleet_prefix);
    let left = ipc::leftover_files(&fleet_prefix);
    ipc::remove_leftover_files(&fleet_prefix);
    assert!(left.is_empty(), "the fleet's files were left: {left:?}");
}
