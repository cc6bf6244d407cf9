//! `phototaxis bench --fleet`: what a fleet on one machine costs as it grows. For each
//! period (20 ms, and the paper's 450 ms) and fleet size (1, 2, 4, ... robots) a fleet file
//! is brought up with `phototaxis up`, measured for a fixed window and brought down with
//! `phototaxis down`, as a user would. Per size: start-up time, missed periods and safe
//! stops in the window, sense→act p50/p99, CPU in total, per robot and per process, memory
//! per robot, and wake-ups (context switches) per second. Written to `fleet.csv`, drawn in
//! `fleet.png`.
//!
//! The window's figures come from the streams, through taps read once a second that wake no
//! process of the fleet: missed periods are the frames that followed no action (the bridge
//! marks them `FRAME_IDLE`: the set's answer did not come in its period, or a safe stop held
//! the motors), the loop is frame published → motor command published. Sense→act (to the
//! command taken by the bridge) is the bridge's own timing over the whole run, start-up of
//! the fleet included.

mod plot;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use phototaxis_fleet::watch::LoopTap;
use phototaxis_fleet::FLEET_WAIT;
use phototaxis_runtime::decimals::decimals;
use phototaxis_runtime::ipc::RobotIpc;
use phototaxis_runtime::liveness::{
    children_of, context_switches, cpu_time_ns, exe_name, pss_kib, rss_kib,
};
use phototaxis_runtime::measure::{self, Distribution, LatencyRow};
use phototaxis_runtime::registry::registered_robots;
use phototaxis_runtime::tap::Tap;
use phototaxis_types::config::WaitMode;
use phototaxis_types::names;
use phototaxis_types::payloads::SafetyState;

/// The periods measured: a fast control loop, and the paper's.
pub(crate) const PERIODS_MS: [f64; 2] = [20.0, 450.0];

/// One fleet size at one period.
#[derive(Debug, Clone, serde::Serialize)]
pub(crate) struct FleetRow {
    pub(crate) wait: String,
    pub(crate) period_ms: f64,
    pub(crate) robots: usize,
    #[serde(serialize_with = "decimals::<2, _>")]
    pub(crate) startup_s: f64,
    #[serde(serialize_with = "decimals::<2, _>")]
    pub(crate) stop_s: f64,
    /// Frames in the window, over all robots.
    pub(crate) frames: u64,
    pub(crate) missed_periods: u64,
    pub(crate) safe_stops: u64,
    /// In the window, frame → motor command: the median robot's median, the worst
    /// robot's p99.
    #[serde(serialize_with = "decimals::<1, _>")]
    pub(crate) loop_p50_us: f64,
    #[serde(serialize_with = "decimals::<1, _>")]
    pub(crate) loop_p99_us: f64,
    /// Over the whole run, frame → command taken by the bridge: the median robot's
    /// median, the worst robot's p99.
    #[serde(serialize_with = "decimals::<1, _>")]
    pub(crate) sense_act_p50_us: f64,
    #[serde(serialize_with = "decimals::<1, _>")]
    pub(crate) sense_act_p99_us: f64,
    /// % of one core: every process of the fleet, per robot, per process (mean and most).
    #[serde(serialize_with = "decimals::<2, _>")]
    pub(crate) cpu_total_pct: f64,
    #[serde(serialize_with = "decimals::<3, _>")]
    pub(crate) cpu_per_robot_pct: f64,
    #[serde(serialize_with = "decimals::<3, _>")]
    pub(crate) cpu_per_process_pct: f64,
    #[serde(serialize_with = "decimals::<3, _>")]
    pub(crate) cpu_max_process_pct: f64,
    /// Resident memory of one robot's processes (shared pages counted in each).
    #[serde(serialize_with = "decimals::<1, _>")]
    pub(crate) rss_per_robot_mib: f64,
    /// Proportional memory of one robot's processes (shared pages divided among the
    /// processes that map them): what a robot more costs the machine.
    #[serde(serialize_with = "decimals::<1, _>")]
    pub(crate) pss_per_robot_mib: f64,
    #[serde(serialize_with = "decimals::<0, _>")]
    pub(crate) wakeups_per_s: f64,
    /// Mean CPU % of one core per process of each role, e.g. `bridge=0.41 learner=0.12`.
    pub(crate) cpu_by_role: String,
}

