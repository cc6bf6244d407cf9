//! `phototaxis experiment`: reproduce an experiment's cases through the process set, one
//! `phototaxis run` child per chunk of runs, and write its table, CSV and figures.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::{Args, Subcommand};
use phototaxis_experiment::{self as experiment, Case, Episode, Results};
use phototaxis_launcher as launcher;
use phototaxis_types::config::{Algorithm, BridgeKind, RobotConfig, WaitMode, WeightInit};

use crate::args::LearnerArgs;
use crate::error::Failure;

pub mod fleet;

#[derive(Debug, Args)]
pub struct ExperimentArgs {
    #[command(subcommand)]
    pub which: ExperimentKind,
}

#[derive(Debug, Subcommand)]
pub enum ExperimentKind {
    /// The paper's Fig. 3 and 4: no fault, left sensor x 0.1 from the start, from episode 4.
    Paper(PaperArgs),
    /// Beyond the paper: the lamp moves to another place after episode 5 and the robot must
    /// re-adapt; compared with the lamp staying put.
    MovingLamp(PaperArgs),
    /// Beyond the paper: the paper's three cases with the delayed-reward learner (Sarsa(λ),
    /// reward only at the goal or a reset) beside the paper's learner on the same seeds,
    /// with a verdict per case (default 200 runs per case).
    DelayedReward(PaperArgs),
    /// Beyond the paper: fleets of 1, 2, 4 and 8 robots learning alone or sharing their
    /// weights (`[learner.share]`), healthy and with one robot's left sensor faulty from
    /// episode 4 (default 200 runs per robot).
    Fleet(fleet::FleetArgs),
}

#[derive(Debug, Args)]
pub struct PaperArgs {
    /// Runs per case (default: 10; delayed-reward: 200).
    #[arg(long)]
    pub runs: Option<u32>,
    /// Episodes of each run.
    #[arg(long, default_value_t = 10)]
    pub episodes: u32,
    /// Run i of every case uses seed S + i.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Folder for the CSV, the figures, criteria.txt and the runs
    /// (default: phototaxis-runs/<experiment>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Robot sets running at once (each case's runs are split into this many sets).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Runs through each set at once (see `run --in-flight`; default: 8, or the `--config`
    /// file's `run.in_flight`); measured on 2 cores, one set with eight in flight beat two
    /// sets of one at a time 2.5 x.
    #[arg(long, value_name = "N")]
    pub in_flight: Option<u32>,
    /// A robot config to start from (its fault plan is replaced by each case's).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub learner: LearnerArgs,
    /// How the learner's weights start (default: the config's `learner.init`, uniform).
    #[arg(long, value_enum)]
    pub init: Option<WeightInit>,
    /// How the sets' processes wait for samples (default: the config's `ipc.wait`,
    /// adaptive).
    #[arg(long, value_enum)]
    pub wait: Option<WaitMode>,
    /// The world the cases run in: `sim` (the reference world) or `mujoco` (the robot in
    /// MuJoCo, one run at a time per set) (default: the config's `bridge.kind`, sim).
    #[arg(long, value_enum)]
    pub bridge: Option<BridgeKind>,
}

pub fn execute(args: ExperimentArgs) -> Result<(), Failure> {
    match args.which {
        ExperimentKind::Paper(args) => run_experiment(args, &PAPER),
        ExperimentKind::MovingLamp(args) => run_experiment(args, &MOVING_LAMP),
        ExperimentKind::DelayedReward(args) => run_experiment(args, &DELAYED_REWARD),
        ExperimentKind::Fleet(args) => fleet::execute(args),
    }
}

/// What an experiment writes.
struct ExperimentKindFiles {
    name: &'static str,
    cases: &'static [Case],
    csv: &'static str,
    steps_png: &'static str,
    resets_png: &'static str,
    /// Whether the paper's 12 criteria apply.
    criteria: bool,
    /// Whether the delayed-reward verdict applies.
    verdict: bool,
    default_runs: u32,
}

const PAPER: ExperimentKindFiles = ExperimentKindFiles {
    name: "paper",
    cases: &Case::ALL,
    csv: "paper.csv",
    steps_png: "fig3.png",
    resets_png: "fig4.png",
    criteria: true,
    verdict: false,
    default_runs: 10,
};

const MOVING_LAMP: ExperimentKindFiles = ExperimentKindFiles {
    name: "moving-lamp",
    cases: &Case::MOVING_LAMP,
    csv: "moving-lamp.csv",
    steps_png: "moving-lamp-steps.png",
    resets_png: "moving-lamp-resets.png",
    criteria: false,
    verdict: false,
    default_runs: 10,
};

const DELAYED_REWARD: ExperimentKindFiles = ExperimentKindFiles {
    name: "delayed-reward",
    cases: &Case::DELAYED_REWARD,
    csv: "delayed-reward.csv",
    steps_png: "delayed-reward-steps.png",
    resets_png: "delayed-reward-resets.png",
    criteria: false,
    verdict: true,
    default_runs: 200,
};

