//! `phototaxis experiment fleet`: fleets of robots learning alone or sharing their weights
//! (`[learner.share]`), healthy and with robot 0's left sensor faulty from episode 4, every
//! robot a `phototaxis run` set of its own; the fleet's sets run at once, in lockstep, and
//! its rounds make them deterministic. Writes `fleet.csv`, `verdict.txt` and two figures
//! (see [`phototaxis_experiment::fleet`]).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;
use phototaxis_experiment::fleet::{self as fleet, FleetCase, SEED_STRIDE};
use phototaxis_experiment::Episode;
use phototaxis_launcher as launcher;
use phototaxis_types::config::{Clock, RobotConfig, ShareConfig, MAX_FLEET_ROBOTS};

use crate::error::Failure;

#[derive(Debug, Args)]
pub struct FleetArgs {
    /// Runs per robot.
    #[arg(long, default_value_t = 200)]
    pub runs: u32,
    /// Episodes of each run.
    #[arg(long, default_value_t = 10)]
    pub episodes: u32,
    /// Robot i's run k uses seed S + i * 1000003 + k.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Fleet sizes, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = fleet::SIZES)]
    pub sizes: Vec<u32>,
    /// A round every this many samples (`learner.share.every_steps`).
    #[arg(long, default_value_t = 10)]
    pub every_steps: u32,
    /// How far a round moves towards the fleet's mean (`learner.share.weight`).
    #[arg(long, default_value_t = 1.0)]
    pub weight: f64,
    /// Only the healthy fleets (no faulty robot).
    #[arg(long)]
    pub healthy_only: bool,
    /// Runs through each robot's set at once (default: 8, or the `--config` file's).
    #[arg(long, value_name = "N")]
    pub in_flight: Option<u32>,
    /// Fleets running at once.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Folder for the CSV, the figures, verdict.txt and the runs
    /// (default: phototaxis-runs/fleet-learning).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// A robot config every robot starts from (lockstep; its fault plan and share are
    /// replaced by each robot's).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// How long a round of the experiment waits for a peer (`learner.share.wait_ms`): nearly
/// the watchdog's lockstep deadline (5 s), which it must stay below.
const EXPERIMENT_WAIT_MS: u64 = 4_000;

/// One fleet of the experiment: robots that run at once.
struct Group {
    case: usize,
    robots: u32,
    sharing: bool,
    name: String,
    /// Per robot: config file, run folder, log.
    members: Vec<(PathBuf, PathBuf, PathBuf)>,
}

pub(crate) fn base_config(args: &FleetArgs) -> Result<RobotConfig, Failure> {
    let mut base = match &args.config {
        Some(path) => RobotConfig::load(path).map_err(Failure::bad_input)?,
        None => RobotConfig::default(),
    };
    base.run.episodes = args.episodes;
    base.run.in_flight = match (args.in_flight, &args.config) {
        (Some(n), _) => n,
        (None, Some(_)) => base.run.in_flight,
        (None, None) => phototaxis_types::config::MAX_IN_FLIGHT,
    };
    if base.run.clock != Clock::Lockstep {
        return Err(Failure::bad_input(
            "run.clock = \"realtime\": the fleet experiment runs in lockstep",
        ));
    }
    let bad_size = args
        .sizes
        .iter()
        .find(|n| !(1..=MAX_FLEET_ROBOTS).contains(n));
    if let Some(n) = bad_size {
        return Err(Failure::bad_input(format!(
            "--sizes {n}: a fleet has 1 to {MAX_FLEET_ROBOTS} robots"
        )));
    }
    if args.sizes.is_empty() || args.runs == 0 || args.jobs == 0 {
        return Err(Failure::bad_input(
            "--sizes needs a size, --runs and --jobs must be at least 1",
        ));
    }
    let share = ShareConfig {
        fleet: "check".into(),
        robots: 2,
        every_steps: args.every_steps,
        weight: args.weight,
        ..ShareConfig::default()
    };
    let mut check = base.clone();
    check.learner.share = share;
    check
        .validate()
        .map_err(|e| Failure::bad_input(format!("config with command-line overrides: {e}")))?;
    Ok(base)
}

pub fn execute(args: FleetArgs) -> Result<(), Failure> {
    let started = Instant::now();
    let base = base_config(&args)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("phototaxis-runs").join("fleet-learning"));
    let mut sizes = args.sizes.clone();
    sizes.sort_unstable();
    sizes.dedup();
    let largest = *sizes.last().expect("checked: a size");
    let cases: &[FleetCase] = if args.healthy_only {
        &FleetCase::ALL[..1]
    } else {
        &FleetCase::ALL
    };
    let me = std::env::current_exe()
        .map_err(|e| Failure::runtime(format!("cannot find the phototaxis executable: {e}")))?;
    let tag = format!("fx{}", std::process::id());
    let mut groups = Vec::new();
    for (c, case) in cases.iter().enumerate() {
        // Alone, the robots are independent: the largest group alone gives every size.
        let shapes = std::iter::once((largest, false))
            .chain(sizes.iter().filter(|n| **n > 1).map(|n| (*n, true)));
        for (robots, sharing) in shapes {
            let label = format!(
                "{}-{robots}-{}",
                case.name(),
                if sharing { "sharing" } else { "alone" }
            );
            let name = format!("{tag}g{}", groups.len());
            // A fleet of the experiment waits for each round as long as the deadlines allow
            // on a loaded machine: a peer left out by a wait makes the run depend on timing.
            let share = sharing.then(|| ShareConfig {
                fleet: name.clone(),
                every_steps: args.every_steps,
                weight: args.weight,
                wait_ms: Some(EXPERIMENT_WAIT_MS),
                ..ShareConfig::default()
            });
            let dir = out.join("runs").join(&label);
            std::fs::create_dir_all(&dir)
                .map_err(|e| Failure::runtime(format!("cannot create {}: {e}", dir.display())))?;
            let mut members = Vec::new();
            for i in 0..robots {
                let config = fleet::robot_config(&base, *case, i, robots, share.as_ref());
                let file = dir.join(format!("robot{i}.toml"));
                std::fs::write(&file, config.to_toml()).map_err(|e| {
                    Failure::runtime(format!("cannot write {}: {e}", file.display()))
                })?;
                let log = dir.join(format!("robot{i}.log"));
                members.push((file, dir.join(format!("robot{i}")), log));
            }
            groups.push(Group {
                case: c,
                robots,
                sharing,
                name,
                members,
            });
        }
    }
    // alone[case][robot] and shared[case][group][robot]: each robot's runs.
    let mut alone: Vec<Vec<Vec<Vec<Episode>>>> = vec![Vec::new(); FleetCase::ALL.len()];
    let mut shared: Vec<Vec<Vec<Vec<Vec<Episode>>>>> = vec![Vec::new(); FleetCase::ALL.len()];
    let mut steps_total = 0u64;
    let mut pending = groups.iter();
    let mut running: Vec<(Vec<std::process::Child>, &Group, Instant)> = Vec::new();
    let mut finished: Vec<(&Group, Vec<Vec<Vec<Episode>>>)> = Vec::new();
    loop {
        while running.len() < args.jobs {
            let Some(group) = pending.next() else { break };
            let mut children = Vec::new();
            for (i, (file, dir, log)) in group.members.iter().enumerate() {
                let log = std::fs::File::create(log).map_err(|e| {
                    Failure::runtime(format!("cannot create {}: {e}", log.display()))
                })?;
                let seed = args.seed + i as u64 * SEED_STRIDE;
                let child = std::process::Command::new(&me)
                    .arg("run")
                    .arg("--config")
                    .arg(file)
                    .args(["--robot", &format!("{}-r{i}", group.name)])
                    .args(["--runs", &args.runs.to_string()])
                    .args(["--seed", &seed.to_string(), "--quiet", "--out"])
                    .arg(dir)
                    .stdout(std::process::Stdio::null())
                    .stderr(log)
                    .spawn()
                    .map_err(|e| Failure::runtime(format!("cannot start a robot: {e}")));
                match child {
                    Ok(child) => children.push(child),
                    Err(e) => {
                        stop_all(&mut running, children);
                        return Err(e);
                    }
                }
            }
            running.push((children, group, Instant::now()));
        }
        if running.is_empty() {
            break;
        }
        let mut i = 0;
        while i < running.len() {
            let (children, group, _) = &mut running[i];
            let mut all_done = true;
            let mut failed = None;
            for (r, child) in children.iter_mut().enumerate() {
                match child.try_wait() {
                    Ok(Some(status)) if !status.success() => failed = Some((r, status)),
                    Ok(Some(_)) => {}
                    Ok(None) => all_done = false,
                    Err(e) => return Err(Failure::runtime(format!("cannot wait for a run: {e}"))),
                }
            }
            if let Some((r, status)) = failed {
                let log = group.members[r].2.display().to_string();
                let what = format!(
                    "robot {r} of fleet {} failed ({status}); log: {log}",
                    group_label(group, cases)
                );
                stop_all(&mut running, Vec::new());
                return Err(Failure::runtime(what));
            }
            if !all_done {
                i += 1;
                continue;
            }
            let (_, group, since) = running.remove(i);
            let mut robots = Vec::new();
            for (_, dir, _) in &group.members {
                let (runs, steps) = read_runs(dir, args.runs)?;
                steps_total += steps;
                robots.push(runs);
            }
            eprintln!(
                "fleet {}: {} robots x {} runs in {:.1} s",
                group_label(group, cases),
                group.robots,
                args.runs,
                since.elapsed().as_secs_f64()
            );
            finished.push((group, robots));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // In the groups' order, whatever order they finished in.
    finished.sort_by_key(|(g, _)| groups.iter().position(|x| std::ptr::eq(x, *g)));
    for (group, robots) in finished {
        if group.sharing {
            shared[group.case].push(robots);
        } else {
            alone[group.case] = robots;
        }
    }
    if args.healthy_only {
        alone.truncate(1);
        shared.truncate(1);
    }
    let results = fleet::results(&sizes, &alone, &shared);
    let verdict = fleet::verdict(&results, &sizes, args.runs, args.episodes);
    print!("{verdict}");
    let elapsed = started.elapsed().as_secs_f64();
    println!(
        "{steps_total} steps in {elapsed:.1} s ({:.0} steps/s through the sets)",
        steps_total as f64 / elapsed
    );
    for (name, text) in [
        ("fleet.csv", fleet::csv(&results)),
        ("verdict.txt", verdict),
    ] {
        let path = out.join(name);
        std::fs::write(&path, text)
            .map_err(|e| Failure::runtime(format!("cannot write {}: {e}", path.display())))?;
    }
    let runs = args.runs;
    let drawn = fleet::figure(
        &results,
        |f| f.case == FleetCase::Healthy,
        &format!("Healthy fleets: mean steps per episode ({runs} runs per robot)"),
        &out.join("fleet-steps.png"),
    )
    .and_then(|_| {
        if args.healthy_only {
            return Ok(());
        }
        fleet::figure(
            &results,
            // Robot 0 alone is the same robot in every size: drawn once.
            |f| f.case == FleetCase::OneFaulty && (f.sharing || f.robots == 1),
            &format!("Robot 0's left sensor x 0.1 from episode 4 ({runs} runs per robot)"),
            &out.join("fleet-fault.png"),
        )
    });
    drawn.map_err(|e| Failure::runtime(format!("{e:#} (the CSV is written)")))?;
    println!(
        "wrote {}: fleet.csv, verdict.txt, fleet-steps.png{}",
        out.display(),
        if args.healthy_only {
            ""
        } else {
            ", fleet-fault.png"
        }
    );
    Ok(())
}

fn group_label(group: &Group, cases: &[FleetCase]) -> String {
    format!(
        "{} of {} {}",
        cases[group.case].name(),
        group.robots,
        if group.sharing { "sharing" } else { "alone" }
    )
}

/// How long a set stopped as Ctrl-C stops it may take before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(10);

/// Ends every running set (and `extra`): a fleet whose robot failed cannot be used. Each is
/// stopped as Ctrl-C stops a run (its launcher removes the robot's files), and killed only
/// when it has not ended within [`STOP_GRACE`].
fn stop_all(
    running: &mut Vec<(Vec<std::process::Child>, &Group, Instant)>,
    mut extra: Vec<std::process::Child>,
) {
    use nix::sys::signal::{kill, Signal};
    use nix::unistd::Pid;
    for (children, _, _) in running.drain(..) {
        extra.extend(children);
    }
    for child in &extra {
        let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGINT);
    }
    let deadline = Instant::now() + STOP_GRACE;
    for child in &mut extra {
        while matches!(child.try_wait(), Ok(None)) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = child.kill();
        let _ = child.wait();
    }
}

/// A robot's runs from its run folder, in order, and its steps.
fn read_runs(dir: &Path, runs: u32) -> Result<(Vec<Vec<Episode>>, u64), Failure> {
    let csv = launcher::episodes_path(dir);
    let rows = launcher::read_episodes(&csv).map_err(Failure::runtime)?;
    let mut out = vec![Vec::new(); runs as usize];
    let mut steps = 0;
    for row in rows {
        let Some(episodes) = out.get_mut(row.run as usize) else {
            return Err(Failure::runtime(format!(
                "{}: run {} is not one of this set's",
                csv.display(),
                row.run
            )));
        };
        episodes.push(Episode {
            steps: row.steps,
            resets: row.resets,
            capped: row.capped != 0,
        });
        steps += u64::from(row.steps);
    }
    Ok((out, steps))
}
