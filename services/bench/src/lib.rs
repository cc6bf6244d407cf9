//! `phototaxis bench`: how fast the loop is, against baselines measured in the same run.
//!
//! Baselines: a ring of four processes passing the project's frame payload over iceoryx2
//! (the same streams and wait loop the set uses, with no service logic) and over Unix
//! datagram sockets; in the polling modes also a ring of five, as many as the set's loop,
//! and the set's own shape (a ring of four with the fifth process beside it).
//! Then the service set itself in lockstep in each wait mode (every hop timed by the bridge,
//! see [`phototaxis_runtime::measure`]), one run at a time and with [`IN_FLIGHT`] runs in
//! flight (`run.in_flight`: the experiment's throughput), the library path without IPC, the
//! learner's decide + update, the real-time period at 1 ms and 10 ms, and the idle robot at
//! the paper's 450 ms period. Sets run as `phototaxis run` child processes, as a user starts
//! them; ring nodes as `phototaxis-bench ring-node` child processes. Every figure is printed
//! with the ratio it is judged by and written as CSV.
//!
//! The bench is the `phototaxis-bench` binary, which `phototaxis bench` runs; it expects the
//! workspace's binaries side by side (`cargo build --workspace --bins`). `--zenoh` measures
//! only what a robot's Zenoh gateway costs ([`zenoh`]); `--remote-learner` what a learner
//! on another host costs the loop ([`remote_learner`]); `--fleet` what many robots on one
//! machine cost as the fleet grows ([`fleet`]); `--python` what a learner in Python and a
//! stock iceoryx2 client cost ([`python`]); `--stop` how fast the operator's stop takes
//! effect ([`stop`]); `--bridges` what each simulated world's bridge costs ([`bridges`]).

#[cfg(test)]
mod args_bad_input;
mod bridges;
mod fleet;
mod inprocess;
mod measured;
mod python;
mod remote_learner;
mod report;
mod rings;
mod sets;
mod stop;
mod targets;
mod zenoh;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use phototaxis_types::config::WaitMode;

pub use rings::{RingNode, Transport};

use inprocess::InProcess;
use measured::{Measured, Waiting};
use rings::Shape;

/// `phototaxis bench`'s options.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Folder for the CSV files, targets.txt and the runs (default: phototaxis-runs/bench).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Timed loops of each ring.
    #[arg(long, default_value_t = 20_000)]
    pub loops: u64,
    /// Lockstep runs (of 10 episodes, about 700 steps each) per wait mode.
    #[arg(long, default_value_t = 40)]
    pub runs: u32,
    /// Seconds each real-time run is measured.
    #[arg(long, default_value_t = 3.0, value_parser = seconds)]
    pub realtime_s: f64,
    /// Seconds the idle robot (450 ms period) runs; its CPU is measured over the second half.
    #[arg(long, default_value_t = 8.0, value_parser = seconds)]
    pub idle_s: f64,
    /// Measure only what a robot's zenoh gateway costs (steps/s and step p99 without and
    /// with it, its CPU) and its telemetry's latency over loopback.
    #[arg(long)]
    pub zenoh: bool,
    /// Measure only what a remote learner costs, over loopback: sense->act in real time and
    /// lockstep steps/s with the learner local and remote (`phototaxis learner serve`, started
    /// by the bench), and a bare Zenoh ping-pong of the link's messages.
    #[arg(long, conflicts_with = "zenoh")]
    pub remote_learner: bool,
    /// Measure only what a fleet on this machine costs as it grows: `phototaxis up` of each
    /// size in --fleet-sizes at a 20 ms and the paper's 450 ms period, measured for
    /// --fleet-s each (fleet.csv, fleet.png).
    #[arg(long, conflicts_with_all = ["zenoh", "remote_learner"])]
    pub fleet: bool,
    /// Measure only what a learner in Python costs beside the Rust one (decide + update,
    /// lockstep steps/s with each in the slot; `--runs`, at most 10) and what a stock
    /// iceoryx2 publisher costs the set's wake-ups in each wait mode (python.csv). Needs the
    /// Python learner installed: `python3 -m pip install ./python`.
    #[arg(long, conflicts_with_all = ["zenoh", "remote_learner", "fleet"])]
    pub python: bool,
    /// Measure only how fast the operator's stop takes effect on a driving real-time robot
    /// (local, through its gateway, with the launcher frozen; at 20 ms and 450 ms): --stops
    /// stops each (stop.csv).
    #[arg(long, conflicts_with_all = ["zenoh", "remote_learner", "fleet", "python"])]
    pub stop: bool,
    /// Measure only what each simulated world's bridge costs: lockstep steps/s and the step
    /// (`--runs` runs, at most 10) and the real-time period's deviation at 20 ms
    /// (`--realtime-s`), `sim-bridge` beside `mujoco-bridge` (bridges.csv). Needs
    /// mujoco-bridge installed: `python3 -m pip install ./python mujoco`.
    #[arg(long, conflicts_with_all = ["zenoh", "remote_learner", "fleet", "python", "stop"])]
    pub bridges: bool,
    /// The stops --stop gives each way at each period.
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub stops: u32,
    /// The fleet sizes --fleet measures.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16,32", value_parser = clap::value_parser!(u16).range(1..=256))]
    pub fleet_sizes: Vec<u16>,
    /// Seconds each fleet runs; the second half is measured.
    #[arg(long, default_value_t = 10.0, value_parser = seconds)]
    pub fleet_s: f64,
    /// How the fleet's processes wait (default: a fleet file's, block).
    #[arg(long, value_enum)]
    pub fleet_wait: Option<WaitMode>,
}

