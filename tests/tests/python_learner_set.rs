//! The Python learner (`python/bin/phototaxis-python-learner`) in a set's learner slot: with
//! exploration off its lockstep episodes are the Rust learner's; it is hot-swapped in and
//! back out of a real-time set without a lost or doubled step; a kill -9 of it stops the
//! robot and it comes back from its last state. The tests take turns: one set at a time on
//! two shared cores.

use std::path::Path;
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

use phototaxis_actuator::ActionCounters;
use phototaxis_experiment::inprocess;
use phototaxis_runtime::measure::Usage;
use phototaxis_system_tests::kill::kill_and_recover;
use phototaxis_system_tests::*;
use phototaxis_types::config::RobotConfig;
use phototaxis_types::payloads::Handover;
use phototaxis_types::Role;

const BOUND: Duration = Duration::from_secs(60);

static TURN: Mutex<()> = Mutex::new(());

fn turn() -> MutexGuard<'static, ()> {
    TURN.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The programs the learners of a finished run were (their usage files).
fn learner_programs(run: &Path) -> Vec<String> {
    let mut programs = Vec::new();
    for entry in std::fs::read_dir(run.join("usage")).expect("usage folder") {
        let path = entry.expect("entry").path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with("learner-") {
            let text = std::fs::read_to_string(&path).expect("usage file");
            let table: toml::Table = toml::from_str(&text).expect("usage TOML");
            let usage: Usage = toml::from_str(&text).expect("usage fields");
            assert_eq!(usage.role, "learner");
            programs.push(
                table
                    .get("program")
                    .and_then(|p| p.as_str())
                    .unwrap_or("learner-service")
                    .to_owned(),
            );
        }
    }
    programs.sort();
    programs
}

#[test]
fn in_lockstep_with_exploration_off_the_python_learner_runs_the_rust_learners_episodes() {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("temp dir");
    // The paper's faulty left sensor from episode 4: both learners re-adapt alike.
    let learning = "[learner]\nepsilon = 0.0\n\
                    [[sensor.faults]]\nchannel = \"left\"\ngain = 0.1\nfrom_episode = 4\n";
    let python = python_learner_config(dir.path(), learning);
    let rust = dir.path().join("rust.toml");
    std::fs::write(&rust, learning).expect("write the config");
    for seed in ["1", "4"] {
        let episodes = |config: &Path, tag: &str| {
            let robot = unique_robot(tag);
            let config = config.display().to_string();
            let args = ["--config", &config, "--episodes", "12", "--seed", seed];
            let mut set = LauncherGuard::run(&robot, &args);
            let (status, stdout, stderr) = set.wait(BOUND);
            assert!(
                status.success(),
                "{tag}, seed {seed}: {status}\n{stdout}\n{stderr}"
            );
            let rows: Vec<_> = read_episodes(&set.episodes_csv())
                .iter()
                .map(|e| (e.episode, e.steps, e.resets, e.capped))
                .collect();
            (rows, learner_programs(set.out.path()))
        };
        let (py, py_programs) = episodes(&python, "pyls");
        let (rs, rs_programs) = episodes(&rust, "rsls");
        assert_eq!(
            py_programs,
            vec![python_learner_exe().display().to_string()],
            "seed {seed}: the Python learner held the slot"
        );
        assert_eq!(rs_programs, vec!["learner-service".to_owned()]);
        assert_eq!(py.len(), 12, "seed {seed}: {py:?}");
        assert_eq!(py, rs, "seed {seed}: (episode, steps, resets, capped)");
    }
}

