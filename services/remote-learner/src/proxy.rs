//! learner-proxy as a [`Service`]: the learner's slot of a robot whose learner runs on
//! another host. Towards the set it is a learner (the same ports, the same hand-over, the
//! same generations); towards the remote it speaks [`crate::link`] over Zenoh, through the
//! robot's gateway.
//!
//! Samples go out from the service loop; answers come back on a thread of the proxy's own
//! that sends them on as the learner's actions and states at once (so no wake-up of the
//! loop is on the way back). Every answer also updates a local copy of the learner (the
//! *mirror*), which is what the proxy goes on with when the remote is lost: a sample left
//! unanswered for `learner.remote_fallback_ms` makes the proxy the next generation, answering
//! locally from the newest state the remote sent (the actuator then fences whatever the old
//! generation still sends). The watchdog has stopped the robot by then (the learner left
//! samples unanswered past its deadline); the first local answer lifts the stop.
//!
//! Start: like the learner (`--resume`, `--takeover`, the checkpoint, fresh), then the remote
//! is started from that state and the proxy reports ready once it answered. A proxy that
//! takes over first asks whether a remote serves the robot at all and, if none does, ends
//! with [`exit::NO_REMOTE`] before it asks the running learner for anything.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use phototaxis_gateway::session::{self, Endpoints};
use phototaxis_learner::checkpoint;
use phototaxis_learner::handover::{Successor, TakeOver};
use phototaxis_learner::service::{stay_for_successor, LearnerArgs, LearnerPorts, LearnerService};
use phototaxis_runtime::ipc::{IpcError, RobotIpc, Wakeable};
use phototaxis_runtime::process::{fail, ServiceArgs, ServiceProcess};
use phototaxis_runtime::service::Service;
use phototaxis_runtime::wait::{LoopEnd, Next, Ticks};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::{RobotConfig, ZenohConfig};
use phototaxis_types::payloads::learner_to_all::LEARNER_HANDED_OVER;
use phototaxis_types::payloads::{
    Action, Handover, HandoverKind, LearnerState, SensorSample, StartMode,
};
use phototaxis_types::{exit, Role};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

use crate::link::{self, FromRemote, ToRemote};

/// How long a proxy that starts with the set waits for a remote learner.
pub const START_WAIT: Duration = Duration::from_secs(10);
/// How often an unanswered start is sent again (its first copy may reach nobody while the
/// session's declarations travel).
const START_AGAIN: Duration = Duration::from_millis(200);
/// Unanswered samples the proxy keeps track of.
const MAX_OUTSTANDING: usize = 256;

/// The endpoints the proxy reaches the robot's gateway at: the gateway's own listening
/// endpoints (an unspecified address as loopback), else where the gateway connects (a
/// router). It proves who it is with the gateway's Zenoh config file (the robot's
/// certificate).
pub fn endpoints(zenoh: &ZenohConfig) -> Endpoints {
    let on_this_host = |endpoint: &String| {
        endpoint
            .replace("/0.0.0.0:", "/127.0.0.1:")
            .replace("/[::]:", "/[::1]:")
    };
    let connect = if zenoh.listen.is_empty() {
        zenoh.connect.clone()
    } else {
        zenoh.listen.iter().map(on_this_host).collect()
    };
    Endpoints {
        connect,
        listen: Vec::new(),
        config_file: zenoh.config_file.clone(),
        insecure: zenoh.insecure,
    }
}

/// What the service loop and the answer thread share.
#[derive(Debug, Default)]
struct Shared {
    /// The remote answers are taken from (0: none yet).
    remote: u64,
    /// The generation answers must be of.
    generation: u64,
    /// Answers are taken (the proxy is the remote's relay, not a local learner).
    taking: bool,
    /// Samples sent and not answered yet, oldest first, with when they were sent.
    outstanding: VecDeque<(u64, Instant)>,
    /// The newest state the remote sent.
    newest: Option<LearnerState>,
    /// The first remote that started as `generation`, and the state it started from.
    started: Option<(u64, LearnerState)>,
    refused: Option<String>,
    final_state: Option<LearnerState>,
    /// A remote that sent answers not taken (left behind): it is told to end.
    stray: Option<(u64, u64)>,
    /// Answers not taken.
    dropped: u64,
    end: bool,
}

