//! The service set as real processes: learning, process structure, isolation, shutdown.

use std::collections::BTreeSet;
use std::time::Duration;

use nix::sys::signal::Signal;
use phototaxis_experiment::inprocess;
use phototaxis_runtime::ipc::alive_nodes;
use phototaxis_system_tests::*;
use phototaxis_types::config::RobotConfig;
use phototaxis_types::names;

const RUN_TIMEOUT: Duration = Duration::from_secs(120);

fn expected_episodes(seed: u64, episodes: u32) -> Vec<(u32, u32, u32)> {
    let mut config = RobotConfig::default();
    config.run.seed = seed;
    config.run.episodes = episodes;
    inprocess::run(&config)
        .0
        .iter()
        .map(|s| (s.episode, s.steps, s.resets))
        .collect()
}

fn rows(rows: &[EpisodeRow]) -> Vec<(u32, u32, u32)> {
    rows.iter()
        .map(|r| (r.episode, r.steps, r.resets))
        .collect()
}

/// Runs a lockstep set to completion and returns its episodes.
fn run_to_completion(robot: &str, seed: u64, episodes: u32) -> Vec<EpisodeRow> {
    let mut set = LauncherGuard::run(
        robot,
        &[
            "--seed",
            &seed.to_string(),
            "--episodes",
            &episodes.to_string(),
        ],
    );
    let (status, stdout, stderr) = set.wait(RUN_TIMEOUT);
    assert!(
        status.success(),
        "run of {robot} failed: {status}\nstdout:\n{stdout}\nstderr:\n{stderr}"
    );
    assert_no_leftovers(robot);
    read_episodes(&set.episodes_csv())
}

#[test]
fn steps_to_goal_fall_across_seeds_through_the_processes() {
    let seeds = 1..=20u64;
    let mut first = 0.0;
    let mut late = 0.0;
    for seed in seeds.clone() {
        let robot = unique_robot(&format!("learn{seed}"));
        let episodes = run_to_completion(&robot, seed, 10);
        assert_eq!(episodes.len(), 10, "seed {seed}: {episodes:?}");
        assert!(
            episodes.iter().all(|e| e.safe_stops == 0),
            "seed {seed}: safe stops disturbed the run: {episodes:?}"
        );
        // Lockstep is deterministic: the processes give exactly the library path's episodes.
        assert_eq!(rows(&episodes), expected_episodes(seed, 10), "seed {seed}");
        first += episodes[0].steps as f64;
        late += episodes[7..10].iter().map(|e| e.steps as f64).sum::<f64>() / 3.0;
    }
    let n = seeds.count() as f64;
    let (first, late) = (first / n, late / n);
    assert!(
        late < 0.6 * first,
        "episode 1 mean {first:.1} steps, episodes 8-10 mean {late:.1}"
    );
}

/// Runs `runs` runs of `episodes` episodes seeded from `seed` through one set with the
/// options `more` (`--wait=yield --in-flight=3`), checks that every run is exactly the
/// library path's run with its seed, and returns the episodes.
fn runs_equal_fresh_sets(seed: u64, runs: u32, episodes: u32, more: &str) -> Vec<EpisodeRow> {
    let robot = unique_robot("runs");
    let mut args = vec![
        format!("--seed={seed}"),
        format!("--runs={runs}"),
        format!("--episodes={episodes}"),
    ];
    args.extend(more.split(' ').map(String::from));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut set = LauncherGuard::run(&robot, &args);
    let (status, stdout, stderr) = set.wait(RUN_TIMEOUT);
    assert!(
        status.success(),
        "{more}: {status}\nstdout:\n{stdout}\nstderr:\n{stderr}"
    );
    assert_no_leftovers(&robot);
    let all = read_episodes(&set.episodes_csv());
    assert_eq!(all.len(), (runs * episodes) as usize, "{more}: {all:?}");
    for run in 0..runs {
        let of_run: Vec<EpisodeRow> = all.iter().filter(|r| r.run == run).copied().collect();
        // Run i of the set is exactly a fresh set (here: the library path) seeded seed + i.
        assert_eq!(
            rows(&of_run),
            expected_episodes(seed + run as u64, episodes),
            "{more}: run {run}"
        );
    }
    all
}

