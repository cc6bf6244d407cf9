//! `phototaxis bench --python`: what a learner written in Python costs beside the Rust one,
//! and what a stock iceoryx2 client costs the set, in one run.
//!
//! - **Learners**: decide + update per sample of the paper's learner in Rust and in Python
//!   (the repository's package, `pip install ./python`), each in its own loop; then lockstep
//!   sets with each learner in the slot, alternately: steps/s, sense->act and the learner's
//!   CPU per step.
//! - **Stock clients**: the sample -> action round trip through `learner-service` in each
//!   wait mode and wake-up, from a publisher that keeps the send count (the set's own) and
//!   from a stock one (no port name, no send count: publish, then notify). The client spins
//!   on the answer in both, so what differs is how the learner is woken.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use iceoryx2::prelude::*;
use phototaxis_launcher::{on_path, PYTHON_LEARNER};
use phototaxis_runtime::ipc::{iceoryx_config, remove_leftover_files, RobotIpc};
use phototaxis_runtime::measure::{Distribution, LatencyRow};
use phototaxis_types::config::{WaitMode, Wake};
use phototaxis_types::names::{self, Role};
use phototaxis_types::payloads::{Action, Lifecycle, LifecycleState, Message, SensorSample};

use crate::measured::Waiting;
use crate::report::{fmt_row, header};
use crate::sets::set_run;

/// Times `PaperLearner.on_sample` in batches of 1,000 (the Rust learner's measure); prints
/// the median and p99 of the nanoseconds per sample as JSON.
const PYTHON_LEARNER_NS: &str = r#"
import json, random, time
from phototaxis.learner import PaperLearner
from phototaxis.payloads import SensorSample
random.seed(7)
samples = []
for seq in range(1024):
    sample = SensorSample(seq=seq)
    sample.readings[:] = sample.inputs[:] = [random.uniform(50.0, 70.0) for _ in range(3)]
    samples.append(sample)
learner, seq, per_sample = PaperLearner(epsilon=0.2, seed=1), 0, []
for batch in range(300):
    started = time.perf_counter_ns()
    for _ in range(1000):
        sample = samples[seq % 1024]
        sample.seq = seq
        learner.on_sample(sample)
        seq += 1
    per_sample.append((time.perf_counter_ns() - started) / 1000)