/// The most runs per case: every run's episodes are kept until the tables are written.
const MAX_RUNS: u32 = 100_000;

/// The config every case starts from: the `--config` file (or the defaults) with the
/// command line's options, checked, and the options that are the experiment's own.
pub(crate) fn base_config(args: &PaperArgs) -> Result<RobotConfig, Failure> {
    let mut base = match &args.config {
        Some(path) => RobotConfig::load(path).map_err(Failure::bad_input)?,
        None => RobotConfig::default(),
    };
    base.run.episodes = args.episodes;
    args.learner.apply(&mut base.learner);
    if let Some(init) = args.init {
        base.learner.init = init;
    }
    if let Some(wait) = args.wait {
        base.ipc.wait = wait;
    }
    if let Some(bridge) = args.bridge {
        base.bridge.kind = bridge;
    }
    if !matches!(base.bridge.kind, BridgeKind::Sim | BridgeKind::Mujoco) {
        return Err(Failure::bad_input(format!(
            "bridge.kind = \"{}\": an experiment runs in a simulated world (sim or mujoco)",
            base.bridge.kind
        )));
    }
    base.run.in_flight = match (args.in_flight, &args.config) {
        (Some(n), _) => n,
        (None, Some(_)) => base.run.in_flight,
        // A MuJoCo bridge has one robot: its set takes the runs one at a time.
        (None, None) if base.bridge.kind == BridgeKind::Mujoco => 1,
        (None, None) => phototaxis_types::config::MAX_IN_FLIGHT,
    };
    base.validate()
        .map_err(|e| Failure::bad_input(format!("config with command-line overrides: {e}")))?;
    if args.runs == Some(0) || args.jobs == 0 {
        return Err(Failure::bad_input("--runs and --jobs must be at least 1"));
    }
    if let Some(runs) = args.runs.filter(|r| *r > MAX_RUNS) {
        return Err(Failure::bad_input(format!(
            "--runs {runs}: at most {MAX_RUNS} runs per case"
        )));
    }
    Ok(base)
}