#[test]
fn runs_back_to_back_in_one_set_equal_fresh_sets_in_every_wait_mode() {
    for waiting in [
        "--wait=block --wake=event",
        "--wait=block --wake=futex",
        "--wait=block --wake=futex --cpus=0",
        "--wait=yield",
        "--wait=adaptive --wake=event",
        "--wait=adaptive --wake=futex",
    ] {
        runs_equal_fresh_sets(11, 3, 5, waiting);
    }
}

#[test]
fn runs_in_flight_at_once_each_equal_a_fresh_set() {
    // Seven runs in three lanes: lane 0 does runs 0, 3, 6, lane 1 runs 1 and 4, lane 2 runs
    // 2 and 5; the lanes finish at different times.
    let (runs, lanes) = (7u32, 3u32);
    for waiting in ["--wait=yield", "--wait=block --wake=futex"] {
        let more = format!("{waiting} --in-flight={lanes}");
        let all = runs_equal_fresh_sets(21, runs, 4, &more);
        for run in 0..runs {
            let of_run: Vec<&EpisodeRow> = all.iter().filter(|r| r.run == run).collect();
            // Lane l numbers its frames l + k * lanes: the first three runs began with the
            // set's first three frames, so they went through it at the same time.
            let first = of_run.iter().map(|r| r.first_seq).min();
            if run < lanes {
                assert_eq!(first, Some(run as u64), "{more}: run {run}: {of_run:?}");
            }
            assert!(
                of_run
                    .iter()
                    .all(|r| r.first_seq % lanes as u64 == (run % lanes) as u64),
                "{more}: run {run} left its lane: {of_run:?}"
            );
        }
    }
}

/// The CPUs `pid` may run on, as /proc shows them (e.g. `0`, `0-1`).
fn cpus_allowed(pid: u32) -> Option<String> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .map(|v| v.trim().to_string())
}

#[test]
fn a_set_kept_on_one_cpu_runs_every_process_there_and_an_unusable_cpu_is_refused() {
    let robot = unique_robot("cpus");
    let mut set = LauncherGuard::realtime_with(&robot, 20, &["--cpus=0".to_string()]);
    let launcher = set.pid();
    let prefix = names::default_prefix(&robot);
    let up = wait_until(Duration::from_secs(60), || {
        children_of(launcher).len() == 5 && alive_nodes(&robot, &prefix).is_ok_and(|n| n.len() == 6)
    });
    let children = children_of(launcher);
    assert!(up, "set did not come up: children {children:?}");
    for pid in children.iter().chain([&launcher]) {
        assert_eq!(
            cpus_allowed(*pid).as_deref(),
            Some("0"),
            "{pid} ({:?})",
            exe_name(*pid)
        );
    }
    set.signal(Signal::SIGINT);
    let (status, stdout, stderr) = set.wait(Duration::from_secs(60));
    assert_eq!(status.code(), Some(130), "{stdout}\n{stderr}");
    assert_no_leftovers(&robot);

    let robot = unique_robot("cpus-bad");
    let out = tempfile::tempdir().unwrap();
    let stderr = phototaxis_refused(&[
        "run",
        "--robot",
        &robot,
        "--cpus",
        "1023",
        "--out",
        &out.path().to_string_lossy(),
    ]);
    assert!(
        stderr.contains("ipc.cpus") && stderr.contains("CPU 1023"),
        "{stderr}"
    );
    assert!(
        !out.path().join("episodes.csv").exists(),
        "nothing is started or written"
    );
}