#[test]
fn the_python_learner_is_swapped_in_and_out_of_a_real_time_set_without_a_lost_step() {
    let _turn = turn();
    let robot = unique_robot("pyswap");
    let set = LauncherGuard::realtime_with(&robot, 20, &["--seed".into(), "3".into()]);
    set.wait_up(BOUND);
    let recorder = StreamRecorder::<Handover>::start(&robot);
    let mut obs = Observer::new(&robot);
    let csv = set.episodes_csv();
    assert!(
        wait_until(BOUND, || !read_episodes(&csv).is_empty()),
        "no episode with the Rust learner"
    );
    assert!(obs.wait_for(BOUND, |o| o.process(Role::Learner).is_some()));
    let rust_pid = obs
        .process(Role::Learner)
        .expect("the learner's status")
        .pid;
    let exe = python_learner_exe().display().to_string();
    let out = phototaxis_ok(&["swap-learner", "--robot", &robot, "--exe", &exe]);
    assert!(out.contains("generation 2 active (handed over)"), "{out}");
    let replaced = obs.wait_for(BOUND, |o| {
        o.process(Role::Learner).is_some_and(|p| p.pid != rust_pid)
    });
    let learner = obs
        .process(Role::Learner)
        .filter(|_| replaced)
        .expect("the Python learner in the status");
    let cmdline = std::fs::read(format!("/proc/{}/cmdline", learner.pid)).unwrap_or_default();
    assert!(
        String::from_utf8_lossy(&cmdline).contains("phototaxis-python-learner"),
        "the learner process is {:?}",
        String::from_utf8_lossy(&cmdline)
    );
    let swapped_in = read_episodes(&csv).len();
    assert!(
        wait_until(BOUND, || read_episodes(&csv).len() >= swapped_in + 5),
        "the Python learner did not run 5 episodes: {} after {swapped_in}",
        read_episodes(&csv).len()
    );
    let out = phototaxis_ok(&["swap-learner", "--robot", &robot]);
    assert!(out.contains("generation 3 active (handed over)"), "{out}");
    let swapped_out = read_episodes(&csv).len();
    assert!(
        wait_until(BOUND, || read_episodes(&csv).len() > swapped_out),
        "no episode after the swap back"
    );
    obs.poll();
    let handovers = recorder.finish();
    drop(obs);
    let set = set.interrupt(BOUND);

    let counters: ActionCounters =
        phototaxis_runtime::resume::read(&set.out.path().join("actuator-counters.toml"))
            .expect("actuator counters");
    assert_eq!(
        (
            counters.duplicates,
            counters.gaps,
            counters.fenced,
            counters.highest_generation
        ),
        (0, 0, 0, 3),
        "{counters:?}"
    );
    // Each new learner starts with exactly the old learner's last state.
    let (_, python_first) = handed_over(&handovers, 2);
    let (python_last, _) = handed_over(&handovers, 3);
    assert!(
        python_last.updates > python_first.updates + 100,
        "the Python learner learned {} updates",
        python_last.updates - python_first.updates
    );

    // Learning goes on: the mean steps per episode (the first left out) are no more than the
    // Rust learner's with any of 30 seeds, for as many episodes (a learner that stopped
    // learning takes more; fewer is the spread of one real-time run).
    let episodes = read_episodes(&set.episodes_csv());
    let mean = |steps: &[u32]| steps.iter().map(|&s| s as f64).sum::<f64>() / steps.len() as f64;
    let swapped: Vec<u32> = episodes[1..].iter().map(|e| e.steps).collect();
    let mut spread: Vec<f64> = (1..=30u64)
        .map(|seed| {
            let mut config = RobotConfig::default();
            config.run.seed = seed;
            config.run.episodes = episodes.len() as u32;
            let steps: Vec<u32> = inprocess::run(&config).0[1..]
                .iter()
                .map(|s| s.steps)
                .collect();
            mean(&steps)
        })
        .collect();
    spread.sort_by(f64::total_cmp);
    let (lowest, highest) = (spread[0], spread[spread.len() - 1]);
    let swapped_mean = mean(&swapped);
    eprintln!(
        "mean steps of episodes 2..{}: {swapped_mean:.1} with the swaps; the Rust learner's \
         over 30 seeds {lowest:.1} to {highest:.1}",
        episodes.len()
    );
    assert!(
        swapped_mean <= highest,
        "mean steps of episodes 2..{}: {swapped_mean:.1} with the swaps ({swapped:?}); \
         the Rust learner's over 30 seeds: {lowest:.1} to {highest:.1}",
        episodes.len()
    );
}

#[test]
fn a_killed_python_learner_stops_the_robot_and_comes_back_with_its_weights() {
    let _turn = turn();
    let dir = tempfile::tempdir().expect("temp dir");
    let config = python_learner_config(dir.path(), "").display().to_string();
    kill_and_recover(Role::Learner, Bridge::Sim, &["--config".into(), config]);
}

/// The Python code block of docs/learners.md.
fn documented_example() -> String {
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/learners.md"))
            .expect("docs/learners.md");
    let start = doc
        .find("```python\n")
        .expect("a Python block in docs/learners.md")
        + 10;
    let end = start + doc[start..].find("```").expect("the block's end");
    doc[start..end].to_string()
}

#[test]
fn the_documented_learner_of_ones_own_runs_in_the_slot_and_learns() {
    let _turn = turn();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let example = root.join("examples/softmax_learner.py");
    let code = std::fs::read_to_string(&example).expect("examples/softmax_learner.py");
    assert_eq!(
        documented_example(),
        code,
        "docs/learners.md shows the example as it is"
    );
    // `--python` as a user gives it, from the repository's folder.
    let class = format!("{}:SoftmaxLearner", example.display());
    let robot = unique_robot("softmax");
    let mut set = LauncherGuard::run_with_python(&robot, &["--python", &class, "--episodes", "10"]);
    let (status, stdout, stderr) = set.wait(BOUND);
    assert!(status.success(), "{status}\n{stdout}\n{stderr}");
    assert_eq!(
        learner_programs(set.out.path()),
        vec![python_learner_exe().display().to_string()]
    );
    let config = std::fs::read_to_string(set.out.path().join("config.toml")).expect("config");
    assert!(config.contains("SoftmaxLearner"), "{config}");
    let steps: Vec<u32> = read_episodes(&set.episodes_csv())
        .iter()
        .map(|e| e.steps)
        .collect();
    assert_eq!(steps.len(), 10, "{steps:?}");
    let late = steps[5..].iter().sum::<u32>() as f64 / 5.0;
    assert!(late < steps[0] as f64, "no learning: {steps:?}");
}
