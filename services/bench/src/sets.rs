//! The service set itself, run by `phototaxis run` as a user starts it: in lockstep in each
//! wait mode (one run at a time and with [`IN_FLIGHT`] runs in flight), paced in real time
//! at 1 ms, 10 ms and the paced blocking period, and as the idle robot at the paper's
//! 450 ms period.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use phototaxis_runtime::liveness::{children_of, cpu_time_ns, exe_name};
use phototaxis_runtime::measure;
use phototaxis_types::config::{RobotConfig, WaitMode, Wake};

use crate::measured::{wait_child, Measured, Waiting};
use crate::report::{fmt_cpu, fmt_row, header, LatencyCsv};
use crate::IN_FLIGHT;

/// The real-time period of the paced blocking sets: 8,000 frames/s. A step is a frame that
/// follows an action; each episode also has its placement frame (one in about 40), and a
/// frame whose answer came after the next period is idle, so a set that keeps pace delivers
/// the blocking target's 7,000 steps/s and more (7,143 frames/s would give at most 6,970).
/// A set at full speed keeps every vCPU busy, so its wake-ups are cheap; paced, the
/// processes sleep between steps and every hop is a wake-up.
pub(crate) const PACED_PERIOD_MS: f64 = 0.125;
/// The paced sets' deadlines, in the wall time they have at a 1 ms period: samples stale
/// after three periods, motors stopped after two without an action. Three periods of
/// 0.125 ms (rounded up to 1 ms) would turn every millisecond's hiccup of this shared host
/// into a safe stop.
const PACED_STALE_MS: u32 = 3;
const PACED_ACTION_TIMEOUT_MS: u32 = 2;

/// Every lockstep set, one run at a time and with runs in flight; prints each one's hops,
/// throughput and CPU per step as it ends.
pub(crate) fn lockstep(
    phototaxis: &Path,
    out: &Path,
    runs: u32,
    one_cpu: usize,
    csv: &mut LatencyCsv,
) -> Result<Vec<(Waiting, u32, Measured)>> {
    println!("\nservice set, lockstep, {runs} runs x 10 episodes, per wait mode");
    println!("{}", header());
    let block = |wake| Waiting::new(WaitMode::Block, wake);
    let adaptive = |wake| Waiting::new(WaitMode::Adaptive, wake);
    let mut sets = Vec::new();
    let one_at_a_time = [
        block(Wake::Event),
        block(Wake::Futex),
        block(Wake::Futex).on(one_cpu),
        Waiting::new(WaitMode::Yield, Wake::Futex),
        adaptive(Wake::Event),
        adaptive(Wake::Futex),
    ]
    .map(|waiting| (waiting, 1));
    let in_flight = [
        block(Wake::Futex).on(one_cpu),
        Waiting::new(WaitMode::Yield, Wake::Futex),
        adaptive(Wake::Futex),
    ]
    .map(|waiting| (waiting, IN_FLIGHT));
    for (waiting, in_flight) in one_at_a_time.into_iter().chain(in_flight) {
        let (label, prefix) = match in_flight {
            1 => (waiting.label(), String::new()),
            n => (format!("{} x{n}", waiting.label()), format!("x{n}-")),
        };
        let name = format!("lockstep-{prefix}{}", waiting.file_label());
        let mut run_args = vec!["--runs".to_string(), runs.to_string()];
        run_args.extend(["--in-flight".to_string(), in_flight.to_string()]);
        run_args.extend(waiting.run_args());
        let m = set_run(phototaxis, out, &name, &run_args, None)?;
        for r in &m.rows {
            println!("{}", fmt_row(&format!("{label} {}", r.metric), r));
        }
        println!(
            "{:<34} {:.0} steps/s; cpu: {}",
            format!("{label} throughput"),
            m.steps_per_s.unwrap_or(0.0),
            fmt_cpu(&m.cpu)
        );
        let per_step: Vec<String> = m
            .cpu_us_per_step
            .iter()
            .map(|(n, us)| format!("{n} {us:.1}"))
            .collect();
        println!(
            "{:<34} us of CPU per step: {}",
            format!("{label} cost"),
            per_step.join(", ")
        );
        csv.push("lockstep", &m);
        sets.push((waiting, in_flight, m));
    }
    Ok(sets)
}

