//! `phototaxis bench --bridges`: what each simulated world's bridge costs the loop, in one
//! run: `sim-bridge` (the reference world) beside `mujoco-bridge` (the robot in MuJoCo).
//!
//! - **Lockstep**: sets of `--runs` runs of 10 episodes with each bridge, alternately, every
//!   process blocking (block/futex): steps/s over the episodes' own time and the step's
//!   distribution (frame to frame, as the bridge times it).
//! - **Real time at 20 ms**: a set with each bridge measured for `--realtime-s`: the
//!   control period's deviation from 20 ms and the periods that ended unanswered.

use std::path::Path;

use anyhow::{bail, Context, Result};
use phototaxis_launcher::on_path;
use phototaxis_launcher::spawn::{MUJOCO_BRIDGE, MUJOCO_INSTALL};
use phototaxis_runtime::measure::LatencyRow;
use phototaxis_types::config::{WaitMode, Wake};

use crate::measured::{Measured, Waiting};
use crate::report::{fmt_cpu, fmt_row, header};
use crate::sets::{realtime_args, set_run};

/// Lockstep sets per bridge, alternating.
const ROUNDS: usize = 3;
/// The real-time period measured, in ms.
const PERIOD_MS: f64 = 20.0;
const BRIDGES: [&str; 2] = ["sim", "mujoco"];

/// Runs every measurement, prints it and writes `bridges.csv` to `out`.
pub(crate) fn measure(
    phototaxis: &Path,
    out: &Path,
    runs: u32,
    window: std::time::Duration,
) -> Result<()> {
    if on_path(MUJOCO_BRIDGE).is_none() {
        bail!("{MUJOCO_BRIDGE} is not on the PATH: install it with `{MUJOCO_INSTALL}`");
    }
    let mut csv = String::from("what,bridge,count,p50_us,p99_us,p999_us,max_us,steps_per_s\n");
    let row = |what: &str, bridge: &str, r: Option<&LatencyRow>, rate: f64| {
        r.map_or(format!("{what},{bridge},0,,,,,{rate:.1}\n"), |r| {
            format!(
                "{what},{bridge},{},{:.3},{:.3},{:.3},{:.3},{rate:.1}\n",
                r.count, r.p50_us, r.p99_us, r.p999_us, r.max_us
            )
        })
    };

    println!("lockstep set, {runs} runs x 10 episodes, block/futex, {ROUNDS} sets per bridge, alternating");
    println!("{}", header());
    let mut rates: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for round in 0..ROUNDS {
        for (index, bridge) in BRIDGES.into_iter().enumerate() {
            let mut args = vec!["--runs".to_string(), runs.to_string()];
            args.extend(["--bridge".to_string(), bridge.to_string()]);
            args.extend(Waiting::new(WaitMode::Block, Wake::Futex).run_args());
            let m = set_run(
                phototaxis,
                out,
                &format!("bridge-{bridge}-{round}"),
                &args,
                None,
            )?;
            let rate = m.steps_per_s.unwrap_or(0.0);
            rates[index].push(rate);
            if let Some(r) = m.p("step") {
                println!("{}", fmt_row(&format!("{bridge} step"), r));
            }
            println!(
                "{:<34} {rate:.0} steps/s; bridge {:.0} us of CPU per step",
                format!("{bridge} throughput"),
                bridge_cpu_us(&m)
            );
            csv += &row("lockstep step", bridge, m.p("step"), rate);
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (sim, mujoco) = (median(&mut rates[0]), median(&mut rates[1]));
    println!(
        "median steps/s: sim-bridge {sim:.0}, mujoco-bridge {mujoco:.0} ({:.2} x)",
        mujoco / sim
    );

    println!(
        "\nreal time at {PERIOD_MS} ms, {:.0} s each: deviation of the control period from its target",
        window.as_secs_f64()
    );
    println!("{}", header());
    for bridge in BRIDGES {
        let mut args = realtime_args(PERIOD_MS);
        args.extend(["--bridge".to_string(), bridge.to_string()]);
        let m = set_run(
            phototaxis,
            out,
            &format!("bridge-{bridge}-realtime"),
            &args,
            Some(window),
        )?;
        let unanswered = m.p("unanswered").map_or(0, |r| r.count);
        if let Some(r) = m.p("period-deviation") {
            println!(
                "{}   {unanswered} unanswered; cpu: {}",
                fmt_row(&format!("{bridge} period deviation"), r),
                fmt_cpu(&m.cpu)
            );
        }
        csv += &row(
            "realtime 20ms period-deviation",
            bridge,
            m.p("period-deviation"),
            0.0,
        );
        csv += &row("realtime 20ms unanswered", bridge, m.p("unanswered"), 0.0);
    }
    let path = out.join("bridges.csv");
    std::fs::write(&path, csv).with_context(|| format!("cannot write {}", path.display()))?;
    println!("\nwrote {}", path.display());
    Ok(())
}

/// The bridge's CPU time per step over its life, in microseconds.
fn bridge_cpu_us(m: &Measured) -> f64 {
    m.cpu_us_per_step
        .iter()
        .find(|(role, _)| role == "bridge")
        .map_or(f64::NAN, |(_, us)| *us)
}
