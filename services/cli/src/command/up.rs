//! `phototaxis up` and `phototaxis down`: a fleet of robots on this machine started from one
//! file and stopped again (the work is in [`phototaxis_fleet`]; this is the command line and
//! what it prints).

use std::cell::Cell;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use phototaxis_fleet::down::{down, Stop};
use phototaxis_fleet::up::{up, Launched, Start};
use phototaxis_fleet::{watch, Fleet};
use phototaxis_runtime::registry::{registered_robots, RegisteredRobot};
use phototaxis_runtime::wait::requested_end;
use phototaxis_types::config::MAX_WAIT_S;
use phototaxis_types::names;

use crate::error::Failure;

#[derive(Debug, Args)]
pub struct UpArgs {
    /// The fleet file: `[defaults]` and one `[[robot]]` table per robot (see
    /// docs/fleet.md).
    #[arg(value_name = "FLEET.toml")]
    pub fleet: PathBuf,
    /// Start only this robot of the file (repeatable).
    #[arg(long, value_name = "NAME")]
    pub robot: Vec<String>,
    /// Stay: report each robot as its run ends, and stop them all on Ctrl-C.
    #[arg(long)]
    pub foreground: bool,
}

#[derive(Debug, Args)]
pub struct DownArgs {
    /// The fleet file whose robots to stop (default: every robot running on this machine).
    #[arg(value_name = "FLEET.toml")]
    pub fleet: Option<PathBuf>,
    /// Stop only this robot (repeatable).
    #[arg(long, value_name = "NAME")]
    pub robot: Vec<String>,
    /// Seconds each robot is given to end its set before it is killed.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=MAX_WAIT_S))]
    pub grace_s: u64,
}

pub fn execute_up(args: UpArgs) -> Result<(), Failure> {
    let fleet = Fleet::load(&args.fleet).map_err(Failure::bad_input)?;
    let robots = fleet.select(&args.robot).map_err(Failure::bad_input)?;
    let phototaxis = std::env::current_exe()
        .map_err(|e| Failure::runtime(format!("cannot find the phototaxis executable: {e}")))?;
    // Ctrl-C during the start calls it off: the handler is in place before the first
    // robot starts, so the robots already started are stopped again.
    let interrupted = Cell::new(false);
    let called_off = || {
        if requested_end().is_some() {
            interrupted.set(true);
        }
        interrupted.get()
    };
    println!(
        "fleet {}: starting {}",
        fleet.file.display(),
        count(robots.len(), "robot")
    );
    let launched = up(
        &robots,
        &phototaxis,
        fleet.start_timeout,
        &called_off,
        print_start,
    );
    if interrupted.get() {
        stop_all(launched)?;
        return Err(Failure::Interrupted);
    }
    let failed: Vec<String> = launched
        .iter()
        .filter(|l| matches!(l.start, Start::Failed(_)))
        .map(|l| l.robot.clone())
        .collect();
    let running = launched.iter().filter(|l| l.child.is_some()).count();
    println!(
        "{running} of {} running; `phototaxis top` shows them, `phototaxis down {}` stops them",
        count(launched.len(), "robot"),
        args.fleet.display()
    );
    if args.foreground {
        stay(launched)?;
    }
    if failed.is_empty() {
        Ok(())
    } else {
        Err(Failure::runtime(format!(
            "{} of {} did not start: {}",
            failed.len(),
            count(robots.len(), "robot"),
            failed.join(", ")
        )))
    }
}

fn print_start(l: &Launched) {
    match &l.start {
        Start::Running { launcher_pid, took } => println!(
            "robot {}: running (launcher pid {launcher_pid}, up in {:.1} s); results in {}",
            l.robot,
            took.as_secs_f64(),
            l.run_dir.display()
        ),
        Start::Finished { took } => println!(
            "robot {}: its run ended within {:.1} s of the start; results in {}",
            l.robot,
            took.as_secs_f64(),
            l.run_dir.display()
        ),
        Start::Failed(why) => println!("robot {}: did not start: {why}", l.robot),
    }
}