#[test]
fn a_running_set_is_six_distinct_processes_and_ctrl_c_stops_it_cleanly() {
    let robot = unique_robot("procs");
    let mut set = LauncherGuard::realtime(&robot, 20);
    let launcher = set.pid();
    let prefix = names::default_prefix(&robot);
    let running = wait_until(Duration::from_secs(60), || {
        children_of(launcher).len() == 5
            && alive_nodes(&robot, &prefix)
                .map(|n| n.len() == 6)
                .unwrap_or(false)
    });
    let children = children_of(launcher);
    assert!(
        running,
        "set did not come up: children {children:?}, nodes {:?}",
        alive_nodes(&robot, &prefix)
    );
    let exes: BTreeSet<String> = children.iter().filter_map(|p| exe_name(*p)).collect();
    let expected: BTreeSet<String> = [
        "sim-bridge",
        "sensor-service",
        "learner-service",
        "actuator-service",
        "watchdog-service",
    ]
    .into_iter()
    .map(String::from)
    .collect();
    assert_eq!(exes, expected, "children {children:?}");
    let mut pids: BTreeSet<u32> = children.iter().copied().collect();
    pids.insert(launcher);
    assert_eq!(pids.len(), 6, "six distinct OS processes: {pids:?}");
    let node_pids: BTreeSet<u32> = alive_nodes(&robot, &prefix)
        .unwrap()
        .iter()
        .map(|(_, p)| *p)
        .collect();
    assert_eq!(node_pids, pids, "each process owns its iceoryx2 node");

    // Let a few periods pass so frames flow, then Ctrl-C.
    assert!(
        wait_until(Duration::from_secs(60), || std::fs::metadata(
            set.episodes_csv()
        )
        .is_ok()),
        "episodes.csv never appeared"
    );
    set.signal(Signal::SIGINT);
    let (status, stdout, stderr) = set.wait(Duration::from_secs(60));
    assert_eq!(
        status.code(),
        Some(130),
        "Ctrl-C exit status\nstdout:\n{stdout}\nstderr:\n{stderr}"
    );
    assert!(stdout.contains("interrupted"), "{stdout}");
    for pid in &children {
        assert!(
            !is_alive(*pid),
            "child {pid} ({:?}) still alive after shutdown",
            exe_name(*pid)
        );
    }
    assert!(alive_nodes(&robot, &prefix).unwrap().is_empty());
    assert_no_leftovers(&robot);
}

#[test]
fn two_robots_at_once_do_not_see_each_others_samples() {
    // Lockstep runs are deterministic per seed, so any sample crossing between the two sets
    // would change their episodes away from the library path's.
    let (a, b) = (unique_robot("iso-a"), unique_robot("iso-b"));
    let mut set_a = LauncherGuard::run(&a, &["--seed", "11", "--episodes", "10"]);
    let mut set_b = LauncherGuard::run(&b, &["--seed", "12", "--episodes", "10"]);
    let (status_a, out_a, err_a) = set_a.wait(RUN_TIMEOUT);
    let (status_b, out_b, err_b) = set_b.wait(RUN_TIMEOUT);
    assert!(status_a.success(), "{a}: {status_a}\n{out_a}\n{err_a}");
    assert!(status_b.success(), "{b}: {status_b}\n{out_b}\n{err_b}");
    assert_eq!(
        rows(&read_episodes(&set_a.episodes_csv())),
        expected_episodes(11, 10)
    );
    assert_eq!(
        rows(&read_episodes(&set_b.episodes_csv())),
        expected_episodes(12, 10)
    );
    assert_no_leftovers(&a);
    assert_no_leftovers(&b);
}