/// Measures every size in `sizes` at both periods for `window` each; prints and writes
/// `fleet.csv` and `fleet.png` into `out`.
pub(crate) fn measure(
    phototaxis: &Path,
    out: &Path,
    sizes: &[usize],
    window: Duration,
    wait: Option<WaitMode>,
) -> Result<()> {
    println!(
        "fleet: {} robots at {:?} ms periods, {:.0} s measured each, wait {}",
        sizes
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(", "),
        PERIODS_MS,
        window.as_secs_f64(),
        wait.map_or(format!("{FLEET_WAIT} (a fleet's default)"), |w| w
            .to_string())
    );
    println!(
        "{:>6} {:>6} {:>8} {:>7} {:>6} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>9} {:>8} {:>9}",
        "period",
        "robots",
        "start s",
        "frames",
        "missed",
        "stops",
        "loop p50",
        "loop p99",
        "s>a p50",
        "s>a p99",
        "cpu %",
        "%/robot",
        "%/proc",
        "PSS MiB",
        "wakeups/s"
    );
    let mut rows = Vec::new();
    for period_ms in PERIODS_MS {
        for &n in sizes {
            let row = one_fleet(phototaxis, out, period_ms, n, window, wait)?;
            println!(
                "{:>6} {:>6} {:>8.2} {:>7} {:>6} {:>6} {:>8.0} {:>8.0} {:>8.0} {:>8.0} {:>8.1} {:>9.3} {:>9.3} {:>8.1} {:>9.0}",
                row.period_ms,
                row.robots,
                row.startup_s,
                row.frames,
                row.missed_periods,
                row.safe_stops,
                row.loop_p50_us,
                row.loop_p99_us,
                row.sense_act_p50_us,
                row.sense_act_p99_us,
                row.cpu_total_pct,
                row.cpu_per_robot_pct,
                row.cpu_per_process_pct,
                row.pss_per_robot_mib,
                row.wakeups_per_s
            );
            rows.push(row);
        }
    }
    let csv_path = out.join("fleet.csv");
    let mut writer = csv::Writer::from_path(&csv_path)
        .with_context(|| format!("cannot write {}", csv_path.display()))?;
    for row in &rows {
        writer.serialize(row)?;
    }
    writer.flush()?;
    let png = out.join("fleet.png");
    plot::draw(&rows, &png)?;
    println!("{}", verdict(&rows, sizes));
    println!("wrote {} and {}", csv_path.display(), png.display());
    Ok(())
}

/// The largest fleet that held its period, and what the largest one measured ran out of.
fn verdict(rows: &[FleetRow], sizes: &[usize]) -> String {
    let fast: Vec<&FleetRow> = rows
        .iter()
        .filter(|r| r.period_ms == PERIODS_MS[0])
        .collect();
    let clean = |r: &&&FleetRow| r.missed_periods == 0 && r.safe_stops == 0;
    let held = fast.iter().filter(clean).map(|r| r.robots).max();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    let idle_ok = rows
        .iter()
        .filter(|r| r.period_ms == PERIODS_MS[1])
        .all(|r| r.cpu_max_process_pct < 1.0);
    let mut text = match held {
        Some(n) if Some(&n) == sizes.iter().max() => format!(
            "at {} ms every fleet measured held its period (up to {n} robots: 0 missed, 0 safe stops)",
            PERIODS_MS[0]
        ),
        Some(n) => format!(
            "at {} ms the largest fleet with 0 missed periods and 0 safe stops: {n} robots",
            PERIODS_MS[0]
        ),
        None => format!("at {} ms no fleet measured held its period", PERIODS_MS[0]),
    };
    if let Some(biggest) = fast.iter().max_by_key(|r| r.robots) {
        text += &format!(
            "; the largest ({} robots) used {:.0} % of one core of {cores:.0} ({:.0} % of the machine), {:.0} wake-ups/s, {:.0} MiB (proportional set size)",
            biggest.robots,
            biggest.cpu_total_pct,
            biggest.cpu_total_pct / cores,
            biggest.wakeups_per_s,
            biggest.pss_per_robot_mib * biggest.robots as f64
        );
    }
    text += &format!(
        "\nat {} ms every process stayed under 1 % of a core at every size: {}",
        PERIODS_MS[1],
        if idle_ok { "yes" } else { "NO" }
    );
    text
}

