//! The `zenoh-gateway` process of a robot: its streams on Zenoh (the JSON the recorder
//! writes, at per-stream rates), a liveliness token while it runs, the `status` and
//! `config` queries, and the remote commands.
//!
//! It reads the robot's streams through taps, which no publisher waits for or wakes: the
//! loop never waits for the gateway or the network, and a dead or slow gateway costs the
//! robot nothing. Telemetry is sent with congestion control "drop" (a slow subscriber loses
//! samples, it does not hold the gateway); summaries are sent with "block", so a subscriber
//! that keeps up gets every one.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use phototaxis_recording::status::status_json;
use phototaxis_runtime::ipc::RobotIpc;
use phototaxis_runtime::tap::Tap;
use phototaxis_runtime::wait::requested_end;
use phototaxis_types::config::{RobotConfig, ZenohConfig};
use phototaxis_types::payloads::{
    Action, EpisodeEvent, EpisodeSummary, LearnerState, Message, MotorCommand, RawFrame,
    SafetyState, SensorSample, SetStatus, Verdict,
};
use phototaxis_types::Role;
use zenoh::bytes::Encoding;
use zenoh::config::WhatAmI;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crate::commands::CommandHandler;
use crate::keys;
use crate::ros2;
use crate::session::{self, Endpoints};
use phototaxis_ros2::RosPayload;

#[derive(Debug, clap::Parser)]
#[command(
    name = "zenoh-gateway",
    about = "phototaxis zenoh-gateway: a robot's streams, status and commands on Zenoh"
)]
pub struct GatewayArgs {
    /// The robot's resolved config (the run folder's config.toml); its `[zenoh]` section
    /// says where to connect and listen.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
}

/// How often the taps are read: a sample waits at most this long to be sent.
const POLL: Duration = Duration::from_millis(5);
/// How often the gateway looks whether the robot's launcher still runs.
const LAUNCHER_CHECK: Duration = Duration::from_secs(1);

/// A gateway whose config has been read and checked, ready to open its session.
#[derive(Debug)]
pub struct Prepared {
    config: RobotConfig,
    zenoh: ZenohConfig,
    session_config: zenoh::Config,
}

/// Reads the robot's config and builds the gateway's Zenoh config: what fails here is the
/// config's fault (exit status 2, no restart helps).
pub fn prepare(args: &GatewayArgs) -> Result<Prepared> {
    let config = RobotConfig::load(&args.config)?;
    let zenoh = config
        .zenoh
        .clone()
        .with_context(|| format!("config file {}: no [zenoh] section", args.config.display()))?;
    let session_config = session::zenoh_config(&Endpoints::from_config(&zenoh), WhatAmI::Peer)?;
    Ok(Prepared {
        config,
        zenoh,
        session_config,
    })
}

