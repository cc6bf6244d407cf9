//! `phototaxis bench --zenoh`: what a robot's `zenoh-gateway` costs and how late its
//! telemetry arrives. Lockstep runs without and with a gateway, alternated pair by pair so
//! both see the same machine (it is shared: the baseline is measured in the same run); the
//! gateway's CPU in real time at the default rates; every sample from its publication on
//! the robot to its receipt by a Zenoh client over loopback; and a bare Zenoh ping-pong of a
//! sample's JSON over loopback (what a round trip to a learner on another host costs at
//! least); and the same gateway with ROS 2 publishing on against JSON alone (steps/s,
//! its CPU and the set's), pair by pair in the same run.
//!
//! Its sets talk over loopback TCP with `--insecure`: they are the bench's own, live only
//! for the measurement, and TCP keeps the figures comparable with a network link.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use phototaxis_gateway::session::{self, Endpoints};
use phototaxis_types::clock::monotonic_ns;
use zenoh::Wait;

use crate::sets::{set_robot, set_run};

/// Pairs of lockstep runs (without, with a gateway).
const PAIRS: usize = 3;
/// The real-time period of the latency run: 500 samples/s, every one sent.
const LATENCY_PERIOD_MS: f64 = 2.0;

pub(crate) fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

pub(crate) fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied().unwrap_or(f64::NAN)
}

pub(crate) fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