/// The Zenoh side of the proxy.
struct Link {
    session: zenoh::Session,
    publisher: zenoh::pubsub::Publisher<'static>,
    shared: Arc<Mutex<Shared>>,
    answers: Option<JoinHandle<()>>,
    robot: String,
    /// Where it reached the gateway, for messages.
    connect: Vec<String>,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("robot", &self.robot)
            .field("connect", &self.connect)
            .finish_non_exhaustive()
    }
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Link {
    fn open(config: &RobotConfig, checkpoint: PathBuf) -> Result<Self, String> {
        let zenoh = config
            .zenoh
            .as_ref()
            .ok_or("learner.placement = \"remote\" needs the robot's [zenoh] section")?;
        let endpoints = endpoints(zenoh);
        let deadline = Instant::now() + START_WAIT;
        let session = session::open_patient(&endpoints, || Instant::now() > deadline)
            .map_err(|e| format!("{e:#}"))?;
        let robot = config.robot.clone();
        let z = |e: zenoh::Error| format!("zenoh: {e}");
        // Samples may be dropped when the link is congested, never queued behind it: a late
        // sample is worth nothing to the robot, and the loop must never block on the network.
        let publisher = session
            .declare_publisher(link::to_remote(&robot))
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::RealTime)
            .express(true)
            .wait()
            .map_err(z)?;
        let subscriber = session
            .declare_subscriber(link::from_remote(&robot))
            .with(zenoh::handlers::FifoChannel::new(1024))
            .wait()
            .map_err(z)?;
        let shared = Arc::new(Mutex::new(Shared::default()));
        let (opened, ready) = std::sync::mpsc::channel();
        let answers = {
            let (robot, prefix, shared) = (robot.clone(), config.prefix(), shared.clone());
            std::thread::Builder::new()
                .name("answers".into())
                .spawn(move || take_answers(&robot, &prefix, subscriber, &shared, &checkpoint, opened))
                .map_err(|e| format!("cannot start the answer thread: {e}"))?
        };
        ready
            .recv()
            .map_err(|_| "the answer thread ended at once".to_string())??;
        Ok(Self {
            session,
            publisher,
            shared,
            answers: Some(answers),
            robot,
            connect: endpoints.connect,
        })
    }

    fn shared(&self) -> MutexGuard<'_, Shared> {
        lock(&self.shared)
    }

    fn send(&self, message: &ToRemote) {
        if let Err(e) = self.publisher.put(link::encode(message)).wait() {
            tracing::warn!("cannot send to the remote learner: {e}");
        }
    }

    /// Sends a message that must not be dropped (start, hand-over, end).
    fn send_control(&self, message: &ToRemote) {
        let sent = self
            .session
            .put(link::to_remote(&self.robot), link::encode(message))
            .congestion_control(CongestionControl::Block)
            .priority(Priority::RealTime)
            .express(true)
            .wait();
        if let Err(e) = sent {
            tracing::warn!("cannot send to the remote learner: {e}");
        }
    }

    /// Whether a remote learner serves the robot, asked until `within` is over.
    fn probe(&self, within: Duration) -> Option<String> {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            let left = deadline.saturating_duration_since(Instant::now());
            let replies = self
                .session
                .get(link::remote_probe(&self.robot))
                .timeout(left.min(Duration::from_secs(1)))
                .wait()
                .ok()?;
            if let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result() {
                    return Some(String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned());
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }

    /// Starts the remote as `generation` from `state`; the state it started from, or why not.
    fn start(
        &self,
        config: &RobotConfig,
        generation: u64,
        state: Option<LearnerState>,
        within: Duration,
    ) -> Result<LearnerState, String> {
        {
            let mut s = self.shared();
            s.remote = 0;
            s.generation = generation;
            s.taking = false;
            s.started = None;
            s.refused = None;
            s.final_state = None;
            s.outstanding.clear();
        }
        let start = ToRemote::Start {
            remote: 0,
            generation,
            config: config.to_toml(),
            state,
        };
        let deadline = Instant::now() + within;
        let mut next_send = Instant::now();
        while Instant::now() < deadline {
            if Instant::now() >= next_send {
                self.send_control(&start);
                next_send = Instant::now() + START_AGAIN;
            }
            {
                let mut s = self.shared();
                if let Some(reason) = s.refused.take() {
                    return Err(format!("the remote learner refused to start: {reason}"));
                }
                if let Some((remote, started)) = s.started {
                    s.remote = remote;
                    s.taking = true;
                    s.newest = Some(started);
                    return Ok(started);
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Err(format!(
            "no remote learner of robot {:?} started within {} ms (through {:?})",
            self.robot,
            within.as_millis(),
            self.connect
        ))
    }

    /// Stops taking answers; the remote and generation it took them from, and the newest
    /// state it had.
    fn stop_taking(&self) -> (u64, u64, Option<LearnerState>) {
        let mut s = self.shared();
        s.taking = false;
        (s.remote, s.generation, s.newest)
    }

    fn close(&mut self) {
        self.shared().end = true;
        if let Some(thread) = self.answers.take() {
            let _ = thread.join();
        }
        let _ = self.session.close().wait();
    }
}

/// The answer thread: sends the remote's answers on as the learner's, at once.
fn take_answers(
    robot: &str,
    prefix: &str,
    subscriber: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    shared: &Mutex<Shared>,
    checkpoint_path: &std::path::Path,
    opened: std::sync::mpsc::Sender<Result<(), String>>,
) {
    let ports = RobotIpc::open_helper(robot, prefix, Role::Learner, "answers").and_then(|ipc| {
        let actions = ipc.outbox::<Action>()?;
        let states = ipc.outbox::<LearnerState>()?;
        Ok::<_, IpcError>((ipc, actions, states))
    });
    let (_ipc, actions, states) = match ports {
        Ok(ports) => {
            let _ = opened.send(Ok(()));
            ports
        }
        Err(e) => {
            let _ = opened.send(Err(e.to_string()));
            return;
        }
    };
    loop {
        let received = match subscriber.recv_timeout(Duration::from_millis(20)) {
            Ok(Some(sample)) => sample,
            Ok(None) if lock(shared).end => return,
            Ok(None) => continue,
            Err(_) => return,
        };
        let message: FromRemote = match link::decode(&received.payload().to_bytes()) {
            Ok(m) => m,
            Err(e) => {
                tracing::warn!("{}: {e}", received.key_expr());
                continue;
            }
        };
        let (remote, generation) = message.origin();
        let mut s = lock(shared);
        let ours = s.taking && remote == s.remote && generation == s.generation;
        match message {
            FromRemote::Started { state, .. } if generation == s.generation => {
                match s.started {
                    None => s.started = Some((remote, state)),
                    Some((first, _)) if first != remote => s.stray = Some((remote, generation)),
                    Some(_) => {}
                }
            }
            FromRemote::Refused { reason, .. } if generation == s.generation && !s.taking => {
                s.refused = Some(reason);
            }
            FromRemote::Answer {
                action,
                state,
                publish,
                checkpoint,
                ..
            } if ours => {
                while s.outstanding.front().is_some_and(|o| o.0 <= action.seq) {
                    s.outstanding.pop_front();
                }
                // Stamped on the robot's clock: the remote's is another host's.
                let now = monotonic_ns();
                let state = LearnerState {
                    stamp_ns: now,
                    ..state
                };
                s.newest = Some(state);
                // Sent while the lock is held: once the loop has gone local, no answer of
                // the remote's is sent any more.
                let published = if publish { states.send(state) } else { Ok(()) };
                let sent = published.and_then(|()| {
                    actions.send(Action {
                        stamp_ns: now,
                        ..action
                    })
                });
                drop(s);
                if let Err(e) = sent {
                    tracing::error!("cannot send the remote learner's answer: {e}");
                }
                if checkpoint {
                    if let Err(e) = checkpoint::save(checkpoint_path, robot, &state) {
                        tracing::warn!("cannot write the checkpoint: {e}");
                    }
                }
            }
            FromRemote::Final { state, .. } if ours => {
                s.final_state = Some(state);
                s.newest = Some(state);
            }
            FromRemote::Answer { .. } | FromRemote::Final { .. } => {
                s.dropped += 1;
                if remote != 0 {
                    s.stray = Some((remote, generation));
                }
            }
            _ => {}
        }
    }
}

/// Where the proxy is in its life.
#[derive(Debug)]
enum Phase {
    /// A successor waiting for its predecessor's state.
    Waiting(Successor),
    /// The remote answers.
    Remote,
    /// The remote was asked for its final state, at `since`.
    HandingOver { since: Instant },
    /// The proxy answers itself (the remote was lost).
    Local,
    /// It handed over and ends.
    Retired,
}

/// The learner slot of a robot whose learner is remote.
#[derive(Debug)]
pub struct ProxyService {
    config: RobotConfig,
    mirror: LearnerService,
    link: Link,
    phase: Phase,
    successor: Option<u64>,
    /// The newest sample sent to the remote.
    last_sample: Option<SensorSample>,
    fallback: Option<Duration>,
    tick: Duration,
    /// When a stray remote was last told to end.
    stray_told: Option<Instant>,
}

impl ProxyService {
    fn generation(&self) -> u64 {
        self.mirror.generation()
    }

    /// The state to start from, as the learner would: the state it resumes, else the
    /// checkpoint, else none (fresh).
    fn initial_state(
        mirror: &mut LearnerService,
        process: &mut ServiceProcess,
        resumed: Option<LearnerState>,
    ) -> Option<LearnerState> {
        if let Some(state) = resumed {
            mirror.restore(&state);
            process.set_start_mode(StartMode::Resumed);
            return Some(state);
        }
        if mirror.from_checkpoint() {
            process.set_start_mode(StartMode::Checkpoint);
            return Some(mirror.state(monotonic_ns()));
        }
        None
    }

    fn forward(&mut self, sample: &SensorSample) {
        {
            let mut s = self.link.shared();
            if s.outstanding.len() < MAX_OUTSTANDING {
                s.outstanding.push_back((sample.seq, Instant::now()));
            }
        }
        self.link.send(&ToRemote::Sample {
            remote: self.link.shared().remote,
            generation: self.generation(),
            sample: *sample,
        });
        self.last_sample = Some(*sample);
    }

    /// Goes on locally as the next generation, from the newest state the remote sent.
    fn fall_back(
        &mut self,
        process: &mut ServiceProcess,
        ports: &LearnerPorts,
        why: &str,
    ) -> Result<(), String> {
        if !self.mirror.one_lane() {
            return Err(format!(
                "{why}; with {} runs in flight (run.in_flight) the learner cannot go on locally",
                self.config.run.lanes()
            ));
        }
        let (remote, old, newest) = self.link.stop_taking();
        if let Some(state) = newest {
            self.mirror.restore(&state);
        }
        let generation = old + 1;
        self.mirror.set_generation(generation);
        process.set_generation(generation);
        self.link.shared().generation = generation;
        let state = self.mirror.state(monotonic_ns());
        ports.states.send(state).map_err(|e| e.to_string())?;
        process.set_start_mode(StartMode::Fallback);
        process.report_ready();
        self.phase = Phase::Local;
        self.link.send_control(&ToRemote::End {
            remote,
            generation: old,
        });
        tracing::warn!(
            generation,
            last_answered = state.last_answered_seq,
            "{why}: generation {generation} goes on locally from the remote's newest state"
        );
        // The newest sample, if the remote left it unanswered, is answered now.
        let waiting = self
            .last_sample
            .filter(|s| s.seq > state.last_answered_seq || state.decisions == 0);
        if let Some(sample) = waiting {
            self.mirror.send(ports, &sample)?;
        }
        Ok(())
    }

    /// In the remote phase: gives the remote up when a sample waited too long for its answer,
    /// and tells a remote left behind to end.
    fn watch_remote(&mut self, process: &mut ServiceProcess, ports: &LearnerPorts) -> Result<(), String> {
        let (oldest, stray) = {
            let mut s = self.link.shared();
            (s.outstanding.front().map(|o| o.1), s.stray.take())
        };
        if let Some((remote, generation)) = stray {
            if self.stray_told.is_none_or(|t| t.elapsed() > Duration::from_secs(1)) {
                tracing::warn!(remote, generation, "a remote learner not in use answers: told to end");
                self.link.send_control(&ToRemote::End { remote, generation });
                self.stray_told = Some(Instant::now());
            }
        }
        if !matches!(self.phase, Phase::Remote) {
            return Ok(());
        }
        if let (Some(after), Some(since)) = (self.fallback, oldest) {
            let waited = since.elapsed();
            if waited >= after {
                let why = format!(
                    "the remote learner left a sample unanswered for {} ms (learner.remote_fallback_ms = {})",
                    waited.as_millis(),
                    after.as_millis()
                );
                return self.fall_back(process, ports, &why);
            }
        }
        Ok(())
    }

    /// A waiting successor whose wait is over: starts the remote from the state it was
    /// handed (or the checkpoint, or fresh), becomes active, and has the remote answer what
    /// its predecessor had not.
    fn take_over(
        &mut self,
        process: &mut ServiceProcess,
        ports: &LearnerPorts,
        received: &[Handover],
    ) -> Result<(), String> {
        let Phase::Waiting(successor) = &self.phase else {
            return Ok(());
        };
        let now = monotonic_ns();
        let Some(outcome) = successor.outcome(received, now) else {
            return Ok(());
        };
        let mode = match outcome {
            TakeOver::HandedOver(h) => {
                self.mirror.restore(&h.state);
                StartMode::HandedOver
            }
            TakeOver::TimedOut if self.mirror.from_checkpoint() => StartMode::Checkpoint,
            TakeOver::TimedOut => StartMode::Fresh,
        };
        let Phase::Waiting(successor) = std::mem::replace(&mut self.phase, Phase::Remote) else {
            unreachable!("waiting, as matched above");
        };
        let handed = self.mirror.state(now);
        let within = Duration::from_millis(self.config.learner.handover_timeout_ms);
        let started = self
            .link
            .start(&self.config, self.generation(), Some(handed), within);
        let mode = match started {
            Ok(_) => {
                tracing::info!(generation = self.generation(), mode = mode.as_str(), "the remote learner took over");
                mode
            }
            Err(e) => {
                tracing::error!("{e}: the learner goes on locally");
                self.phase = Phase::Local;
                StartMode::Fallback
            }
        };
        let active = self
            .mirror
            .handover(HandoverKind::Active, handed, self.generation());
        ports.handover_out.send(active).map_err(|e| e.to_string())?;
        process.set_start_mode(mode);
        process.report_ready();
        for sample in successor.unanswered(&handed) {
            match self.phase {
                Phase::Local => self.mirror.send(ports, &sample)?,
                _ => self.forward(&sample),
            }
        }
        Ok(())
    }

    /// Hands over to the successor that asked, once everything received is answered.
    fn hand_over(&mut self, ports: &LearnerPorts, to: u64) -> Result<bool, String> {
        let state = match self.phase {
            Phase::Local => self.mirror.hand_over(monotonic_ns()),
            Phase::Remote => {
                let (remote, generation) = (self.link.shared().remote, self.generation());
                self.link.send_control(&ToRemote::HandOver { remote, generation });
                self.phase = Phase::HandingOver {
                    since: Instant::now(),
                };
                return Ok(false);
            }
            Phase::HandingOver { since, .. } => {
                let final_state = self.link.shared().final_state;
                let bound = Duration::from_millis(self.config.learner.handover_timeout_ms / 2);
                let state = match final_state {
                    Some(state) => state,
                    None if since.elapsed() > bound => {
                        let (_, _, newest) = self.link.stop_taking();
                        tracing::warn!(
                            "no final state from the remote learner within {} ms: handing over its newest",
                            bound.as_millis()
                        );
                        newest.unwrap_or_else(|| self.mirror.state(monotonic_ns()))
                    }
                    None => return Ok(false),
                };
                self.link.stop_taking();
                self.mirror.restore(&state);
                let mut state = self.mirror.hand_over(monotonic_ns());
                state.flags |= LEARNER_HANDED_OVER;
                state
            }
            Phase::Waiting(_) | Phase::Retired => return Ok(false),
        };
        self.phase = Phase::Retired;
        self.mirror.save_checkpoint(&state);
        let last = self.mirror.handover(HandoverKind::Final, state, to);
        ports.handover_out.send(last).map_err(|e| e.to_string())?;
        tracing::info!(to, last_answered = state.last_answered_seq, "handed over");
        Ok(true)
    }
}

impl Service for ProxyService {
    const ROLE: Role = Role::Learner;
    const ABOUT: &'static str =
        "phototaxis learner-proxy: the learner's slot of a robot whose learner runs on another host";
    type Args = LearnerArgs;
    type Ports = LearnerPorts;

    fn open(ipc: &RobotIpc) -> Result<LearnerPorts, IpcError> {
        LearnerService::open(ipc)
    }

    fn inboxes(ports: &LearnerPorts) -> Vec<&dyn Wakeable> {
        LearnerService::inboxes(ports)
    }

    fn new(
        process: &mut ServiceProcess,
        args: &ServiceArgs,
        extra: &LearnerArgs,
        ports: &LearnerPorts,
    ) -> Self {
        let config = process.config.clone();
        let generation = extra.generation.unwrap_or(config.learner.generation);
        process.set_generation(generation);
        let mirror = LearnerService::from_config(&config, generation).with_checkpoints_in(&args.run_dir());
        if !mirror.one_lane() && extra.takeover {
            fail(
                Role::Learner,
                exit::BAD_CONFIG,
                "a learner with several runs in flight (run.in_flight) cannot take over",
            );
        }
        let link = Link::open(&config, checkpoint::path(&args.run_dir()))
            .unwrap_or_else(|e| fail(Role::Learner, exit::BAD_CONFIG, e));
        let fallback_ms = config.learner.remote_fallback_ms;
        let fallback = (fallback_ms > 0).then(|| Duration::from_millis(fallback_ms));
        let tick = Duration::from_millis((fallback_ms / 10).clamp(2, 20));
        let mut proxy = Self {
            config: config.clone(),
            mirror,
            link,
            phase: Phase::Remote,
            successor: None,
            last_sample: None,
            fallback,
            tick,
            stray_told: None,
        };
        let no_remote = |within: Duration, link: &Link| -> ! {
            fail(
                Role::Learner,
                exit::NO_REMOTE,
                format!(
                    "no remote learner serves robot {:?} (asked through {:?} for {} ms): start \
                     `phototaxis learner serve --robot {} --zenoh ENDPOINT` on the learner's host",
                    config.robot,
                    link.connect,
                    within.as_millis(),
                    config.robot
                ),
            )
        };
        if extra.takeover {
            let within = Duration::from_millis(config.learner.handover_timeout_ms).max(Duration::from_secs(2));
            match proxy.link.probe(within) {
                Some(remote) => tracing::info!(%remote, "a remote learner serves the robot"),
                None => no_remote(within, &proxy.link),
            }
            let timeout_ms = config.learner.handover_timeout_ms;
            let successor = Successor::new(generation, monotonic_ns(), timeout_ms);
            let request = proxy
                .mirror
                .handover(HandoverKind::Request, proxy.mirror.state(0), generation);
            proxy.phase = Phase::Waiting(successor);
            process.ipc(ports.handover_out.send(request));
            return proxy;
        }
        let resumed_state = process.resume_state::<LearnerState>(args);
        let resumed = resumed_state.is_some();
        let state = Self::initial_state(&mut proxy.mirror, process, resumed_state);
        // A respawned proxy that cannot reach the remote goes on locally (the robot should
        // drive on); a set that starts with a remote learner and finds none fails, so that an
        // experiment meant to run remote never runs local unnoticed.
        let within = match (resumed, fallback) {
            (true, Some(after)) => after,
            _ => START_WAIT,
        };
        match proxy.link.start(&config, generation, state, within) {
            Ok(_) => tracing::info!(generation, "the remote learner answers"),
            Err(e) if resumed && fallback.is_some() => {
                tracing::error!("{e}: the learner goes on locally");
                proxy.phase = Phase::Local;
                process.set_start_mode(StartMode::Fallback);
            }
            Err(e) if e.starts_with("no remote") => no_remote(within, &proxy.link),
            Err(e) => fail(Role::Learner, exit::BAD_CONFIG, e),
        }
        proxy
    }

    fn ticks(&self) -> Ticks {
        Ticks::Every(self.tick)
    }

    fn ready_at_start(&self) -> bool {
        !matches!(self.phase, Phase::Waiting(_))
    }

    fn on_wake(&mut self, process: &mut ServiceProcess, ports: &LearnerPorts, _: bool) -> Next {
        match self.wake(process, ports) {
            Ok(next) => next,
            Err(e) => Next::End(LoopEnd::Failed(e)),
        }
    }

    fn finish(&mut self, _: &ServiceProcess, ports: &LearnerPorts, _: &LoopEnd) {
        match self.phase {
            Phase::Retired => stay_for_successor(ports, self.generation()),
            Phase::Remote | Phase::HandingOver { .. } => {
                let (remote, generation, newest) = self.link.stop_taking();
                self.link.send_control(&ToRemote::End { remote, generation });
                if let Some(state) = newest {
                    let _ = ports.states.send(state);
                    self.mirror.save_checkpoint(&state);
                }
            }
            Phase::Local => {
                let state = self.mirror.state(monotonic_ns());
                let _ = ports.states.send(state);
                self.mirror.save_checkpoint(&state);
            }
            Phase::Waiting(_) => {}
        }
        let dropped = self.link.shared().dropped;
        if dropped > 0 {
            tracing::warn!(dropped, "answers of a remote learner not in use were dropped");
        }
        self.link.close();
    }
}

impl ProxyService {
    fn wake(&mut self, process: &mut ServiceProcess, ports: &LearnerPorts) -> Result<Next, String> {
        let stop = ports.control.stop_requested().map_err(|e| e.to_string())?;
        let mut received = Vec::new();
        let generation = self.generation();
        ports
            .handovers
            .drain(|h| {
                if HandoverKind::from_u32(h.kind) == Some(HandoverKind::Request)
                    && h.to_generation > generation
                {
                    self.successor = Some(h.to_generation);
                }
                received.push(*h);
            })
            .map_err(|e| e.to_string())?;
        self.take_over(process, ports, &received)?;
        let mut samples = Vec::new();
        ports
            .samples
            .drain(|sample| match &mut self.phase {
                Phase::Waiting(successor) => successor.hold(sample),
                Phase::Remote | Phase::Local => samples.push(*sample),
                Phase::HandingOver { .. } | Phase::Retired => {}
            })
            .map_err(|e| e.to_string())?;
        for sample in &samples {
            match self.phase {
                Phase::Remote => self.forward(sample),
                Phase::Local => self.mirror.send(ports, sample)?,
                _ => {}
            }
        }
        self.watch_remote(process, ports)?;
        if let Some(to) = self.successor {
            if self.hand_over(ports, to)? {
                return Ok(Next::End(LoopEnd::Finished));
            }
        }
        Ok(if stop {
            Next::End(LoopEnd::Finished)
        } else {
            Next::Wait
        })
    }
}