/// Runs the gateway until SIGTERM/SIGINT or the end of the robot's launcher.
pub fn run(prepared: Prepared) -> Result<()> {
    let Prepared {
        config,
        zenoh,
        session_config,
    } = prepared;
    let robot = config.robot.clone();
    let prefix = config.prefix();
    let session = zenoh::open(session_config).wait().map_err(|e| {
        anyhow!(
            "cannot open a Zenoh session (connect {:?}, listen {:?}): {e}",
            zenoh.connect,
            zenoh.listen
        )
    })?;
    let ipc = RobotIpc::open_tool(&robot, &prefix, "gateway")?;
    let mut ros = ros2::Node::open(&session, &config)?;
    let rates = zenoh.rates;
    let every = |hz: f64| (hz > 0.0).then(|| Duration::from_secs_f64(1.0 / hz));
    let mut lanes: Vec<Box<dyn Forward>> = vec![
        Lane::<RawFrame>::open(&ipc, &session, &robot, &mut ros, every(rates.frame), None)?,
        Lane::<SensorSample>::open(&ipc, &session, &robot, &mut ros, every(rates.sample), None)?,
        Lane::<Action>::open(&ipc, &session, &robot, &mut ros, every(rates.action), None)?,
        Lane::<MotorCommand>::open(&ipc, &session, &robot, &mut ros, every(rates.motor), None)?,
        Lane::<SafetyState>::open(
            &ipc,
            &session,
            &robot,
            &mut ros,
            every(rates.safety),
            Some(|s, last| last.is_none_or(|l| (l.stopped, l.reason) != (s.stopped, s.reason))),
        )?,
        Lane::<EpisodeEvent>::open(
            &ipc,
            &session,
            &robot,
            &mut ros,
            every(rates.episode),
            Some(|e, _| Verdict::from_u32(e.verdict).is_some_and(|v| v != Verdict::Continue)),
        )?,
        Lane::<EpisodeSummary>::open(&ipc, &session, &robot, &mut ros, None, None)?,
        Lane::<LearnerState>::open(
            &ipc,
            &session,
            &robot,
            &mut ros,
            every(rates.learner_state),
            None,
        )?,
    ];
    let mut relay = crate::learning::FleetRelay::open(&session, &config, &zenoh)?;
    let mut status_tap = ipc.tap::<SetStatus>()?;
    let mut safety_tap = ipc.tap::<SafetyState>()?;
    let z = |e: zenoh::Error| anyhow!("zenoh: {e}");
    let _alive = session
        .liveliness()
        .declare_token(keys::alive(&robot))
        .wait()
        .map_err(z)?;
    let status_queries = session
        .declare_queryable(keys::status(&robot))
        .wait()
        .map_err(z)?;
    let config_queries = session
        .declare_queryable(keys::config(&robot))
        .wait()
        .map_err(z)?;
    let config_text = config.to_toml();
    let host = host_name();
    let commands = CommandHandler::start(&session, &robot, &prefix, config.learners.clone())?;
    let ros_services = match ros.as_mut() {
        Some(node) => Some(node.serve(&session, &robot, &prefix)?),
        None => None,
    };
    tracing::info!(robot, "on zenoh");

    let mut checked = Instant::now();
    let mut last_episode = 0u32;
    while requested_end().is_none() {
        let now = Instant::now();
        for lane in &mut lanes {
            lane.forward(now);
            if let Some(episode) = lane.episode() {
                last_episode = episode;
            }
        }
        if let Some(relay) = &mut relay {
            relay.forward();
        }
        while let Ok(Some(query)) = status_queries.try_recv() {
            let safety = safety_tap.poll().copied();
            let doc = status_tap.poll().map(|status| {
                let mut doc = status_json(&robot, status, safety.as_ref());
                doc["host"] = host.clone().into();
                doc["state"] = if status.held != 0 { "held" } else { "running" }.into();
                doc["episode"] = last_episode.into();
                // The launcher's age of the sensor's newest sample.
                let sensor = Role::SERVICE_SET.iter().position(|r| *r == Role::Sensor);
                doc["last_sample_age_ms"] = sensor
                    .map(|i| status.processes[i].last_sample_age_ms)
                    .filter(|ms| ms.is_finite())
                    .into();
                doc
            });
            let reply = match doc {
                Some(doc) => query
                    .reply(query.key_expr().clone(), doc.to_string())
                    .encoding(Encoding::APPLICATION_JSON)
                    .wait(),
                None => query
                    .reply_err("the launcher has published no status yet")
                    .wait(),
            };
            if let Err(e) = reply {
                tracing::warn!("cannot answer a status query: {e}");
            }
        }
        while let Ok(Some(query)) = config_queries.try_recv() {
            if let Err(e) = query
                .reply(query.key_expr().clone(), config_text.as_str())
                .encoding(Encoding::TEXT_PLAIN)
                .wait()
            {
                tracing::warn!("cannot answer a config query: {e}");
            }
        }
        if checked.elapsed() >= LAUNCHER_CHECK {
            checked = Instant::now();
            if !launcher_alive(&robot, &prefix) {
                tracing::info!(robot, "the robot's launcher has gone: the gateway ends");
                break;
            }
        }
        std::thread::sleep(POLL);
    }
    commands.stop();
    if let Some(relay) = relay {
        relay.close();
    }
    if let Some(services) = ros_services {
        services.stop();
    }
    drop(ros);
    session.close().wait().map_err(z)?;
    Ok(())
}

fn launcher_alive(robot: &str, prefix: &str) -> bool {
    phototaxis_runtime::ipc::alive_nodes(robot, prefix)
        .is_ok_and(|nodes| nodes.iter().any(|(name, _)| name.ends_with("/launcher")))
}

/// This host's name, as the status and the remote commands report it.
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// One stream on its way to Zenoh.
trait Forward {
    /// Sends what is due.
    fn forward(&mut self, now: Instant);
    /// The episode of the newest sample, on the episode stream.
    fn episode(&self) -> Option<u32> {
        None
    }
}