/// The control period's deviation from its target at 1 ms and 10 ms, each set measured
/// for `window`.
pub(crate) fn realtime(
    phototaxis: &Path,
    out: &Path,
    window: Duration,
    csv: &mut LatencyCsv,
) -> Result<Vec<(u64, WaitMode, Measured)>> {
    println!("\nreal time: deviation of the control period from its target");
    println!("{}", header());
    let mut realtime = Vec::new();
    for (period, wait) in [
        (1u64, WaitMode::Adaptive),
        (1, WaitMode::Yield),
        (10, WaitMode::Adaptive),
    ] {
        let name = format!("realtime-{period}ms-{wait}");
        let mut run_args = realtime_args(period as f64);
        run_args.extend(["--wait".to_string(), wait.to_string()]);
        let m = set_run(phototaxis, out, &name, &run_args, Some(window))?;
        if let Some(r) = m.p("period-deviation") {
            println!("{}   cpu: {}", fmt_row(&name, r), fmt_cpu(&m.cpu));
        }
        csv.push("realtime", &m);
        realtime.push((period, wait, m));
    }
    Ok(realtime)
}

/// The blocking sets paced at [`PACED_PERIOD_MS`], each measured for `window`.
pub(crate) fn paced(
    phototaxis: &Path,
    out: &Path,
    window: Duration,
    one_cpu: usize,
    csv: &mut LatencyCsv,
) -> Result<Vec<(Waiting, Measured)>> {
    println!(
        "\nblocking sets paced at {:.0} frames/s (real time, {PACED_PERIOD_MS} ms period; samples stale after {PACED_STALE_MS} ms, no action for {PACED_ACTION_TIMEOUT_MS} ms stops the motors)",
        1e3 / PACED_PERIOD_MS
    );
    let paced_config = out.join("set").join("paced.toml");
    let stale_periods = (PACED_STALE_MS as f64 / PACED_PERIOD_MS).ceil() as u32;
    std::fs::create_dir_all(out.join("set"))?;
    std::fs::write(
        &paced_config,
        format!(
            "[watchdog]\nrealtime_stale_periods = {stale_periods}\n\
             [actuator]\naction_timeout_ms = {PACED_ACTION_TIMEOUT_MS}\n"
        ),
    )
    .with_context(|| format!("cannot write {}", paced_config.display()))?;
    let block = |wake| Waiting::new(WaitMode::Block, wake);
    let mut paced = Vec::new();
    for waiting in [
        block(Wake::Futex),
        block(Wake::Futex).on(one_cpu),
        block(Wake::Event),
    ] {
        let label = format!("{} paced", waiting.label());
        let name = format!("paced-{}", waiting.file_label());
        let mut run_args = realtime_args(PACED_PERIOD_MS);
        run_args.extend(["--config".to_string(), paced_config.display().to_string()]);
        run_args.extend(waiting.run_args());
        let m = set_run(phototaxis, out, &name, &run_args, Some(window))?;
        println!(
            "{:<34} {:.0} steps/s, {} idle frames, {} safe stops; cpu: {}",
            label,
            m.steps_per_s.unwrap_or(0.0),
            m.idle_frames,
            m.safe_stops,
            fmt_cpu(&m.cpu)
        );
        csv.push("paced", &m);
        paced.push((waiting, m));
    }
    Ok(paced)
}

/// The idle robot at the paper's 450 ms period, measured for `window`.
pub(crate) fn idle(
    phototaxis: &Path,
    out: &Path,
    window: Duration,
    csv: &mut LatencyCsv,
) -> Result<Measured> {
    let idle = set_run(
        phototaxis,
        out,
        "idle-450ms",
        &realtime_args(450.0),
        Some(window),
    )?;
    println!(
        "idle robot, 450 ms period, default wait: cpu: {}",
        fmt_cpu(&idle.cpu)
    );
    csv.push("idle", &idle);
    Ok(idle)
}