pub(crate) fn measure(phototaxis: &Path, out: &Path, runs: u32, window: Duration) -> Result<()> {
    let mut csv = String::from("metric,value\n");
    println!(
        "\nzenoh gateway: lockstep, {runs} runs x 10 episodes, without and with it, {PAIRS} pairs"
    );
    let (mut base, mut with) = (Vec::new(), Vec::new());
    for pair in 0..PAIRS {
        for gateway in [false, true] {
            let name = format!(
                "zenoh-lockstep-{}-{pair}",
                if gateway { "with" } else { "without" }
            );
            let mut args = vec!["--runs".to_string(), runs.to_string()];
            if gateway {
                args.extend([
                    "--zenoh-listen".into(),
                    format!("tcp/127.0.0.1:{}", free_port()?),
                    "--insecure".into(),
                ]);
            }
            let m = set_run(phototaxis, out, &name, &args, None)?;
            let steps = m.steps_per_s.unwrap_or(f64::NAN);
            let p99 = m.p("step").map_or(f64::NAN, |r| r.p99_us);
            println!(
                "{:<34} {steps:.0} steps/s, step p99 {p99:.1} us",
                if gateway {
                    "  with gateway"
                } else {
                    "  without gateway"
                }
            );
            if gateway { &mut with } else { &mut base }.push((steps, p99));
        }
    }
    let steps_ratio = median(with.iter().zip(&base).map(|(w, b)| w.0 / b.0).collect());
    let p99_ratio = median(with.iter().zip(&base).map(|(w, b)| w.1 / b.1).collect());
    println!(
        "with/without gateway, median of pairs: steps/s x{steps_ratio:.3}, step p99 x{p99_ratio:.3}"
    );
    csv += &format!(
        "lockstep_steps_per_s_ratio,{steps_ratio:.4}\nlockstep_step_p99_ratio,{p99_ratio:.4}\n"
    );
    for (label, values) in [("without", &base), ("with", &with)] {
        csv += &format!(
            "lockstep_steps_per_s_{label},{:.0}\nlockstep_step_p99_us_{label},{:.1}\n",
            median(values.iter().map(|v| v.0).collect()),
            median(values.iter().map(|v| v.1).collect())
        );
    }

    // The gateway's CPU at the default rates, beside the set's own, over the window's
    // second half.
    let args = vec![
        "--clock".to_string(),
        "realtime".into(),
        "--period-ms".into(),
        "20".into(),
        "--episodes".into(),
        "100000".into(),
        "--zenoh-listen".into(),
        format!("tcp/127.0.0.1:{}", free_port()?),
        "--insecure".into(),
    ];
    let m = set_run(phototaxis, out, "zenoh-cpu", &args, Some(window))?;
    let gateway_cpu = m
        .cpu
        .iter()
        .find(|(name, _)| name == "zenoh-gateway")
        .map(|(_, cpu)| *cpu)
        .context("the gateway's CPU was not measured (no zenoh-gateway process seen)")?;
    let set_cpu: f64 = m
        .cpu
        .iter()
        .filter(|(n, _)| n != "zenoh-gateway")
        .map(|(_, c)| c)
        .sum();
    println!(
        "real time 20 ms, default rates: gateway {gateway_cpu:.2} % of a core, the set's processes {set_cpu:.2} %"
    );
    csv +=
        &format!("gateway_cpu_percent_20ms,{gateway_cpu:.3}\nset_cpu_percent_20ms,{set_cpu:.3}\n");

    csv += &ros2_row(phototaxis, out, runs, window)?;

    // Every sample, publication on the robot → receipt here (one clock: the same machine).
    let port = free_port()?;
    let config = out.join("zenoh-latency.toml");
    std::fs::write(
        &config,
        format!(
            "[zenoh]\nlisten = [\"tcp/127.0.0.1:{port}\"]\ninsecure = true\n\
             [zenoh.rates]\nframe = 0.0\nsample = 0.0\naction = 0.0\nmotor = 0.0\nepisode = 0.0\n"
        ),
    )?;
    let name = "zenoh-latency";
    let robot = set_robot(name);
    let (done, delays) = (
        Arc::new(AtomicBool::new(false)),
        Arc::new(Mutex::new(Vec::new())),
    );
    let subscriber = {
        let (done, delays) = (done.clone(), delays.clone());
        std::thread::spawn(move || subscribe(port, &robot, &done, &delays))
    };
    let period = LATENCY_PERIOD_MS.to_string();
    let args = [
        "--config",
        &config.display().to_string(),
        "--clock",
        "realtime",
        "--period-ms",
        &period,
        "--episodes",
        "100000",
    ]
    .map(String::from);
    let run = set_run(phototaxis, out, name, &args, Some(window));
    done.store(true, Ordering::Relaxed);
    let subscribed = subscriber
        .join()
        .map_err(|_| anyhow::anyhow!("the subscriber panicked"))?;
    run?;
    subscribed?;
    let mut delays = std::mem::take(&mut *delays.lock().expect("delays"));
    if delays.len() < 10 {
        bail!("only {} samples arrived over zenoh", delays.len());
    }
    delays.sort_by(f64::total_cmp);
    let (p50, p99, max) = (
        quantile(&delays, 0.5),
        quantile(&delays, 0.99),
        quantile(&delays, 1.0),
    );
    println!(
        "telemetry over loopback, sample published → received ({} samples, {LATENCY_PERIOD_MS} ms period, every sample sent): median {p50:.0} us, p99 {p99:.0} us, max {max:.0} us",
        delays.len()
    );
    csv += &format!("telemetry_samples,{}\ntelemetry_p50_us,{p50:.1}\ntelemetry_p99_us,{p99:.1}\ntelemetry_max_us,{max:.1}\n", delays.len());
    let rtts = ping_pong(PING_PONGS)?;
    let (p50, p99, max) = (
        quantile(&rtts, 0.5),
        quantile(&rtts, 0.99),
        quantile(&rtts, 1.0),
    );
    println!(
        "bare zenoh ping-pong over loopback, a sample's JSON each way ({} round trips): median {p50:.0} us, p99 {p99:.0} us, max {max:.0} us",
        rtts.len()
    );
    csv += &format!("ping_pong_round_trips,{}\nping_pong_p50_us,{p50:.1}\nping_pong_p99_us,{p99:.1}\nping_pong_max_us,{max:.1}\n", rtts.len());
    let path = out.join("zenoh.csv");
    std::fs::write(&path, csv).with_context(|| format!("cannot write {}", path.display()))?;
    println!("figures in {}", path.display());
    Ok(())
}

