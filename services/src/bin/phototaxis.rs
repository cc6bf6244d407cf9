//! phototaxis: the launcher and supervisor of robot service sets.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use phototaxis_services::launcher;
use phototaxis_types::config::{Clock, ConfigError, RobotConfig};
use phototaxis_types::exit;
use phototaxis_types::process::init_logging;

#[derive(Debug, Parser)]
#[command(
    name = "phototaxis",
    version,
    about = "Multi-process runtime for the light-seeking robot"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Start one robot's service set (bridge + four services) and run its episodes.
    Run(RunArgs),
}

#[derive(Debug, Args)]
struct RunArgs {
    /// The robot's TOML config (defaults: the paper's experiment on the reference world).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Robot name (letters, digits, '-'); names its services and its shared memory.
    #[arg(long)]
    robot: Option<String>,
    #[arg(long)]
    episodes: Option<u32>,
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long, value_enum)]
    clock: Option<ClockArg>,
    /// Control period in real-time mode.
    #[arg(long, value_name = "MS")]
    period_ms: Option<u64>,
    /// Folder for episodes.csv and the resolved config (default: phototaxis-runs/<robot>).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print no per-episode progress.
    #[arg(long)]
    quiet: bool,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ClockArg {
    Lockstep,
    Realtime,
}

fn resolve(args: &RunArgs) -> Result<RobotConfig, ConfigError> {
    let (mut config, origin) = match &args.config {
        Some(path) => (
            RobotConfig::load(path)?,
            format!("file {} with command-line overrides", path.display()),
        ),
        None => (
            RobotConfig::default(),
            "defaults with command-line overrides".to_string(),
        ),
    };
    if let Some(robot) = &args.robot {
        config.robot = robot.clone();
    }
    if let Some(episodes) = args.episodes {
        config.run.episodes = episodes;
    }
    if let Some(seed) = args.seed {
        config.run.seed = seed;
    }
    if let Some(clock) = args.clock {
        config.run.clock = match clock {
            ClockArg::Lockstep => Clock::Lockstep,
            ClockArg::Realtime => Clock::Realtime,
        };
    }
    if let Some(period) = args.period_ms {
        config.run.period_ms = period;
    }
    config
        .validate()
        .map_err(|error| ConfigError::Invalid { origin, error })?;
    Ok(config)
}

fn run(args: RunArgs) -> i32 {
    let config = match resolve(&args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("phototaxis: error: {e}");
            return exit::BAD_CONFIG;
        }
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("phototaxis-runs").join(&config.robot));
    println!(
        "robot {}: {} episodes, seed {}, {} clock{}",
        config.robot,
        config.run.episodes,
        config.run.seed,
        config.run.clock,
        if config.run.clock == Clock::Realtime {
            format!(", {} ms period", config.run.period_ms)
        } else {
            String::new()
        }
    );
    match launcher::run(config, &out, args.quiet) {
        Ok(report) => {
            let steps: u64 = report.summaries.iter().map(|s| s.steps as u64).sum();
            let seconds = report.elapsed.as_secs_f64();
            if report.interrupted {
                println!(
                    "interrupted after {} episodes; set stopped",
                    report.summaries.len()
                );
            }
            println!(
                "{} episodes, {steps} steps in {seconds:.2} s ({:.0} steps/s); episodes in {}",
                report.summaries.len(),
                steps as f64 / seconds.max(1e-9),
                report.episodes_csv.display()
            );
            report.exit_code()
        }
        Err(e) => {
            eprintln!("phototaxis: error: {e:#}");
            exit::RUNTIME_FAILURE
        }
    }
}

fn main() {
    init_logging("warn");
    let cli = Cli::parse();
    let code = match cli.command {
        Command::Run(args) => run(args),
    };
    std::process::exit(code);
}