/// `up --foreground`: reports each robot as its run ends; Ctrl-C stops those still running.
fn stay(mut launched: Vec<Launched>) -> Result<(), Failure> {
    loop {
        for l in &mut launched {
            let Some(child) = l.child.as_mut() else {
                continue;
            };
            if let Ok(Some(status)) = child.try_wait() {
                let episodes = phototaxis_launcher::read_episodes(
                    &phototaxis_launcher::episodes_path(&l.run_dir),
                )
                .map_or(0, |e| e.len());
                println!(
                    "robot {}: ended ({status}) after {episodes} episodes",
                    l.robot
                );
                l.child = None;
            }
        }
        if launched.iter().all(|l| l.child.is_none()) {
            return Ok(());
        }
        if requested_end().is_some() {
            stop_all(launched)?;
            return Err(Failure::Interrupted);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Stops the robots of `launched` still running (Ctrl-C), as `down` does.
fn stop_all(mut launched: Vec<Launched>) -> Result<(), Failure> {
    let names: Vec<String> = launched
        .iter()
        .filter(|l| l.child.is_some())
        .map(|l| l.robot.clone())
        .collect();
    let targets = watch::running(&names).map_err(|e| Failure::runtime(format!("{e:#}")))?;
    println!("stopping {}", count(targets.len(), "robot"));
    let outcome = report_down(&targets, Duration::from_secs(30));
    for l in &mut launched {
        if let Some(mut child) = l.child.take() {
            let _ = child.wait();
        }
    }
    outcome
}

pub fn execute_down(args: DownArgs) -> Result<(), Failure> {
    for name in &args.robot {
        names::validate_robot_name(name)
            .map_err(|e| Failure::bad_input(format!("--robot: {e}")))?;
    }
    let mut names: Vec<String> = match &args.fleet {
        Some(file) => {
            let fleet = Fleet::load(file).map_err(Failure::bad_input)?;
            let robots = fleet.select(&args.robot).map_err(Failure::bad_input)?;
            robots.iter().map(|r| r.name().to_string()).collect()
        }
        None if !args.robot.is_empty() => args.robot.clone(),
        None => registered_robots()
            .map_err(|e| Failure::runtime(format!("{e}")))?
            .into_iter()
            .filter(|r| r.alive)
            .map(|r| r.robot)
            .collect(),
    };
    if names.is_empty() {
        println!("no robot is running on this machine");
        return Ok(());
    }
    // The last started goes first.
    names.reverse();
    let targets = watch::running(&names).map_err(|e| Failure::runtime(format!("{e:#}")))?;
    report_down(&targets, Duration::from_secs(args.grace_s))
}

/// Stops `targets` and prints how each went; fails when one had to be killed or could
/// not be stopped.
fn report_down(
    targets: &[(String, Option<RegisteredRobot>)],
    grace: Duration,
) -> Result<(), Failure> {
    let began = Instant::now();
    let outcomes = down(targets, grace);
    let mut bad = Vec::new();
    for ((robot, _), outcome) in targets.iter().zip(&outcomes) {
        println!("robot {robot}: {outcome}");
        if matches!(outcome, Stop::Killed | Stop::Refused(_)) {
            bad.push(robot.as_str());
        }
    }
    let stopped = outcomes
        .iter()
        .filter(|o| matches!(o, Stop::Stopped { .. } | Stop::Killed))
        .count();
    println!(
        "{} stopped in {:.1} s",
        count(stopped, "robot"),
        began.elapsed().as_secs_f64()
    );
    if bad.is_empty() {
        Ok(())
    } else {
        Err(Failure::runtime(format!(
            "not stopped in order: {}",
            bad.join(", ")
        )))
    }
}

/// `n` things, in the singular for one.
fn count(n: usize, thing: &str) -> String {
    if n == 1 {
        format!("1 {thing}")
    } else {
        format!("{n} {thing}s")
    }
}