/// The gateway's cost with ROS 2 publishing on (`[zenoh.ros2] enabled = true`: every
/// stream also as its ROS 2 topics, in CDR with rmw_zenoh's keys, attachments and
/// liveliness tokens) against JSON alone, measured here pair by pair like the gateway's own
/// cost: lockstep steps/s at the default rates, and the gateway's CPU (and the whole
/// set's) in real time, at 20 ms with the default rates and at 2 ms with every sample sent.
/// Returns its CSV rows.
fn ros2_row(phototaxis: &Path, out: &Path, runs: u32, window: Duration) -> Result<String> {
    let write = |name: &str, text: &str| -> Result<String> {
        let path = out.join(name);
        std::fs::write(&path, text)?;
        Ok(path.display().to_string())
    };
    let ros2 = "[zenoh.ros2]\nenabled = true\n";
    let every = "[zenoh.rates]\nframe = 0.0\nsample = 0.0\naction = 0.0\nmotor = 0.0\nepisode = 0.0\nsafety = 0.0\nlearner-state = 0.0\n";
    let default_rates = [None, Some(write("zenoh-ros2.toml", ros2)?)];
    let default_rates_watched = default_rates.clone();
    let every_sample = [
        Some(write("zenoh-every.toml", every)?),
        Some(write("zenoh-every-ros2.toml", &format!("{every}{ros2}"))?),
    ];
    println!(
        "\nzenoh gateway with ROS 2 publishing: lockstep, {runs} runs x 10 episodes, JSON alone and ROS 2 on, {PAIRS} pairs"
    );
    let runs = runs.to_string();
    let lockstep = Variant {
        tag: "lockstep",
        args: &["--runs", &runs],
        configs: &default_rates,
        watched: false,
    };
    let (mut json, mut ros) = (Vec::new(), Vec::new());
    for pair in 0..PAIRS {
        for on in [false, true] {
            let m = lockstep.run(phototaxis, out, pair, on, None)?;
            let steps = m.steps_per_s.unwrap_or(f64::NAN);
            println!("  {:<32} {steps:.0} steps/s", label(on));
            if on { &mut ros } else { &mut json }.push(steps);
        }
    }
    let steps_ratio = median(ros.iter().zip(&json).map(|(r, j)| r / j).collect());
    println!("ROS 2 on / JSON alone, median of pairs: steps/s x{steps_ratio:.3}");
    let mut csv = format!(
        "ros2_lockstep_steps_per_s_ratio,{steps_ratio:.4}\nros2_lockstep_steps_per_s_json,{:.0}\nros2_lockstep_steps_per_s_on,{:.0}\n",
        median(json),
        median(ros)
    );
    let realtime = |period| {
        [
            "--clock",
            "realtime",
            "--period-ms",
            period,
            "--episodes",
            "100000",
        ]
    };
    let cpu_variants = [
        (
            "20ms",
            "real time 20 ms, default rates",
            Variant {
                tag: "cpu-20ms",
                args: &realtime("20"),
                configs: &default_rates,
                watched: false,
            },
        ),
        (
            "20ms_watched",
            "real time 20 ms, default rates, a subscriber of every key",
            Variant {
                tag: "cpu-20ms-watched",
                args: &realtime("20"),
                configs: &default_rates_watched,
                watched: true,
            },
        ),
        (
            "2ms_every",
            "real time 2 ms, every sample sent",
            Variant {
                tag: "cpu-2ms-every",
                args: &realtime("2"),
                configs: &every_sample,
                watched: false,
            },
        ),
    ];
    for (key, what, variant) in cpu_variants {
        // The gateway's CPU, and the set's with it, over each window's second half.
        let (mut json, mut ros) = (Vec::new(), Vec::new());
        for pair in 0..PAIRS {
            for on in [false, true] {
                let m = variant.run(phototaxis, out, pair, on, Some(window))?;
                let gateway = m
                    .cpu
                    .iter()
                    .find(|(name, _)| name == "zenoh-gateway")
                    .map(|(_, cpu)| *cpu)
                    .context(
                        "the gateway's CPU was not measured (no zenoh-gateway process seen)",
                    )?;
                let set: f64 = m.cpu.iter().map(|(_, c)| c).sum();
                println!(
                    "  {:<32} {what}: gateway {gateway:.2} % of a core, the set with it {set:.2} %",
                    label(on)
                );
                if on { &mut ros } else { &mut json }.push((gateway, set));
            }
        }
        let ratio = |of: fn(&(f64, f64)) -> f64| {
            median(ros.iter().zip(&json).map(|(r, j)| of(r) / of(j)).collect())
        };
        let (gateway_ratio, set_ratio) = (ratio(|c| c.0), ratio(|c| c.1));
        println!(
            "ROS 2 on / JSON alone, {what}, median of pairs: gateway CPU x{gateway_ratio:.3}, the set's CPU x{set_ratio:.3}"
        );
        csv += &format!(
            "ros2_gateway_cpu_ratio_{key},{gateway_ratio:.4}\nros2_set_cpu_ratio_{key},{set_ratio:.4}\n"
        );
        for (label, values) in [("json", &json), ("on", &ros)] {
            csv += &format!(
                "ros2_gateway_cpu_percent_{key}_{label},{:.3}\nros2_set_cpu_percent_{key}_{label},{:.3}\n",
                median(values.iter().map(|v| v.0).collect()),
                median(values.iter().map(|v| v.1).collect())
            );
        }
    }
    Ok(csv)
}