per_sample.sort()
print(json.dumps({"p50_ns": per_sample[len(per_sample) // 2],
                  "p99_ns": per_sample[int(len(per_sample) * 0.99)]}))
"#;

/// Lockstep sets per learner, alternating.
const ROUNDS: usize = 3;
/// Round trips per client and wait mode.
const ROUND_TRIPS: u64 = 3000;

/// Runs every measurement, prints it and writes `python.csv` to `out`.
pub(crate) fn measure(phototaxis: &Path, out: &Path, runs: u32) -> Result<()> {
    let Some(python_learner) = on_path(PYTHON_LEARNER) else {
        bail!("{PYTHON_LEARNER} is not on the PATH: install the Python learner with `python3 -m pip install ./python`");
    };
    let mut csv = String::from("what,learner,p50_us,p99_us,steps_per_s,learner_cpu_us_per_step\n");

    println!("learner decide + update, per sample");
    let (rust_p50, rust_p99) = crate::inprocess::learner_ns();
    let (py_p50, py_p99) = python_learner_ns()?;
    println!("rust    median {rust_p50:>9.0} ns, p99 {rust_p99:>9.0} ns");
    println!(
        "python  median {py_p50:>9.0} ns, p99 {py_p99:>9.0} ns  ({:.0} x the Rust learner)",
        py_p50 / rust_p50
    );
    for (learner, p50, p99) in [("rust", rust_p50, rust_p99), ("python", py_p50, py_p99)] {
        csv += &format!(
            "decide+update,{learner},{:.3},{:.3},,\n",
            p50 / 1e3,
            p99 / 1e3
        );
    }

    let config = out.join("python-learner.toml");
    std::fs::create_dir_all(out)?;
    std::fs::write(
        &config,
        format!(
            "[supervisor.executables]\nlearner = {:?}\n",
            python_learner.display().to_string()
        ),
    )?;
    println!("\nlockstep set, {runs} runs x 10 episodes, block/futex, {ROUNDS} sets per learner, alternating");
    println!("{}", header());
    let mut rates: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for round in 0..ROUNDS {
        for (index, learner) in ["rust", "python"].into_iter().enumerate() {
            let mut args = vec!["--runs".to_string(), runs.to_string()];
            args.extend(Waiting::new(WaitMode::Block, Wake::Futex).run_args());
            if learner == "python" {
                args.extend(["--config".to_string(), config.display().to_string()]);
            }
            let m = set_run(
                phototaxis,
                out,
                &format!("python-{learner}-{round}"),
                &args,
                None,
            )?;
            let rate = m.steps_per_s.unwrap_or(0.0);
            rates[index].push(rate);
            let learner_cpu = m
                .cpu_us_per_step
                .iter()
                .find(|(role, _)| role == "learner")
                .map_or(f64::NAN, |(_, us)| *us);
            if let Some(r) = m.p("sense->act") {
                println!("{}", fmt_row(&format!("{learner} sense->act"), r));
                csv += &format!(
                    "lockstep sense->act,{learner},{:.3},{:.3},{rate:.0},{learner_cpu:.2}\n",
                    r.p50_us, r.p99_us
                );
            }
            println!(
                "{:<34} {rate:.0} steps/s; learner {learner_cpu:.1} us of CPU per step",
                format!("{learner} throughput")
            );
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (rust_rate, py_rate) = (median(&mut rates[0]), median(&mut rates[1]));
    println!(
        "median steps/s: rust {rust_rate:.0}, python {py_rate:.0} ({:.2} x)",
        py_rate / rust_rate
    );

    println!("\nsample -> action through learner-service, {ROUND_TRIPS} round trips, the client spinning");
    println!("{}", header());
    let learner_service =
        crate::beside_this_executable("learner-service", "(the bench's learner)")?;
    for (mode, wake) in [
        (WaitMode::Block, Wake::Event),
        (WaitMode::Block, Wake::Futex),
        (WaitMode::Adaptive, Wake::Event),
        (WaitMode::Adaptive, Wake::Futex),
        (WaitMode::Yield, Wake::Futex),
    ] {
        let label = format!("{mode}/{wake}");
        let [counted, stock] = round_trips(&learner_service, out, mode, wake)?;
        println!(
            "{}",
            fmt_row(&format!("{label} counted publisher"), &counted)
        );
        println!(
            "{}   {:.2} x",
            fmt_row(&format!("{label} stock publisher"), &stock),
            stock.p50_us / counted.p50_us
        );
        for (client, r) in [("counted", &counted), ("stock", &stock)] {
            csv += &format!(
                "round trip {label},{client},{:.3},{:.3},,\n",
                r.p50_us, r.p99_us
            );
        }
    }
    let path = out.join("python.csv");
    std::fs::write(&path, csv).with_context(|| format!("cannot write {}", path.display()))?;
    println!("\nwrote {}", path.display());
    Ok(())
}

/// The Python learner's nanoseconds per sample, median and p99.
fn python_learner_ns() -> Result<(f64, f64)> {
    let out = Command::new("python3")
        .args(["-c", PYTHON_LEARNER_NS])
        .output()
        .context("cannot run python3")?;
    if !out.status.success() {
        bail!(
            "the Python learner's timing failed (is it installed? python3 -m pip install ./python): {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let ns = |key: &str| doc[key].as_f64().context("the Python timing's JSON");
    Ok((ns("p50_ns")?, ns("p99_ns")?))
}

/// The round trips of a counted publisher, then of a stock one, through a `learner-service`
/// that waits as `mode` and `wake` say.
fn round_trips(
    learner_service: &Path,
    out: &Path,
    mode: WaitMode,
    wake: Wake,
) -> Result<[LatencyRow; 2]> {
    let robot = format!("bench-stock-{}", std::process::id());
    let prefix = names::default_prefix(&robot);
    let dir = out.join("set").join(format!("stock-{mode}-{wake}"));
    std::fs::create_dir_all(&dir)?;
    let config = dir.join("config.toml");
    std::fs::write(
        &config,
        format!("robot = {robot:?}\n[ipc]\nwait = \"{mode}\"\nwake = \"{wake}\"\n"),
    )?;
    // Open before the learner starts, so that its ready report is not missed.
    let ipc = RobotIpc::open(&robot, &prefix, Role::Sensor).map_err(anyhow::Error::msg)?;
    let lifecycle = ipc.inbox::<Lifecycle>().map_err(anyhow::Error::msg)?;
    let mut learner = Command::new(learner_service)
        .arg("--config")
        .arg(&config)
        .stderr(Stdio::null())
        .spawn()
        .context("cannot start learner-service")?;
    let measured = (|| {
        let samples = ipc.outbox::<SensorSample>().map_err(anyhow::Error::msg)?;
        let actions = ipc.inbox::<Action>().map_err(anyhow::Error::msg)?;
        let deadline = Instant::now() + Duration::from_secs(30);
        let mut ready = false;
        while !ready {
            if Instant::now() > deadline {
                bail!("learner-service did not report ready within 30 s");
            }
            lifecycle
                .drain(|l| {
                    ready |=
                        l.role == Role::Learner as u32 && l.state == LifecycleState::Ready as u32
                })
                .map_err(anyhow::Error::msg)?;
            std::thread::sleep(Duration::from_millis(5));
        }
        let mut seq = 0u64;
        let counted = time_round_trips(&actions, &mut seq, |s| {
            samples.send(s).map_err(anyhow::Error::msg)
        })?;
        drop(samples);
        let client = stock_publisher(&robot, &prefix)?;
        let stock = time_round_trips(&actions, &mut seq, |s| {
            client
                .publisher
                .send_copy(s)
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            client
                .notifier
                .notify()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            Ok(())
        })?;
        Ok([counted.summary("counted"), stock.summary("stock")])
    })();
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(learner.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    );
    crate::measured::wait_child(&mut learner, "learner-service", false)?;
    drop((lifecycle, ipc));
    remove_leftover_files(&prefix);
    measured
}

/// A publisher written as iceoryx2's examples write one, and its notifier.
struct StockPublisher {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, SensorSample, ()>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    _node: Node<ipc::Service>,
}

fn stock_publisher(robot: &str, prefix: &str) -> Result<StockPublisher> {
    let err = |e: &dyn std::fmt::Debug| anyhow::anyhow!("stock publisher: {e:?}");
    let config = iceoryx_config(prefix).map_err(anyhow::Error::msg)?;
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()
        .map_err(|e| err(&e))?;
    let name =
        ServiceName::new(&names::service_name(robot, SensorSample::STREAM)).map_err(|e| err(&e))?;
    let publisher = node
        .service_builder(&name)
        .publish_subscribe::<SensorSample>()
        .open()
        .map_err(|e| err(&e))?
        .publisher_builder()
        .create()
        .map_err(|e| err(&e))?;
    let notifier = node
        .service_builder(&name)
        .event()
        .open()
        .map_err(|e| err(&e))?
        .notifier_builder()
        .create()
        .map_err(|e| err(&e))?;
    Ok(StockPublisher {
        publisher,
        notifier,
        _node: node,
    })
}

/// [`ROUND_TRIPS`] samples sent with `send`, each once the answer to the one before came.
fn time_round_trips(
    actions: &phototaxis_runtime::ipc::Inbox<Action>,
    seq: &mut u64,
    mut send: impl FnMut(SensorSample) -> Result<()>,
) -> Result<Distribution> {
    let mut times = Distribution::default();
    for _ in 0..ROUND_TRIPS {
        *seq += 1;
        let started = Instant::now();
        send(SensorSample::healthy(*seq, [55.0, 60.0, 50.0]))?;
        let deadline = started + Duration::from_secs(2);
        let mut answered = false;
        while !answered {
            actions
                .drain(|a| answered |= a.seq == *seq)
                .map_err(anyhow::Error::msg)?;
            if Instant::now() > deadline {
                bail!("sample {} was not answered within 2 s", *seq);
            }
            std::thread::yield_now();
        }
        times.record_ns(started.elapsed().as_nanos() as u64);
    }
    Ok(times)
}