/// `phototaxis run` options for a real-time set at `period_ms` that runs until the bench
/// interrupts it.
pub(crate) fn realtime_args(period_ms: f64) -> Vec<String> {
    ["--clock", "realtime", "--period-ms"]
        .map(String::from)
        .into_iter()
        .chain([period_ms.to_string(), "--episodes".into(), "100000".into()])
        .collect()
}

/// A set run by `phototaxis run` with `args`; real-time runs are measured for `window` (CPU
/// from each process's CPU-time clock over the window's second half) and then interrupted.
/// The robot name [`set_run`] gives the set `name`.
pub(crate) fn set_robot(name: &str) -> String {
    format!("bench{}-{name}", std::process::id())
}

pub(crate) fn set_run(
    phototaxis: &Path,
    out: &Path,
    name: &str,
    args: &[String],
    window: Option<Duration>,
) -> Result<Measured> {
    let dir = out.join("set").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    let robot = set_robot(name);
    let log_path = out.join("set").join(format!("{name}.log"));
    std::fs::create_dir_all(out.join("set"))?;
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("cannot create {}", log_path.display()))?;
    let mut child = Command::new(phototaxis)
        .args(["run", "--robot", &robot, "--quiet", "--out"])
        .arg(&dir)
        .args(args)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .context("cannot start phototaxis run")?;
    let mut cpu = Vec::new();
    if let Some(window) = window {
        std::thread::sleep(window / 2);
        let pids = children_of(child.id());
        let before: Vec<Option<u64>> = pids.iter().map(|p| cpu_time_ns(*p)).collect();
        let from = Instant::now();
        std::thread::sleep(window / 2);
        let seconds = from.elapsed().as_secs_f64();
        for (pid, before) in pids.iter().zip(before) {
            if let (Some(a), Some(b)) = (before, cpu_time_ns(*pid)) {
                cpu.push((
                    exe_name(*pid).unwrap_or_default(),
                    100.0 * b.saturating_sub(a) as f64 / 1e9 / seconds,
                ));
            }
        }
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(child.id() as i32),
            nix::sys::signal::Signal::SIGINT,
        )?;
    }
    wait_child(
        &mut child,
        &format!("set {name} (log: {})", log_path.display()),
        window.is_some(),
    )?;
    let rows =
        measure::read_latency_csv(&measure::latency_path(&dir)).map_err(anyhow::Error::msg)?;
    let usage = measure::read_usage(&dir);
    if window.is_none() {
        cpu = usage
            .iter()
            .map(|u| (u.role.clone(), u.cpu_percent()))
            .collect();
    }
    let episodes = phototaxis_launcher::read_episodes(&phototaxis_launcher::episodes_path(&dir))
        .map_err(anyhow::Error::msg)?;
    // Steady-state throughput: steps over the episodes' own wall time (start and stop of
    // the set excluded), every slow step included — not the inverse of the median step.
    // The lanes of runs in flight go at once, each through its runs one after the other:
    // the time is the busiest lane's.
    let config = RobotConfig::load(&phototaxis_launcher::config_path(&dir))?;
    let mut lane_ms = vec![0.0; config.run.lanes()];
    for e in &episodes {
        lane_ms[config.run.lane_of(e.run)] += e.duration_ms;
    }
    let steps: u64 = episodes.iter().map(|e| e.steps as u64).sum();
    let seconds: f64 = lane_ms.iter().copied().fold(0.0, f64::max) / 1000.0;
    Ok(Measured {
        name: name.to_string(),
        rss_kib: usage
            .iter()
            .map(|u| (u.role.clone(), u.peak_rss_kib))
            .collect(),
        rows,
        cpu,
        steps_per_s: (seconds > 0.0).then(|| steps as f64 / seconds),
        safe_stops: episodes.iter().map(|e| e.safe_stops as u64).sum(),
        idle_frames: episodes.iter().map(|e| e.idle_steps as u64).sum(),
        cpu_us_per_step: usage
            .iter()
            .filter(|_| steps > 0)
            .map(|u| (u.role.clone(), 1e6 * (u.user_s + u.system_s) / steps as f64))
            .collect(),
    })
}
