//! phototaxis: the launcher and supervisor of robot service sets, and the tools to look at
//! and break a running set from another terminal.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::{Args, Parser, Subcommand};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_launcher as launcher;
use phototaxis_runtime::ipc::{robot_nodes, RobotIpc};
use phototaxis_runtime::process::init_logging;
use phototaxis_tools::chaos::{self, Chaos};
use phototaxis_tools::inspect::{self, state_name};
use phototaxis_types::config::{
    BridgeKind, Clock, ConfigError, Policy, RobotConfig, WaitMode, Wake, WeightInit, MAX_PERIOD_MS,
    MIN_PERIOD_MS,
};
use phototaxis_types::payloads::SetStatus;
use phototaxis_types::{exit, names, Role};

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
    /// Start one robot's service set (bridge + four services), supervise it and run its episodes.
    Run(RunArgs),
    /// Show the processes of a running set: pid, state, restarts, age of the last sample.
    Status(RobotArgs),
    /// Every robot's service set running on this machine, with its processes.
    List {
        /// One JSON document instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Print one stream of a running robot live (text or JSON lines), or its rate (--hz).
    Echo(phototaxis_tools::inspect::EchoArgs),
    /// Record every data stream of a running robot to an MCAP file until Ctrl-C or the end
    /// of its run.
    Record(phototaxis_tools::record::RecordArgs),
    /// Serve every stream of a running robot live over the Foxglove WebSocket protocol (open
    /// it in the Foxglove app) until Ctrl-C or the end of its run.
    View(phototaxis_tools::view::ViewArgs),
    /// Feed a recording's sensor samples to a fresh learner and check that it reproduces the
    /// recorded actions and learner states bit for bit. (To play its frames into a live set,
    /// faster or slower than real time: `phototaxis run --replay FILE.mcap [--speed X]`.)
    Replay {
        /// An MCAP file from `phototaxis run --record`.
        recording: PathBuf,
        /// The run's config, if the recording holds none.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Draw a recording: the robot's paths in the arena (trajectory.png) and the steps to
    /// the goal per episode (learning.png).
    Plot {
        /// An MCAP file from `phototaxis record` or `run --record`.
        recording: PathBuf,
        /// Folder for the PNG files (default: beside the recording).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// The run of the set to draw the paths of.
        #[arg(long, default_value_t = 0)]
        run: u32,
        /// Episodes to draw the paths of (default: the first three and the last three).
        #[arg(long, value_delimiter = ',')]
        episodes: Vec<u32>,
        /// The run's config (its arena and lamp; default: the reference world).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// SIGKILL one process of a running set (the launcher then restarts it).
    Kill {
        #[command(flatten)]
        robot: RobotArgs,
        /// bridge, sensor, learner, actuator or watchdog.
        service: Role,
    },
    /// Replace the running learner by a new process (a new build or other options) that takes
    /// over its complete state; returns once the new learner is active.
    SwapLearner {
        #[command(flatten)]
        robot: RobotArgs,
        /// Executable of the new learner (default: the installed learner-service).
        #[arg(long, value_name = "PATH")]
        exe: Option<PathBuf>,
        #[arg(long, value_enum)]
        policy: Option<Policy>,
        #[arg(long)]
        epsilon: Option<f64>,
        #[arg(long)]
        tau: Option<f64>,
        #[arg(long)]
        alpha: Option<f64>,
        /// How long the new learner waits for the hand-over before it starts from the last
        /// checkpoint.
        #[arg(long, value_name = "MS")]
        handover_timeout_ms: Option<u64>,
        /// Swap this many times in a row and print the hand-over times (median, max).
        #[arg(long, default_value_t = 1)]
        repeat: u32,
    },
    /// Measure the loop against raw iceoryx2 and Unix-socket rings, in every wait mode, and
    /// check the performance targets (prints median/p99/p99.9/max, writes CSV).
    Bench(phototaxis_bench::BenchArgs),
    /// One process of a `bench` ring (started by `bench`).
    #[command(hide = true)]
    RingNode(phototaxis_bench::RingNode),
    /// Reproduce an experiment through the process set (one robot set per chunk of runs).
    Experiment {
        #[command(subcommand)]
        which: ExperimentKind,
    },
    /// Run a set (as `run` does) while killing random processes at random times, then check
    /// the invariants; exits non-zero if one broke. Restart limits are raised to fit the
    /// kills, backoff is capped at 50 ms, and without --episodes it runs 6 episodes per kill.
    Chaos {
        #[command(flatten)]
        run: RunArgs,
        /// Number of processes to kill.
        #[arg(long, default_value_t = 10)]
        kills: u32,
        /// Longest pause after a recovery before the next kill.
        #[arg(long, value_name = "MS", default_value_t = 20)]
        max_gap_ms: u64,
    },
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
    /// Independent runs back to back in this set, each from a fresh world and learner; run
    /// i is seeded seed + i.
    #[arg(long)]
    runs: Option<u32>,
    /// Lockstep, simulated world: how many of the runs go through the set at once (run i in
    /// lane i % N; default: the config's `run.in_flight`, 1). Each run's episodes are what
    /// it does alone; a dead bridge, learner or watchdog then stops the set.
    #[arg(long, value_name = "N")]
    in_flight: Option<u32>,
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long, value_enum)]
    clock: Option<Clock>,
    /// Control period in real-time mode, in ms (fractions allowed, e.g. 0.125 for 8,000 frames/s).
    #[arg(long, value_name = "MS")]
    period_ms: Option<f64>,
    /// How the set's processes wait for samples (default: the config's `ipc.wait`).
    #[arg(long, value_enum)]
    wait: Option<WaitMode>,
    /// What wakes a blocked process (default: the config's `ipc.wake`).
    #[arg(long, value_enum)]
    wake: Option<Wake>,
    /// The CPUs the set runs on, e.g. `1` or `0,1` (default: the config's `ipc.cpus`).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    cpus: Option<Vec<usize>>,
    /// Which bridge drives the robot: the simulated world or a real robot through its
    /// ev3-agent (default: the config's `bridge.kind`).
    #[arg(long, value_enum)]
    bridge: Option<BridgeKind>,
    /// hw bridge: the agent's address (default: the config's `bridge.link`).
    #[arg(long, value_name = "HOST:PORT")]
    link: Option<String>,
    /// Folder for episodes.csv, the motor log and the resolved config
    /// (default: phototaxis-runs/<robot>).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print no per-episode progress.
    #[arg(long)]
    quiet: bool,
    /// Record every data stream of the run, from its first frame, to this MCAP file.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// Play the frames of this recording into the set instead of a world or a robot, with the
    /// config it holds (other options override it) and as many runs and episodes as it
    /// finished.
    #[arg(long, value_name = "FILE.mcap", conflicts_with_all = ["bridge", "link"])]
    replay: Option<PathBuf>,
    /// Real-time replay: play the frames this many times faster than the recorded control
    /// period (0.5: half as fast). A lockstep replay goes as fast as the set answers.
    #[arg(long, requires = "replay")]
    speed: Option<f64>,
}