fn label(ros2: bool) -> &'static str {
    if ros2 {
        "ROS 2 on"
    } else {
        "JSON alone"
    }
}

/// One kind of set of the ROS 2 rows: its `phototaxis run` arguments, and the config of
/// its JSON-alone and its ROS-2-on halves (None: the defaults). A watched set has a Zenoh
/// client subscribed to every key of its gateway (JSON and ROS 2 alike) while it runs, as
/// a ROS 2 tool would be: the gateway publishes a ROS 2 topic only while something
/// subscribes to it, so an unwatched set measures what ROS 2 on costs when nobody looks.
struct Variant<'a> {
    tag: &'a str,
    args: &'a [&'a str],
    configs: &'a [Option<String>; 2],
    watched: bool,
}

impl Variant<'_> {
    /// Runs its JSON-alone (`on` false) or ROS-2-on half of pair `pair`, the gateway on a
    /// loopback port of its own.
    fn run(
        &self,
        phototaxis: &Path,
        out: &Path,
        pair: usize,
        on: bool,
        window: Option<Duration>,
    ) -> Result<crate::measured::Measured> {
        let mut args: Vec<String> = self.args.iter().map(|a| a.to_string()).collect();
        let port = free_port()?;
        args.extend([
            "--zenoh-listen".into(),
            format!("tcp/127.0.0.1:{port}"),
            "--insecure".into(),
        ]);
        if let Some(config) = &self.configs[usize::from(on)] {
            args.extend(["--config".into(), config.clone()]);
        }
        let name = format!(
            "zenoh-ros2-{}-{}-{pair}",
            self.tag,
            if on { "on" } else { "off" }
        );
        if !self.watched {
            return set_run(phototaxis, out, &name, &args, window);
        }
        let done = Arc::new(AtomicBool::new(false));
        let watcher = {
            let done = done.clone();
            std::thread::spawn(move || watch(port, &done))
        };
        let measured = set_run(phototaxis, out, &name, &args, window);
        done.store(true, Ordering::Relaxed);
        let (json, ros) = watcher
            .join()
            .map_err(|_| anyhow::anyhow!("the watcher panicked"))??;
        println!("    watched: {json} JSON samples, {ros} ROS 2 samples received");
        if on && ros == 0 {
            bail!("{name}: the watcher received no ROS 2 sample");
        }
        measured
    }
}

/// A Zenoh client of the gateway on `port`, once it listens (within 30 s, or until `done`).
fn client_of(port: u16, done: &AtomicBool) -> Result<zenoh::Session> {
    let endpoints = Endpoints {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        insecure: true,
        ..Endpoints::default()
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        match session::open(&endpoints, zenoh::config::WhatAmI::Client) {
            Ok(session) => return Ok(session),
            Err(_) if Instant::now() < deadline && !done.load(Ordering::Relaxed) => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => return Err(e.context("the gateway never listened")),
        }
    }
}