/// A measuring window in seconds: above 0 and at most a day (a window becomes a deadline,
/// and a negative, NaN or endless one cannot).
fn seconds(text: &str) -> Result<f64, String> {
    let s: f64 = text.parse().map_err(|e| format!("{e}"))?;
    if s > 0.0 && s <= phototaxis_types::config::MAX_WAIT_S as f64 {
        Ok(s)
    } else {
        Err(format!(
            "must be a number of seconds above 0, at most {}",
            phototaxis_types::config::MAX_WAIT_S
        ))
    }
}

/// Processes in a baseline ring.
const RING_NODES: usize = 4;
/// Runs in flight in the throughput sets: as many as the streams hold.
const IN_FLIGHT: u32 = phototaxis_types::config::MAX_IN_FLIGHT;
/// The set's loop has five processes (the bridge and four services): rings of five show
/// what the fifth costs on its own.
const SET_PROCESSES: usize = 5;
// The set's shape is a ring of four with the fifth beside it.
const _: () = assert!(SET_PROCESSES == RING_NODES + 1);

/// The executable of the ring nodes (`phototaxis-bench ring-node`).
pub const BENCH_EXE: &str = "phototaxis-bench";
/// The executable that runs the sets (`phototaxis run`).
pub const PHOTOTAXIS_EXE: &str = "phototaxis";

/// The workspace binary `name` in the folder of the running executable, where
/// `cargo build --workspace --bins` puts them all; `verb` names what it is started for.
pub fn beside_this_executable(name: &str, verb: &str) -> Result<PathBuf> {
    let me = std::env::current_exe().context("cannot find the running executable")?;
    let path = me
        .parent()
        .map_or_else(|| PathBuf::from(name), |dir| dir.join(name));
    if !path.is_file() {
        bail!(
            "`{name} {verb}` cannot start: {} is not there (build it with `cargo build --workspace --bins`)",
            path.display()
        );
    }
    Ok(path)
}

/// Everything one bench measured, as the targets and the CSV files read it.
#[derive(Debug)]
struct Results {
    /// Every ring, by transport, way of waiting and shape.
    rings: Vec<(Transport, Waiting, Shape, Measured)>,
    /// Every lockstep set, by way of waiting and runs in flight.
    sets: Vec<(Waiting, u32, Measured)>,
    /// The real-time sets, by period (ms) and wait mode.
    realtime: Vec<(u64, WaitMode, Measured)>,
    /// The paced blocking sets.
    paced: Vec<(Waiting, Measured)>,
    /// The idle robot.
    idle: Measured,
    inprocess: InProcess,
}

/// Runs every measurement, prints the tables and targets, writes the CSV files. The sets
/// run as `<phototaxis> run`; the ring nodes as `phototaxis-bench ring-node`, found beside
/// the running executable.
pub fn run(args: &BenchArgs, phototaxis: &Path) -> Result<()> {
    let ring_node = beside_this_executable(BENCH_EXE, "ring-node")?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("phototaxis-runs/bench"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    if args.zenoh {
        let window = Duration::from_secs_f64(args.realtime_s);
        return zenoh::measure(phototaxis, &out, args.runs, window);
    }
    if args.fleet {
        let sizes: Vec<usize> = args.fleet_sizes.iter().map(|n| usize::from(*n)).collect();
        let window = Duration::from_secs_f64(args.fleet_s);
        return fleet::measure(phototaxis, &out, &sizes, window, args.fleet_wait);
    }
    if args.python {
        return python::measure(phototaxis, &out, args.runs.min(10));
    }
    if args.stop {
        return stop::measure(phototaxis, &out, args.stops as usize);
    }
    if args.bridges {
        let window = Duration::from_secs_f64(args.realtime_s);
        return bridges::measure(phototaxis, &out, args.runs.min(10), window);
    }
    if args.remote_learner {
        let window = Duration::from_secs_f64(args.realtime_s);
        return remote_learner::measure(phototaxis, &out, args.runs, window);
    }
    let mut latency = report::LatencyCsv::new();
    let one_cpu = measured::last_cpu();
    let rings = rings::measure_all(&ring_node, &out, args.loops, one_cpu, &mut latency)?;
    let sets = sets::lockstep(phototaxis, &out, args.runs, one_cpu, &mut latency)?;
    let inprocess = inprocess::measure(args.runs.max(50));
    let window = Duration::from_secs_f64(args.realtime_s);
    let realtime = sets::realtime(phototaxis, &out, window, &mut latency)?;
    let paced = sets::paced(phototaxis, &out, window, one_cpu, &mut latency)?;
    let idle_window = Duration::from_secs_f64(args.idle_s);
    let idle = sets::idle(phototaxis, &out, idle_window, &mut latency)?;
    let results = Results {
        rings,
        sets,
        realtime,
        paced,
        idle,
        inprocess,
    };
    let targets = targets::judge(&results);
    report::write(&out, &latency, &results, &targets)
}