#[test]
fn a_second_run_into_the_same_folder_keeps_the_first_runs_results() {
    let robot = unique_robot("rerun");
    let out = tempfile::tempdir().unwrap();
    let out_arg = out.path().to_string_lossy().into_owned();
    let run = |episodes: &str| {
        phototaxis_ok(&[
            "run",
            "--robot",
            &robot,
            "--episodes",
            episodes,
            "--out",
            &out_arg,
        ])
    };
    let read = |path: std::path::PathBuf| {
        std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    };
    run("2");
    let first = [
        "episodes.csv",
        "motor-log.csv",
        "latency.csv",
        "config.toml",
    ]
    .map(|name| (name, read(out.path().join(name))));
    let stdout = run("3");
    assert_eq!(read_episodes(&out.path().join("episodes.csv")).len(), 3);
    let earlier: Vec<_> = std::fs::read_dir(out.path().join("earlier-runs"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert_eq!(earlier.len(), 1, "{earlier:?}");
    assert!(
        stdout.contains(&earlier[0].display().to_string()),
        "says where: {stdout}"
    );
    for (name, bytes) in &first {
        assert_eq!(&read(earlier[0].join(name)), bytes, "{name} kept as it was");
    }
    assert_eq!(
        std::fs::read_dir(earlier[0].join("usage")).unwrap().count(),
        5,
        "the first run's usage files"
    );
    assert_no_leftovers(&robot);
}

#[test]
fn bad_config_names_file_field_and_value_and_keeps_earlier_results() {
    let robot = unique_robot("badcfg");
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("robot.toml");
    std::fs::write(&config, "[learner]\nepsilon = 1.5\n").unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("episodes.csv"), "earlier results\n").unwrap();
    let output = std::process::Command::new(bin("phototaxis"))
        .args(["run", "--robot", &robot, "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .output_tied()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("robot.toml"), "names the file: {stderr}");
    assert!(
        stderr.contains("learner.epsilon"),
        "names the field: {stderr}"
    );
    assert!(stderr.contains("1.5"), "names the value: {stderr}");
    assert_eq!(
        std::fs::read_to_string(out.join("episodes.csv")).unwrap(),
        "earlier results\n"
    );

    let stderr = phototaxis_refused(&[
        "run",
        "--robot",
        "bad_name",
        "--out",
        &out.to_string_lossy(),
    ]);
    assert!(
        stderr.contains("robot") && stderr.contains("bad_name"),
        "{stderr}"
    );
    // Runs in flight need a lockstep clock: refused before anything is written.
    let stderr = phototaxis_refused(&[
        "run",
        "--robot",
        &robot,
        "--in-flight",
        "2",
        "--clock",
        "realtime",
        "--out",
        &out.to_string_lossy(),
    ]);
    assert!(
        stderr.contains("run.in_flight") && stderr.contains("lockstep"),
        "{stderr}"
    );
    // Chaos kills processes that a set with runs in flight does not bring back.
    let stderr = phototaxis_refused(&[
        "chaos",
        "--robot",
        &robot,
        "--kills",
        "3",
        "--runs",
        "2",
        "--in-flight",
        "2",
        "--out",
        &out.to_string_lossy(),
    ]);
    assert!(stderr.contains("run.in_flight"), "{stderr}");
    let recording = dir.path().join("lanes.mcap");
    let stderr = phototaxis_refused(&[
        "run",
        "--robot",
        &robot,
        "--runs",
        "2",
        "--in-flight",
        "2",
        "--record",
        &recording.to_string_lossy(),
        "--out",
        &out.to_string_lossy(),
    ]);
    assert!(
        stderr.contains("run.in_flight") && !recording.exists(),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("episodes.csv")).unwrap(),
        "earlier results\n"
    );
    assert_no_leftovers(&robot);
}

#[test]
fn a_second_launcher_for_a_running_robot_is_refused() {
    let robot = unique_robot("twice");
    let first = LauncherGuard::realtime(&robot, 50);
    let prefix = names::default_prefix(&robot);
    assert!(
        wait_until(Duration::from_secs(60), || alive_nodes(&robot, &prefix)
            .map(|n| n.len() == 6)
            .unwrap_or(false)),
        "first set did not come up"
    );
    let mut second = LauncherGuard::run(&robot, &[]);
    let (status, _, stderr) = second.wait(Duration::from_secs(60));
    assert!(!status.success());
    assert!(stderr.contains("already running"), "{stderr}");
    assert_eq!(
        alive_nodes(&robot, &prefix).unwrap().len(),
        6,
        "the first set is untouched"
    );
    drop(first);
    assert_no_leftovers(&robot);
}

/// Every process of the set logs to the launcher's stderr; written to a pipe (or a file) the
/// log is plain text, without a terminal's colour codes.
#[test]
fn a_log_written_to_a_pipe_has_no_colour_codes() {
    let robot = unique_robot("plainlog");
    let out = tempfile::tempdir().expect("temp dir");
    let run = std::process::Command::new(bin("phototaxis"))
        .args(["run", "--robot", &robot, "--episodes", "1", "--out"])
        .arg(out.path())
        .env("PHOTOTAXIS_LOG", "info")
        .output_tied()
        .expect("run phototaxis");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{}\n{stderr}", run.status);
    assert!(
        stderr.lines().count() > 3,
        "the set logged almost nothing at info: {stderr}"
    );
    assert!(
        !stderr.contains('\u{1b}'),
        "escape sequences in the log: {stderr}"
    );
    assert_no_leftovers(&robot);
}