/// Subscribes to every key of the gateway on `port` until `done`; the JSON and the ROS 2
/// samples received (ROS 2 keys begin with the domain id, JSON keys with `phototaxis/`).
fn watch(port: u16, done: &AtomicBool) -> Result<(u64, u64)> {
    let session = client_of(port, done)?;
    let subscriber = session
        .declare_subscriber("**")
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?;
    let (mut json, mut ros) = (0, 0);
    while !done.load(Ordering::Relaxed) {
        if let Ok(Some(sample)) = subscriber.recv_timeout(Duration::from_millis(100)) {
            if sample.key_expr().as_str().starts_with("phototaxis/") {
                json += 1;
            } else {
                ros += 1;
            }
        }
    }
    Ok((json, ros))
}

/// Round trips of the ping-pong (after as many to warm up).
const PING_PONGS: usize = 2000;

/// `rounds` round trips between a client and a peer over loopback TCP, each way a sample's
/// JSON, reliable and with congestion control "block" (as a learner's samples and actions
/// would go); the round-trip times in microseconds, sorted.
fn ping_pong(rounds: usize) -> Result<Vec<f64>> {
    let z = |e: zenoh::Error| anyhow::anyhow!("zenoh ping-pong: {e}");
    let port = free_port()?;
    let endpoint = vec![format!("tcp/127.0.0.1:{port}")];
    let peer = session::open(
        &Endpoints {
            listen: endpoint.clone(),
            insecure: true,
            ..Endpoints::default()
        },
        zenoh::config::WhatAmI::Peer,
    )?;
    let client = session::open(
        &Endpoints {
            connect: endpoint,
            insecure: true,
            ..Endpoints::default()
        },
        zenoh::config::WhatAmI::Client,
    )?;
    let block = zenoh::qos::CongestionControl::Block;
    let pong = peer
        .declare_publisher("phototaxis-bench/pong")
        .congestion_control(block)
        .wait()
        .map_err(z)?;
    let _echo = peer
        .declare_subscriber("phototaxis-bench/ping")
        .callback(move |sample| {
            let _ = pong.put(sample.payload().clone()).wait();
        })
        .wait()
        .map_err(z)?;
    let ping = client
        .declare_publisher("phototaxis-bench/ping")
        .congestion_control(block)
        .wait()
        .map_err(z)?;
    let pongs = client
        .declare_subscriber("phototaxis-bench/pong")
        .wait()
        .map_err(z)?;
    let payload = br#"{"seq":61,"stamp_ns":11609869184258,"frame_stamp_ns":11609869005253,"readings":[52.0,57.0,60.0],"inputs":[52.0,57.0,60.0],"episode":2,"flags":0,"run":0,"reserved":0}"#;
    // The subscriptions take a moment to reach the other side: ping until a pong comes.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        ping.put(payload.as_slice()).wait().map_err(z)?;
        if let Ok(Some(_)) = pongs.recv_timeout(Duration::from_millis(100)) {
            break;
        }
        if Instant::now() > deadline {
            bail!("no pong within 10 s");
        }
    }
    while let Ok(Some(_)) = pongs.try_recv() {}
    let mut rtts = Vec::with_capacity(rounds);
    for i in 0..2 * rounds {
        let sent = Instant::now();
        ping.put(payload.as_slice()).wait().map_err(z)?;
        match pongs.recv_timeout(Duration::from_secs(5)) {
            Ok(Some(_)) => {}
            _ => bail!("round trip {i}: no pong within 5 s"),
        }
        if i >= rounds {
            rtts.push(sent.elapsed().as_secs_f64() * 1e6);
        }
    }
    rtts.sort_by(f64::total_cmp);
    Ok(rtts)
}

/// Receives `robot`'s samples until `done`, keeping each one's delay in microseconds.
fn subscribe(port: u16, robot: &str, done: &AtomicBool, delays: &Mutex<Vec<f64>>) -> Result<()> {
    let session = client_of(port, done)?;
    let subscriber = session
        .declare_subscriber(format!("phototaxis/{robot}/sample"))
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?;
    while !done.load(Ordering::Relaxed) {
        if let Ok(Some(sample)) = subscriber.recv_timeout(Duration::from_millis(100)) {
            let received = monotonic_ns();
            let v: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes())?;
            if let Some(stamp) = v["stamp_ns"].as_u64() {
                delays
                    .lock()
                    .expect("delays")
                    .push(received.saturating_sub(stamp) as f64 / 1e3);
            }
        }
    }
    Ok(())
}