#[derive(Debug, Args)]
struct RobotArgs {
    #[arg(long, default_value = "robot1")]
    robot: String,
    /// The robot's config file, if it sets its own `ipc.prefix`.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Subcommand)]
enum ExperimentKind {
    /// The paper's Fig. 3 and 4: no fault, left sensor x 0.1 from the start, from episode 4.
    Paper(PaperArgs),
    /// Beyond the paper: the lamp moves to another place after episode 5 and the robot must
    /// re-adapt; compared with the lamp staying put.
    MovingLamp(PaperArgs),
}

#[derive(Debug, Args)]
struct PaperArgs {
    /// Runs per case.
    #[arg(long, default_value_t = 10)]
    runs: u32,
    #[arg(long, default_value_t = 10)]
    episodes: u32,
    /// Run i of every case uses seed S + i.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Folder for the CSV, the figures, criteria.txt and the runs
    /// (default: phototaxis-runs/<experiment>).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Robot sets running at once (each case's runs are split into this many sets).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Runs through each set at once (see `run --in-flight`; default: 8, or the `--config`
    /// file's `run.in_flight`); measured on 2 cores, one set with eight in flight beat two
    /// sets of one at a time 2.5 x.
    #[arg(long, value_name = "N")]
    in_flight: Option<u32>,
    /// A robot config to start from (its fault plan is replaced by each case's).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    #[arg(long, value_enum)]
    policy: Option<Policy>,
    #[arg(long)]
    tau: Option<f64>,
    #[arg(long)]
    epsilon: Option<f64>,
    #[arg(long)]
    alpha: Option<f64>,
    #[arg(long, value_enum)]
    init: Option<WeightInit>,
    /// How the sets' processes wait for samples (default: the config's `ipc.wait`).
    #[arg(long, value_enum)]
    wait: Option<WaitMode>,
}

fn resolve(args: &RunArgs) -> anyhow::Result<RobotConfig> {
    let (mut config, origin) = match (&args.replay, &args.config) {
        (Some(recording), config) => (
            phototaxis_tools::replay::replay_set(recording, config.as_deref())?,
            match config {
                Some(file) => format!(
                    "file {} for the recording {} with command-line overrides",
                    file.display(),
                    recording.display()
                ),
                None => format!(
                    "of the recording {} with command-line overrides",
                    recording.display()
                ),
            },
        ),
        (None, Some(path)) => (
            RobotConfig::load(path)?,
            format!("file {} with command-line overrides", path.display()),
        ),
        (None, None) => (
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
    if let Some(runs) = args.runs {
        config.run.runs = runs;
    }
    if let Some(in_flight) = args.in_flight {
        config.run.in_flight = in_flight;
    }
    if let Some(seed) = args.seed {
        config.run.seed = seed;
    }
    if let Some(clock) = args.clock {
        config.run.clock = clock;
    }
    if let Some(period) = args.period_ms {
        config.run.period_ms = period;
    }
    if let Some(wait) = args.wait {
        config.ipc.wait = wait;
    }
    if let Some(wake) = args.wake {
        config.ipc.wake = wake;
    }
    if let Some(cpus) = &args.cpus {
        config.ipc.cpus = cpus.clone();
    }
    if let Some(bridge) = args.bridge {
        config.bridge.kind = bridge;
    }
    if let Some(link) = &args.link {
        config.bridge.link = link.clone();
    }
    if let Some(speed) = args.speed {
        if !(speed.is_finite() && speed > 0.0) {
            anyhow::bail!("--speed {speed}: must be a number above 0");
        }
        if config.run.clock != Clock::Realtime {
            anyhow::bail!(
                "--speed {speed}: paces a real-time replay (add --clock realtime); a lockstep replay goes as fast as the set answers"
            );
        }
        let period_ms = config.run.period_ms / speed;
        if !(MIN_PERIOD_MS..=MAX_PERIOD_MS).contains(&period_ms) {
            anyhow::bail!(
                "--speed {speed}: the recorded {} ms period would be {period_ms} ms; periods go from {MIN_PERIOD_MS} to {MAX_PERIOD_MS} ms (--speed {:.3} to {:.3})",
                config.run.period_ms,
                config.run.period_ms / MAX_PERIOD_MS,
                config.run.period_ms / MIN_PERIOD_MS
            );
        }
        config.run.period_ms = period_ms;
    }
    config
        .validate()
        .map_err(|error| ConfigError::Invalid { origin, error })?;
    Ok(config)
}

/// Chaos mode caps the restart backoff at this, so kills follow each other quickly.
const CHAOS_BACKOFF_MAX_MS: u64 = 50;
/// Without `--episodes`, chaos runs this many episodes per planned kill, so the kills fit in
/// the run (each recovery lets some steps through).
const CHAOS_EPISODES_PER_KILL: u32 = chaos::EPISODES_PER_KILL;

fn error(message: impl std::fmt::Display) -> i32 {
    eprintln!("phototaxis: error: {message}");
    exit::RUNTIME_FAILURE
}

fn run(args: RunArgs, chaos: Option<(u32, u64)>) -> i32 {
    let mut config = match resolve(&args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("phototaxis: error: {e:#}");
            return exit::BAD_CONFIG;
        }
    };
    // Before anything is written or started: every process of the set inherits it.
    if let Err(e) = phototaxis_runtime::process::run_on_cpus(&config.ipc.cpus) {
        eprintln!("phototaxis: error: {e}");
        return exit::BAD_CONFIG;
    }
    // What one run at a time alone supports.
    let single_lane_only = [
        (args.record.is_some(), "a recording holds one robot's frames, to be played back one run at a time; record with 1"),
        (chaos.is_some(), "chaos kills every process of the set, and with runs in flight only the sensor and the actuator come back; use 1"),
    ];
    if let Some((_, why)) = single_lane_only
        .iter()
        .find(|(asked, _)| *asked && config.run.lanes() > 1)
    {
        eprintln!(
            "phototaxis: error: field `run.in_flight` = {}: {why}",
            config.run.in_flight
        );
        return exit::BAD_CONFIG;
    }
    let chaos = chaos.map(|(kills, max_gap_ms)| {
        // Every kill is a restart: the limits must let the planned kills through, and the
        // backoff meant for crash loops would only stretch the run.
        let supervisor = &mut config.supervisor;
        supervisor.max_restarts = supervisor.max_restarts.max(kills + 1);
        supervisor.backoff_max_ms = supervisor.backoff_max_ms.min(CHAOS_BACKOFF_MAX_MS);
        supervisor.backoff_initial_ms = supervisor.backoff_initial_ms.min(CHAOS_BACKOFF_MAX_MS);
        if args.episodes.is_none() {
            config.run.episodes = config.run.episodes.max(CHAOS_EPISODES_PER_KILL * kills);
        }
        Chaos::new(kills, config.run.seed ^ 0xC4A0_5EED, (0, max_gap_ms))
    });
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("phototaxis-runs").join(&config.robot));
    let realtime = config.run.clock == Clock::Realtime;
    println!(
        "robot {}: {} episodes, seed {}, {} clock{}{}",
        config.robot,
        config.run.episodes,
        config.run.seed,
        config.run.clock,
        if realtime {
            format!(", {} ms period", config.run.period_ms)
        } else {
            String::new()
        },
        match config.bridge.kind {
            BridgeKind::Sim => String::new(),
            BridgeKind::Hw => format!(", robot at {}", config.bridge.link),
            BridgeKind::Replay => format!(", playing {}", config.bridge.recording),
        }
    );
    let (episodes, prefix) = (config.run.episodes, config.prefix());
    let mut chaos = chaos;
    let options = launcher::RunOptions {
        quiet: args.quiet,
        record: args.record.as_deref(),
        observer: chaos.as_mut().map(|c| c as &mut dyn launcher::SetObserver),
    };
    let report = match launcher::run(config, &out, options) {
        Ok(report) => report,
        Err(e) => return error(format!("{e:#}")),
    };
    let steps: u64 = report.summaries.iter().map(|s| s.steps as u64).sum();
    let seconds = report.elapsed.as_secs_f64();
    if report.interrupted {
        println!(
            "interrupted after {} episodes; set stopped",
            report.summaries.len()
        );
    }
    if let Some(recording) = &report.recording {
        println!("{recording}");
    }
    let restarts: u32 = report.restarts.values().sum();
    println!(
        "{} episodes, {steps} steps in {seconds:.2} s ({:.0} steps/s), {restarts} restarts; results in {}",
        report.summaries.len(),
        steps as f64 / seconds.max(1e-9),
        report.run_dir.display()
    );
    let Some(chaos) = &chaos else {
        return report.exit_code();
    };
    let (lines, invariants) = chaos::evaluate(chaos, &report, episodes, &prefix);
    println!("chaos: {} kills", chaos.kills.len());
    for line in lines {
        println!("  {line}");
    }
    let mut broken = 0;
    for inv in &invariants {
        println!(
            "  [{}] {}: {}",
            if inv.held { "ok" } else { "BROKEN" },
            inv.name,
            inv.figures
        );
        broken += (!inv.held) as i32;
    }
    if broken > 0 {
        println!("chaos: {broken} invariants broken");
        exit::CHECK_FAILED
    } else {
        println!("chaos: every invariant held");
        exit::OK
    }
}

fn prefix_of(args: &RobotArgs) -> Result<String, String> {
    names::validate_robot_name(&args.robot)?;
    match &args.config {
        Some(path) => RobotConfig::load(path)
            .map(|c| c.prefix())
            .map_err(|e| e.to_string()),
        None => Ok(names::default_prefix(&args.robot)),
    }
}

/// `phototaxis plot`: the figures of a recording.
fn plot_recording(
    recording: &std::path::Path,
    out: Option<PathBuf>,
    run: u32,
    mut episodes: Vec<u32>,
    config: Option<PathBuf>,
) -> anyhow::Result<String> {
    use phototaxis_tools::plot as recording;
    let world = match config {
        Some(path) => RobotConfig::load(&path)?.world,
        None => RobotConfig::default().world,
    };
    let recorded = recording::read(recording)?;
    if episodes.is_empty() {
        let all: Vec<u32> = recorded
            .paths
            .keys()
            .filter(|(r, _)| *r == run)
            .map(|(_, e)| *e)
            .collect();
        episodes = all
            .iter()
            .take(3)
            .chain(all.iter().rev().take(3).rev())
            .copied()
            .collect();
        episodes.dedup();
    }
    let out = out.unwrap_or_else(|| recording.parent().map(PathBuf::from).unwrap_or_default());
    std::fs::create_dir_all(&out)?;
    let (trajectory, learning) = (out.join("trajectory.png"), out.join("learning.png"));
    recording::trajectory_figure(&recorded, run, &episodes, &world, &trajectory)?;
    recording::learning_curve_figure(&recorded, &learning)?;
    Ok(format!(
        "wrote {} (run {run}, episodes {episodes:?}) and {}",
        trajectory.display(),
        learning.display()
    ))
}

/// The newest status the robot's launcher published.
fn fetch_status(args: &RobotArgs) -> Result<SetStatus, String> {
    let prefix = prefix_of(args)?;
    inspect::fetch_status(&args.robot, &prefix).map_err(|e| format!("{e:#}"))
}

fn status(args: RobotArgs) -> i32 {
    let status = match fetch_status(&args) {
        Ok(s) => s,
        Err(e) => return error(e),
    };
    let rows = Role::SERVICE_SET.iter().zip(status.processes.iter());
    if args.json {
        let processes: Vec<serde_json::Value> = rows
            .map(|(role, p)| inspect::process_json(*role, p))
            .collect();
        let doc = serde_json::json!({
            "robot": args.robot,
            "launcher_pid": status.launcher_pid,
            "episodes_done": status.episodes_done,
            "episodes": status.episodes,
            "processes": processes,
        });
        println!("{doc}");
        return exit::OK;
    }
    println!(
        "robot {}: launcher pid {}, {}/{} episodes",
        args.robot, status.launcher_pid, status.episodes_done, status.episodes
    );
    println!(
        "{:<10}{:>8}  {:<11}{:>9}  {:>10}  {:>12}",
        "process", "pid", "state", "restarts", "last exit", "last sample"
    );
    for (role, p) in rows {
        let pid = if p.pid == 0 {
            "-".to_string()
        } else {
            p.pid.to_string()
        };
        let last_exit = match p.last_exit {
            0 => "-".to_string(),
            code if code < 0 => format!("signal {}", -code),
            code => format!("status {code}"),
        };
        let age = if p.last_sample_age_ms.is_finite() {
            format!("{:.1} ms ago", p.last_sample_age_ms)
        } else {
            "none".to_string()
        };
        println!(
            "{:<10}{pid:>8}  {:<11}{:>9}  {last_exit:>10}  {age:>12}",
            role.as_str(),
            state_name(p.state),
            p.restarts
        );
    }
    exit::OK
}

fn kill_service(args: RobotArgs, role: Role) -> i32 {
    if role == Role::Launcher {
        return error("the launcher is not a process of the set; kill it by its pid");
    }
    let status = match fetch_status(&args) {
        Ok(s) => s,
        Err(e) => return error(e),
    };
    let index = Role::SERVICE_SET
        .iter()
        .position(|r| *r == role)
        .expect("a role of the set");
    let process = status.processes[index];
    if process.pid == 0 {
        return error(format!(
            "{role} of {:?} is not running ({})",
            args.robot,
            state_name(process.state)
        ));
    }
    // The status may be a few ms old: only kill the pid iceoryx2 shows as that role's node.
    let prefix = prefix_of(&args).unwrap_or_default();
    let confirmed = robot_nodes(&args.robot, &prefix)
        .map(|nodes| {
            nodes
                .iter()
                .any(|n| n.alive && n.role == Some(role) && n.pid == process.pid)
        })
        .unwrap_or(false);
    if !confirmed {
        return error(format!(
            "{role} of {:?} is changing (pid {} is not its node); try again",
            args.robot, process.pid
        ));
    }
    match kill(Pid::from_raw(process.pid as i32), Signal::SIGKILL) {
        Ok(()) => {
            println!(
                "killed {role} (pid {}) of robot {}",
                process.pid, args.robot
            );
            exit::OK
        }
        Err(e) => error(format!("cannot kill {role} (pid {}): {e}", process.pid)),
    }
}

struct SwapOptions {
    exe: Option<PathBuf>,
    learner_toml: String,
    repeat: u32,
}

fn swap_learner(args: RobotArgs, options: SwapOptions) -> i32 {
    use phototaxis_types::payloads::tool_to_launcher::{get_str, put_str, MAX_OPTIONS, MAX_PATH};
    use phototaxis_types::payloads::{AdminKind, AdminReply, AdminRequest, StartMode};
    let prefix = match prefix_of(&args) {
        Ok(p) => p,
        Err(e) => return error(e),
    };
    if let Err(e) = fetch_status(&args) {
        return error(e);
    }
    let exe = match &options.exe {
        Some(path) => match std::fs::canonicalize(path) {
            Ok(p) => p.to_string_lossy().into_owned(),
            Err(e) => return error(format!("learner executable {}: {e}", path.display())),
        },
        None => String::new(),
    };
    if exe.len() > MAX_PATH || options.learner_toml.len() > MAX_OPTIONS {
        return error("executable path or learner options too long");
    }
    let ipc = match RobotIpc::open_tool(&args.robot, &prefix, "swap") {
        Ok(ipc) => ipc,
        Err(e) => return error(e),
    };
    let (requests, mut replies) = match (ipc.outbox::<AdminRequest>(), ipc.tap::<AdminReply>()) {
        (Ok(r), Ok(t)) => (r, t),
        (Err(e), _) | (_, Err(e)) => return error(e),
    };
    let mut handover_ms = Vec::new();
    for i in 0..options.repeat {
        let id = (std::process::id() as u64) << 32 | i as u64;
        let mut request = AdminRequest {
            id,
            stamp_ns: phototaxis_types::clock::monotonic_ns(),
            kind: AdminKind::SwapLearner as u32,
            exe_len: 0,
            options_len: 0,
            reserved: 0,
            exe: [0; MAX_PATH],
            options: [0; MAX_OPTIONS],
        };
        request.exe_len = put_str(&mut request.exe, &exe);
        request.options_len = put_str(&mut request.options, &options.learner_toml);
        if let Err(e) = requests.send(request) {
            return error(e);
        }
        let deadline = Instant::now() + Duration::from_secs(30);
        let reply = loop {
            let mut found = None;
            replies.poll_each(|r| {
                if r.id == id {
                    found = Some(*r);
                }
            });
            if let Some(r) = found {
                break r;
            }
            if Instant::now() > deadline {
                return error("the launcher did not answer within 30 s");
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        let message = get_str(&reply.message, reply.message_len);
        if reply.ok == 0 {
            return error(format!("swap refused: {message}"));
        }
        let ms = reply.handover_ns as f64 / 1e6;
        handover_ms.push(ms);
        let how = StartMode::from_u32(reply.mode);
        println!(
            "learner generation {} active ({}): hand-over {ms:.3} ms; {message}",
            reply.generation,
            how.as_str()
        );
    }
    if options.repeat > 1 {
        handover_ms.sort_by(f64::total_cmp);
        let median = handover_ms[handover_ms.len() / 2];
        let max = handover_ms[handover_ms.len() - 1];
        println!("{} swaps: hand-over median {median:.3} ms, max {max:.3} ms (request -> final state of the old learner)", options.repeat);
    }
    exit::OK
}

/// What an experiment writes.
struct ExperimentKindFiles {
    name: &'static str,
    cases: &'static [phototaxis_experiment::Case],
    csv: &'static str,
    steps_png: &'static str,
    resets_png: &'static str,
    /// Whether the paper's 12 criteria apply.
    criteria: bool,
}

const PAPER: ExperimentKindFiles = ExperimentKindFiles {
    name: "paper",
    cases: &phototaxis_experiment::Case::ALL,
    csv: "paper.csv",
    steps_png: "fig3.png",
    resets_png: "fig4.png",
    criteria: true,
};

const MOVING_LAMP: ExperimentKindFiles = ExperimentKindFiles {
    name: "moving-lamp",
    cases: &phototaxis_experiment::Case::MOVING_LAMP,
    csv: "moving-lamp.csv",
    steps_png: "moving-lamp-steps.png",
    resets_png: "moving-lamp-resets.png",
    criteria: false,
};

fn run_experiment(args: PaperArgs, kind: &ExperimentKindFiles) -> i32 {
    use phototaxis_experiment::{self as experiment, Case, Episode, Results};
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("phototaxis-runs").join(kind.name));
    let started = Instant::now();
    let mut base = match &args.config {
        Some(path) => match RobotConfig::load(path) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("phototaxis: error: {e}");
                return exit::BAD_CONFIG;
            }
        },
        None => RobotConfig::default(),
    };
    base.run.episodes = args.episodes;
    if let Some(policy) = args.policy {
        base.learner.policy = policy;
    }
    if let Some(v) = args.tau {
        base.learner.tau = v;
    }
    if let Some(v) = args.epsilon {
        base.learner.epsilon = v;
    }
    if let Some(v) = args.alpha {
        base.learner.alpha = v;
    }
    if let Some(init) = args.init {
        base.learner.init = init;
    }
    if let Some(wait) = args.wait {
        base.ipc.wait = wait;
    }
    base.run.in_flight = match (args.in_flight, &args.config) {
        (Some(n), _) => n,
        (None, Some(_)) => base.run.in_flight,
        (None, None) => phototaxis_types::config::MAX_IN_FLIGHT,
    };
    if let Err(e) = base.validate() {
        eprintln!("phototaxis: error: config with command-line overrides: {e}");
        return exit::BAD_CONFIG;
    }
    if args.runs == 0 || args.jobs == 0 {
        eprintln!("phototaxis: error: --runs and --jobs must be at least 1");
        return exit::BAD_CONFIG;
    }
    if let Err(e) = std::fs::create_dir_all(out.join("runs")) {
        return error(format!("cannot create {}: {e}", out.display()));
    }
    let me = match std::env::current_exe() {
        Ok(p) => p,
        Err(e) => return error(format!("cannot find the phototaxis executable: {e}")),
    };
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
    let per_chunk = args.runs.div_ceil(args.jobs.min(args.runs as usize) as u32);
    for (c, case) in kind.cases.iter().enumerate() {
        let mut config = base.clone();
        case.apply(&mut config);
        let file = out.join(format!("{}.toml", case.name()));
        if let Err(e) = std::fs::write(&file, config.to_toml()) {
            return error(format!("cannot write {}: {e}", file.display()));
        }
        for first_run in (0..args.runs).step_by(per_chunk as usize) {
            let name = format!("{}-{first_run}", case.name());
            work.push(Chunk {
                case: c,
                first_run,
                runs: per_chunk.min(args.runs - first_run),
                file: file.clone(),
                dir: out.join("runs").join(&name),
                log: out.join("runs").join(format!("{name}.log")),
            });
        }
    }
    let total_runs = args.runs as u64 * kind.cases.len() as u64;
    let bar = indicatif::ProgressBar::new(total_runs);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} runs {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut per_case: Vec<Vec<Vec<Episode>>> =
        vec![vec![Vec::new(); args.runs as usize]; kind.cases.len()];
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
            let log = match std::fs::File::create(&chunk.log) {
                Ok(f) => f,
                Err(e) => return error(format!("cannot create {}: {e}", chunk.log.display())),
            };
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
            match child {
                Ok(child) => running.push((child, chunk)),
                Err(e) => return error(format!("cannot start a run: {e}")),
            }
        }
        if running.is_empty() {
            break;
        }
        let mut i = 0;
        while i < running.len() {
            let finished = match running[i].0.try_wait() {
                Ok(status) => status,
                Err(e) => return error(format!("cannot wait for a run: {e}")),
            };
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
                return error(format!(
                    "runs {}..{} of {} failed ({status}); log: {}",
                    chunk.first_run,
                    chunk.first_run + chunk.runs,
                    case.name(),
                    chunk.log.display()
                ));
            }
            let csv = launcher::episodes_path(&chunk.dir);
            let rows = match launcher::read_episodes(&csv) {
                Ok(rows) => rows,
                Err(e) => return error(e),
            };
            for row in rows {
                let run = (chunk.first_run + row.run) as usize;
                match per_case[chunk.case].get_mut(run) {
                    Some(episodes) if row.run < chunk.runs => episodes.push(Episode {
                        steps: row.steps,
                        resets: row.resets,
                        capped: row.capped != 0,
                    }),
                    _ => {
                        return error(format!(
                            "{}: run {} is not one of this set's",
                            csv.display(),
                            row.run
                        ))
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
        let text = experiment::criteria_text(&criteria, args.runs);
        print!("{text}");
        outputs.push(("criteria.txt", text));
    }
    println!(
        "{} runs x {} episodes per case, {steps_total} steps in {elapsed:.1} s ({:.0} steps/s through the process set, {} sets at a time)",
        args.runs,
        args.episodes,
        steps_total as f64 / elapsed,
        args.jobs
    );
    for (name, text) in &outputs {
        let path = out.join(name);
        if let Err(e) = std::fs::write(&path, text) {
            return error(format!("cannot write {}: {e}", path.display()));
        }
    }
    let steps_png = out.join(kind.steps_png);
    let resets_png = out.join(kind.resets_png);
    let plotted = phototaxis_experiment::plots::steps_figure(&results, args.runs, &steps_png)
        .and_then(|_| {
            phototaxis_experiment::plots::resets_figure(&results, args.runs, &resets_png)
        });
    if let Err(e) = plotted {
        return error(format!("{e:#} (the CSV is written)"));
    }
    let written: Vec<&str> = outputs
        .iter()
        .map(|(n, _)| *n)
        .chain([kind.steps_png, kind.resets_png])
        .collect();
    println!("wrote {}: {}", out.display(), written.join(", "));
    exit::OK
}

/// How often the experiment's progress bar looks at the running sets.
const PROGRESS_EVERY: Duration = Duration::from_millis(250);

/// Data rows in a CSV being written (0 when it cannot be read yet).
fn written_rows(path: &std::path::Path) -> u64 {
    std::fs::read_to_string(path).map_or(0, |text| text.lines().count().saturating_sub(1) as u64)
}

fn main() {
    let cli = Cli::parse();
    init_logging(match cli.command {
        // Eight ring nodes start at once; iceoryx2 then warns that a node still being created
        // looked dead to another's cleanup, which is harmless there.
        Command::RingNode(_) => "warn,iceoryx2_bb_loggers=error",
        _ => "warn",
    });
    let code = match cli.command {
        Command::Run(args) => run(args, None),
        Command::Experiment {
            which: ExperimentKind::Paper(args),
        } => run_experiment(args, &PAPER),
        Command::Experiment {
            which: ExperimentKind::MovingLamp(args),
        } => run_experiment(args, &MOVING_LAMP),
        Command::Status(args) => status(args),
        Command::List { json } => match inspect::list(json) {
            Ok(text) => {
                println!("{text}");
                exit::OK
            }
            Err(e) => error(format!("list: {e:#}")),
        },
        Command::Record(args) => match phototaxis_tools::record::record(&args) {
            Ok(report) => {
                println!("{}", phototaxis_tools::record::describe(&report, &args.out));
                exit::OK
            }
            Err(e) => error(format!("record: {e:#}")),
        },
        Command::View(args) => {
            let served = phototaxis_tools::view::view(&args, |port| {
                println!(
                    "serving {} on ws://{}:{port} (Foxglove WebSocket protocol)",
                    args.robot, args.host
                );
                let _ = std::io::Write::flush(&mut std::io::stdout());
            });
            match served {
                Ok(report) => {
                    let sent: u64 = report.values().map(|c| c.written).sum();
                    println!(
                        "view of {} ended: {sent} messages sent to clients",
                        args.robot
                    );
                    exit::OK
                }
                Err(e) => error(format!("view: {e:#}")),
            }
        }
        Command::Plot {
            recording,
            out,
            run,
            episodes,
            config,
        } => match plot_recording(&recording, out, run, episodes, config) {
            Ok(text) => {
                println!("{text}");
                exit::OK
            }
            Err(e) => error(format!("plot: {e:#}")),
        },
        Command::Replay { recording, config } => {
            match phototaxis_tools::replay::replay(&recording, config.as_deref()) {
                Ok(r) => {
                    println!(
                        "{}: replayed {} samples: {} actions and {} learner states reproduced bit for bit",
                        recording.display(),
                        r.samples,
                        r.actions_equal,
                        r.states_equal
                    );
                    match r.mismatch {
                        None => exit::OK,
                        Some(m) => error(format!("replay differs from the recording: {m}")),
                    }
                }
                Err(e) => error(format!("replay: {e:#}")),
            }
        }
        Command::Echo(args) => match inspect::echo(&args) {
            Ok(()) => exit::OK,
            Err(e) => error(format!("{e:#}")),
        },
        Command::Bench(args) => match std::env::current_exe()
            .map_err(anyhow::Error::from)
            .and_then(|me| phototaxis_bench::run(&args, &me))
        {
            Ok(()) => exit::OK,
            Err(e) => error(format!("bench: {e:#}")),
        },
        Command::RingNode(node) => match node.run() {
            Ok(()) => exit::OK,
            Err(e) => error(format!("{e:#}")),
        },
        Command::Kill { robot, service } => kill_service(robot, service),
        Command::Chaos {
            run: args,
            kills,
            max_gap_ms,
        } => run(args, Some((kills, max_gap_ms))),
        Command::SwapLearner {
            robot,
            exe,
            policy,
            epsilon,
            tau,
            alpha,
            handover_timeout_ms,
            repeat,
        } => {
            // The changed `[learner]` fields, in the config file's own spelling.
            let mut changes = toml::Table::new();
            if let Some(policy) = policy {
                changes.insert(
                    "policy".into(),
                    toml::Value::try_from(policy).expect("a policy serialises"),
                );
            }
            for (key, value) in [("epsilon", epsilon), ("tau", tau), ("alpha", alpha)] {
                if let Some(v) = value {
                    changes.insert(key.into(), v.into());
                }
            }
            if let Some(ms) = handover_timeout_ms {
                changes.insert("handover_timeout_ms".into(), (ms as i64).into());
            }
            let toml = changes.to_string();
            swap_learner(
                robot,
                SwapOptions {
                    exe,
                    learner_toml: toml,
                    repeat,
                },
            )
        }
    };
    std::process::exit(code);
}