/// Brings up `n` robots at `period_ms`, measures them for `window`, brings them down.
fn one_fleet(
    phototaxis: &Path,
    out: &Path,
    period_ms: f64,
    n: usize,
    window: Duration,
    wait: Option<WaitMode>,
) -> Result<FleetRow> {
    let tag = format!("{period_ms:.0}ms-{n}");
    let dir = out.join("fleet").join(&tag);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let robots: Vec<String> = (0..n)
        .map(|i| format!("fb{}-{tag}-{i}", std::process::id()))
        .collect();
    let file = dir.join("fleet.toml");
    let mut text = format!(
        "[fleet]\nout = \"runs\"\n[defaults]\nrun.clock = \"realtime\"\nrun.period_ms = {period_ms}\nrun.episodes = 100000\n"
    );
    if let Some(wait) = wait {
        text += &format!("ipc.wait = \"{wait}\"\n");
    }
    for (i, robot) in robots.iter().enumerate() {
        text += &format!("[[robot]]\nname = \"{robot}\"\nrun.seed = {}\n", i + 1);
    }
    std::fs::write(&file, text).with_context(|| format!("cannot write {}", file.display()))?;

    let up = timed(phototaxis, "up", &file, &dir)?;
    let result = measure_running(&robots, window);
    let down = timed(phototaxis, "down", &file, &dir)?;
    for (verb, (output, _)) in [("up", &up), ("down", &down)] {
        if !output.status.success() {
            bail!(
                "phototaxis {verb} of {n} robots failed ({}): see {}",
                output.status,
                dir.join(format!("{verb}.log")).display()
            );
        }
    }
    let (startup_s, stop_s) = (up.1, down.1);
    let live = result?;
    // Each bridge wrote its loop's timings when it ended.
    let mut sense_act = Vec::new();
    for robot in &robots {
        let path = measure::latency_path(&dir.join("runs").join(robot));
        let rows = measure::read_latency_csv(&path).map_err(anyhow::Error::msg)?;
        sense_act.extend(rows.into_iter().find(|r| r.metric == "sense->act"));
    }
    let (sense_act_p50_us, sense_act_p99_us) = median_and_worst(&sense_act);
    let window: Vec<LatencyRow> = live
        .loops
        .iter()
        .filter(|d| d.count() > 0)
        .map(|d| d.summary("loop"))
        .collect();
    let (loop_p50_us, loop_p99_us) = median_and_worst(&window);
    let processes: usize = live.cpu.values().map(Vec::len).sum();
    let cpu: Vec<f64> = live.cpu.values().flatten().copied().collect();
    let total: f64 = cpu.iter().sum();
    Ok(FleetRow {
        wait: wait.unwrap_or(FLEET_WAIT).to_string(),
        period_ms,
        robots: n,
        startup_s,
        stop_s,
        frames: live.frames,
        missed_periods: live.missed,
        safe_stops: live.safe_stops,
        loop_p50_us,
        loop_p99_us,
        sense_act_p50_us,
        sense_act_p99_us,
        cpu_total_pct: total,
        cpu_per_robot_pct: total / n as f64,
        cpu_per_process_pct: total / processes.max(1) as f64,
        cpu_max_process_pct: cpu.iter().copied().fold(0.0, f64::max),
        rss_per_robot_mib: live.rss_kib as f64 / 1024.0 / n as f64,
        pss_per_robot_mib: live.pss_kib as f64 / 1024.0 / n as f64,
        wakeups_per_s: live.wakeups_per_s,
        cpu_by_role: live
            .cpu
            .iter()
            .map(|(role, v)| format!("{role}={:.3}", v.iter().sum::<f64>() / v.len() as f64))
            .collect::<Vec<_>>()
            .join(" "),
    })
}

/// `phototaxis VERB FILE` to its end, its output kept in `<dir>/<verb>.log`; with the
/// seconds it took.
fn timed(
    phototaxis: &Path,
    verb: &str,
    file: &Path,
    dir: &Path,
) -> Result<(std::process::Output, f64)> {
    let began = Instant::now();
    let output = Command::new(phototaxis)
        .arg(verb)
        .arg(file)
        .output()
        .with_context(|| format!("cannot run phototaxis {verb}"))?;
    let took = began.elapsed().as_secs_f64();
    let log = dir.join(format!("{verb}.log"));
    std::fs::write(&log, [&output.stdout[..], &output.stderr[..]].concat())
        .with_context(|| format!("cannot write {}", log.display()))?;
    Ok((output, took))
}