fn run_experiment(mut args: PaperArgs, kind: &ExperimentKindFiles) -> Result<(), Failure> {
    let runs = args.runs.unwrap_or(kind.default_runs);
    args.runs = Some(runs);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("phototaxis-runs").join(kind.name));
    let started = Instant::now();
    let base = base_config(&args)?;
    std::fs::create_dir_all(out.join("runs"))
        .map_err(|e| Failure::runtime(format!("cannot create {}: {e}", out.display())))?;
    let me = std::env::current_exe()
        .map_err(|e| Failure::runtime(format!("cannot find the phototaxis executable: {e}")))?;
    // One config file per case. Each case's runs are split into at most `--jobs` chunks and
    // a chunk is one `phototaxis run --runs K`, as a user would start it: one set does the
    // chunk's runs back to back, each from a fresh world and learner, so the start of a set
    // is paid per chunk, not per run.
    struct Chunk {
        case: usize,
        first_run: u32,
        runs: u32,
        file: PathBuf,
        dir: PathBuf,
        log: PathBuf,
    }
    let mut work = Vec::new();
    let per_chunk = runs.div_ceil(args.jobs.min(runs as usize) as u32);
    for (c, case) in kind.cases.iter().enumerate() {
        let mut config = base.clone();
        if kind.verdict {
            // The immediate-reward curves beside the delayed ones are the paper's learner's.
            config.learner.algorithm = Algorithm::Nlms;
        }
        case.apply(&mut config);
        let file = out.join(format!("{}.toml", case.name()));
        std::fs::write(&file, config.to_toml())
            .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", file.display())))?;
        for first_run in (0..runs).step_by(per_chunk as usize) {
            let name = format!("{}-{first_run}", case.name());
            work.push(Chunk {
                case: c,
                first_run,
                runs: per_chunk.min(runs - first_run),
                file: file.clone(),
                dir: out.join("runs").join(&name),
                log: out.join("runs").join(format!("{name}.log")),
            });
        }
    }
    let total_runs = runs as u64 * kind.cases.len() as u64;
    let bar = indicatif::ProgressBar::new(total_runs);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} runs {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut per_case: Vec<Vec<Vec<Episode>>> =
        vec![vec![Vec::new(); runs as usize]; kind.cases.len()];
    let mut running: Vec<(std::process::Child, &Chunk)> = Vec::new();
    let mut chunks = work.iter();
    let (mut runs_done, mut steps_done): (u64, u64) = (0, 0);
    let mut last_progress = Instant::now();
    loop {
        while running.len() < args.jobs {
            let Some(chunk) = chunks.next() else { break };
            let robot = format!(
                "paper{}-{}-{}",
                std::process::id(),
                chunk.case,
                chunk.first_run
            );
            let log = std::fs::File::create(&chunk.log).map_err(|e| {
                Failure::runtime(format!("cannot create {}: {e}", chunk.log.display()))
            })?;
            let child = std::process::Command::new(&me)
                .arg("run")
                .arg("--config")
                .arg(&chunk.file)
                .args([
                    "--robot",
                    &robot,
                    "--runs",
                    &chunk.runs.to_string(),
                    "--seed",
                    &(args.seed + chunk.first_run as u64).to_string(),
                    "--quiet",
                    "--out",
                ])
                .arg(&chunk.dir)
                .stdout(std::process::Stdio::null())
                .stderr(log)
                .spawn();
            let child = child.map_err(|e| Failure::runtime(format!("cannot start a run: {e}")))?;
            running.push((child, chunk));
        }
        if running.is_empty() {
            break;
        }
        let mut i = 0;
        while i < running.len() {
            let finished = running[i]
                .0
                .try_wait()
                .map_err(|e| Failure::runtime(format!("cannot wait for a run: {e}")))?;
            let Some(status) = finished else {
                i += 1;
                continue;
            };
            let (_, chunk) = running.remove(i);
            let case: Case = kind.cases[chunk.case];
            if !status.success() {
                for (mut other, _) in running.drain(..) {
                    let _ = other.kill();
                    let _ = other.wait();
                }
                return Err(Failure::runtime(format!(
                    "runs {}..{} of {} failed ({status}); log: {}",
                    chunk.first_run,
                    chunk.first_run + chunk.runs,
                    case.name(),
                    chunk.log.display()
                )));
            }
            let csv = launcher::episodes_path(&chunk.dir);
            let rows = launcher::read_episodes(&csv).map_err(Failure::runtime)?;
            for row in rows {
                let run = (chunk.first_run + row.run) as usize;
                match per_case[chunk.case].get_mut(run) {
                    Some(episodes) if row.run < chunk.runs => episodes.push(Episode {
                        steps: row.steps,
                        resets: row.resets,
                        capped: row.capped != 0,
                    }),
                    _ => {
                        return Err(Failure::runtime(format!(
                            "{}: run {} is not one of this set's",
                            csv.display(),
                            row.run
                        )))
                    }
                }
                steps_done += row.steps as u64;
            }
            runs_done += chunk.runs as u64;
        }
        // Progress within the running sets, from the episode rows they have written so far;
        // the files grow to thousands of rows, so they are read a few times a second only.
        if last_progress.elapsed() >= PROGRESS_EVERY {
            last_progress = Instant::now();
            let rows_running: u64 = running
                .iter()
                .map(|(_, chunk)| written_rows(&launcher::episodes_path(&chunk.dir)))
                .sum();
            bar.set_position(runs_done + rows_running / args.episodes as u64);
            let elapsed = started.elapsed().as_secs_f64();
            bar.set_message(format!("{:.0} steps/s", steps_done as f64 / elapsed));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let steps_total = steps_done;
    bar.finish_and_clear();
    let results = Results {
        cases: kind
            .cases
            .iter()
            .zip(per_case.iter())
            .map(|(case, runs)| (*case, experiment::aggregate(runs)))
            .collect(),
    };
    let elapsed = started.elapsed().as_secs_f64();
    println!("{}", results.table());
    let mut outputs = vec![(kind.csv, results.csv())];
    if kind.criteria {
        let criteria = experiment::criteria(&results);
        let text = experiment::criteria_text(&criteria, runs);
        print!("{text}");
        outputs.push(("criteria.txt", text));
    }
    if kind.verdict {
        let verdicts = experiment::delayed::verdicts(&results);
        let text = experiment::delayed::verdict_text(&verdicts, runs);
        print!("{text}");
        outputs.push(("verdict.txt", text));
    }
    println!(
        "{} runs x {} episodes per case, {steps_total} steps in {elapsed:.1} s ({:.0} steps/s through the process set, {} sets at a time)",
        runs,
        args.episodes,
        steps_total as f64 / elapsed,
        args.jobs
    );
    for (name, text) in &outputs {
        let path = out.join(name);
        std::fs::write(&path, text)
            .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", path.display())))?;
    }
    let steps_png = out.join(kind.steps_png);
    let resets_png = out.join(kind.resets_png);
    let plotted = experiment::plots::steps_figure(&results, runs, &steps_png)
        .and_then(|_| experiment::plots::resets_figure(&results, runs, &resets_png));
    plotted.map_err(|e| Failure::runtime(format!("{e:#} (the CSV is written)")))?;
    let written: Vec<&str> = outputs
        .iter()
        .map(|(n, _)| *n)
        .chain([kind.steps_png, kind.resets_png])
        .collect();
    println!("wrote {}: {}", out.display(), written.join(", "));
    Ok(())
}

/// How often the experiment's progress bar looks at the running sets.
const PROGRESS_EVERY: Duration = Duration::from_millis(250);

/// Data rows in a CSV being written (0 when it cannot be read yet).
fn written_rows(path: &Path) -> u64 {
    std::fs::read_to_string(path).map_or(0, |text| text.lines().count().saturating_sub(1) as u64)
}