/// A stream's tap, its publisher, and its rate: the newest sample is sent once `every` has
/// passed since the last one sent, and a sample `always` picks is sent at once. A lane
/// that sends every sample, or must see each one to pick, holds a recording-sized buffer
/// and drains it on every poll; any other lane keeps a small buffer that the publisher
/// overwrites and is read only when a sample is due, so it costs next to nothing between.
struct Lane<T: Message> {
    tap: Tap<T>,
    publisher: Publisher<'static>,
    every: Option<Duration>,
    always: Option<fn(&T, Option<&T>) -> bool>,
    sent: Option<T>,
    sent_at: Option<Instant>,
    pending: Option<T>,
    episode: Option<u32>,
    /// The stream's ROS 2 topics, with `[zenoh.ros2]`.
    ros: Option<ros2::Publishers>,
}

impl<T: RosPayload + serde::Serialize + Episodic> Lane<T> {
    fn open(
        ipc: &RobotIpc,
        session: &zenoh::Session,
        robot: &str,
        ros: &mut Option<ros2::Node>,
        every: Option<Duration>,
        always: Option<fn(&T, Option<&T>) -> bool>,
    ) -> Result<Box<dyn Forward>> {
        let congestion = if T::STREAM == EpisodeSummary::STREAM {
            CongestionControl::Block
        } else {
            CongestionControl::Drop
        };
        let publisher = session
            .declare_publisher(keys::stream(robot, T::STREAM))
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(congestion)
            .wait()
            .map_err(|e| anyhow!("zenoh publisher for {}: {e}", T::STREAM.as_str()))?;
        let tap = if every.is_none() || always.is_some() {
            ipc.recording_tap::<T>()?
        } else {
            ipc.tap::<T>()?
        };
        Ok(Box::new(Self {
            tap,
            publisher,
            every,
            always,
            sent: None,
            sent_at: None,
            pending: None,
            episode: None,
            ros: ros
                .as_mut()
                .map(|n| n.publishers::<T>(session))
                .transpose()?,
        }))
    }

    fn send(&mut self, sample: T, now: Instant) {
        match serde_json::to_vec(&sample) {
            Ok(json) => {
                if let Err(e) = self.publisher.put(json).wait() {
                    tracing::debug!(stream = T::STREAM.as_str(), "not sent: {e}");
                }
            }
            Err(e) => tracing::warn!(stream = T::STREAM.as_str(), "cannot encode: {e}"),
        }
        if let Some(ros) = &mut self.ros {
            ros.send(&sample);
        }
        self.sent = Some(sample);
        self.sent_at = Some(now);
        self.pending = None;
    }
}

impl<T: RosPayload + serde::Serialize + Episodic> Forward for Lane<T> {
    fn forward(&mut self, now: Instant) {
        let due = |every: Option<Duration>, at: Option<Instant>| match (every, at) {
            (Some(every), Some(at)) => now.duration_since(at) >= every,
            _ => true,
        };
        let Some(always) = self.always else {
            if self.every.is_none() {
                let mut arrived = Vec::new();
                self.tap.poll_each(|s| arrived.push(*s));
                for sample in arrived {
                    self.send(sample, now);
                }
                return;
            }
            if !due(self.every, self.sent_at) {
                return;
            }
            let mut newest = None;
            self.tap.poll_each(|s| newest = Some(*s));
            if let Some(sample) = newest {
                self.send(sample, now);
            }
            return;
        };
        let mut arrived = Vec::new();
        self.tap.poll_each(|s| arrived.push(*s));
        for sample in arrived {
            self.episode = sample.episode().or(self.episode);
            if due(self.every, self.sent_at) || always(&sample, self.sent.as_ref()) {
                self.send(sample, now);
            } else {
                self.pending = Some(sample);
            }
        }
        if let Some(sample) = self.pending {
            if due(self.every, self.sent_at) {
                self.send(sample, now);
            }
        }
    }

    fn episode(&self) -> Option<u32> {
        self.episode
    }
}

/// The episode a sample belongs to, for the streams that carry one.
trait Episodic {
    fn episode(&self) -> Option<u32> {
        None
    }
}

impl Episodic for EpisodeEvent {
    fn episode(&self) -> Option<u32> {
        Some(self.episode)
    }
}

impl Episodic for RawFrame {}
impl Episodic for SensorSample {}
impl Episodic for Action {}
impl Episodic for MotorCommand {}
impl Episodic for SafetyState {}
impl Episodic for EpisodeSummary {}
impl Episodic for LearnerState {}