/// What the window showed of the running fleet.
#[derive(Debug, Default)]
struct Live {
    frames: u64,
    missed: u64,
    safe_stops: u64,
    /// CPU % of one core of each process, by role (executable name).
    cpu: BTreeMap<String, Vec<f64>>,
    rss_kib: u64,
    pss_kib: u64,
    wakeups_per_s: f64,
    /// Per robot, its frame → motor command times in the window.
    loops: Vec<Distribution>,
}

/// The median robot's p50 and the worst robot's p99 of one timing per robot (NaN when no
/// robot has it).
fn median_and_worst(rows: &[LatencyRow]) -> (f64, f64) {
    let mut p50s: Vec<f64> = rows.iter().map(|r| r.p50_us).collect();
    p50s.sort_by(f64::total_cmp);
    let median = p50s.get(p50s.len() / 2).copied().unwrap_or(f64::NAN);
    let worst = rows.iter().map(|r| r.p99_us).fold(f64::NAN, f64::max);
    (median, worst)
}

/// A robot's taps for the window.
struct Watched {
    // The taps go before the node they were opened on.
    stream: LoopTap,
    safety: Tap<SafetyState>,
    _ipc: RobotIpc,
}

/// Watches the running `robots` for `window`: the first half lets them settle, the
/// second is measured.
fn measure_running(robots: &[String], window: Duration) -> Result<Live> {
    let registered = registered_robots()?;
    let mut launchers = Vec::new();
    for robot in robots {
        let r = registered
            .iter()
            .find(|r| &r.robot == robot && r.alive)
            .with_context(|| format!("robot {robot} is not running after phototaxis up"))?;
        launchers.push((r.launcher_pid, names::default_prefix(robot)));
    }
    std::thread::sleep(window / 2);
    let mut watched = Vec::new();
    for robot in robots {
        let ipc = RobotIpc::open_tool(robot, &names::default_prefix(robot), "bench")?;
        let mut w = Watched {
            stream: LoopTap::open(&ipc)?,
            safety: ipc.tap()?,
            _ipc: ipc,
        };
        w.stream.drain(|_, _| {});
        watched.push(w);
    }
    // The newest safety state is history; frames count from here on.
    let stops_before: Vec<u64> = watched
        .iter_mut()
        .map(|w| w.safety.poll().map_or(0, |s| s.safe_stops))
        .collect();
    let pids: Vec<u32> = launchers
        .iter()
        .flat_map(|(pid, _)| std::iter::once(*pid).chain(children_of(*pid)))
        .collect();
    let before: Vec<(Option<u64>, Option<u64>)> = pids
        .iter()
        .map(|p| (cpu_time_ns(*p), context_switches(*p)))
        .collect();
    let from = Instant::now();
    let mut live = Live {
        loops: watched.iter().map(|_| Distribution::default()).collect(),
        ..Live::default()
    };
    let measured = window / 2;
    while from.elapsed() < measured {
        std::thread::sleep(Duration::from_secs(1).min(measured.saturating_sub(from.elapsed())));
        for (w, loops) in watched.iter_mut().zip(&mut live.loops) {
            let drained = w.stream.drain(|_, ns| loops.record_ns(ns));
            live.frames += drained.samples;
            live.missed += drained.idle;
        }
    }
    let seconds = from.elapsed().as_secs_f64();
    let mut switched = 0u64;
    for (pid, (cpu0, sw0)) in pids.iter().zip(before) {
        if let (Some(a), Some(b)) = (cpu0, cpu_time_ns(*pid)) {
            let role = exe_name(*pid).unwrap_or_else(|| "?".into());
            let pct = 100.0 * b.saturating_sub(a) as f64 / 1e9 / seconds;
            live.cpu.entry(role).or_default().push(pct);
        }
        if let (Some(a), Some(b)) = (sw0, context_switches(*pid)) {
            switched += b.saturating_sub(a);
        }
        live.rss_kib += rss_kib(*pid).unwrap_or(0);
        live.pss_kib += pss_kib(*pid).unwrap_or(0);
    }
    live.wakeups_per_s = switched as f64 / seconds;
    live.safe_stops = watched
        .iter_mut()
        .zip(stops_before)
        .map(|(w, before)| {
            w.safety
                .poll()
                .map_or(0, |s| s.safe_stops.saturating_sub(before))
        })
        .sum();
    Ok(live)
}
