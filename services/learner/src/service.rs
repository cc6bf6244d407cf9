//! learner-service as a [`Service`]: samples in, actions out; publishes its state (weights,
//! counters) before every action, writes checkpoints, and hands over to a successor without
//! losing a step. Waits as `ipc.wait` says; allocates nothing per sample. The first sample of
//! the set's next run (`run.runs`) starts it afresh, with that run's seed. With several runs
//! in flight (`run.in_flight`) it keeps one learner per lane (run `i` in lane `i %
//! in_flight`); it then writes no checkpoint and cannot be resumed or take over: one state
//! cannot hold them all.
//!
//! With `[learner.share]` it learns with its fleet ([`crate::fleet`]): it publishes its
//! weights every round on the fleet's stream and merges its peers' before it answers the
//! sample that ends the round; a lockstep round holds that sample (and only that lane) until
//! the peers' weights have come or their wait is over.
//!
//! Start: from `--resume` (its predecessor's last published state, after a crash), from the
//! running learner's hand-over (`--takeover`, see [`crate::handover`]), else from the run's
//! checkpoint if there is one, else fresh. A checkpoint that cannot be read is moved aside,
//! never overwritten.

use std::path::{Path, PathBuf};
use std::time::Duration;

use phototaxis_runtime::ipc::{Inbox, IpcError, Outbox, RobotIpc, Wakeable};
use phototaxis_runtime::process::{fail, ServiceArgs, ServiceProcess};
use phototaxis_runtime::service::Service;
use phototaxis_runtime::wait::{LoopEnd, Next, Ticks};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::{RobotConfig, SeedStream};
use phototaxis_types::payloads::learner_to_actuator::ACTION_EXPLORED;
use phototaxis_types::payloads::learner_to_all::LEARNER_HANDED_OVER;
use phototaxis_types::payloads::{
    Action, ControlCommand, Handover, HandoverKind, LearnerState, SensorSample, StartMode,
};
use phototaxis_types::{exit, Role};

mod fleet_link;

use crate::checkpoint;
use crate::fleet::Gate;
use crate::handover::{Successor, TakeOver};
use crate::Learner;
use fleet_link::FleetLink;

/// How long a learner that handed over keeps its ports after its successor is active.
const RETIRE_GRACE: Duration = Duration::from_millis(50);

/// Called by a learner that handed over, before it ends: stays until the successor says it
/// is active (it has read the final state) and a little longer, so that whoever watches the
/// hand-over can read it too: samples of a publisher that is gone cannot be received any
/// more.
pub fn stay_for_successor(ports: &LearnerPorts, generation: u64) {
    let deadline = std::time::Instant::now() + Duration::from_secs(2);
    let mut confirmed = false;
    while !confirmed && std::time::Instant::now() < deadline {
        let _ = ports.handovers.drain(|h| {
            confirmed |= h.kind == HandoverKind::Active as u32 && h.from_generation > generation;
        });
        std::thread::sleep(Duration::from_millis(1));
    }
    std::thread::sleep(RETIRE_GRACE);
}

/// The fresh learner of `generation` for `run` of `config`'s set. Generation 1 draws
/// exactly what the in-process path draws; successors draw anew. A learner in another
/// language starts each run from its state (`phototaxis learner fresh`).
pub fn fresh_learner(config: &RobotConfig, generation: u64, run: u32) -> Learner {
    let seed = config.run.seed_for_run(SeedStream::Learner, run)
        ^ generation.saturating_sub(1).wrapping_mul(0x9E37_79B9);
    Learner::for_run(&config.learner, seed, run)
        .with_frame_stride(config.run.lanes() as u64)
        .with_goal_reading(config.watchdog.goal_reading)
}

/// The learner's own options.
#[derive(Debug, Clone, clap::Args)]
pub struct LearnerArgs {
    /// Learner generation (default: the config's `learner.generation`).
    #[arg(long)]
    pub generation: Option<u64>,
    /// Take over from the running learner (hand-over of its complete state).
    #[arg(long)]
    pub takeover: bool,
}

/// What the learner receives and sends.
#[derive(Debug)]
pub struct LearnerPorts {
    pub samples: Inbox<SensorSample>,
    pub control: Inbox<ControlCommand>,
    pub handovers: Inbox<Handover>,
    pub handover_out: Outbox<Handover>,
    pub actions: Outbox<Action>,
    pub states: Outbox<LearnerState>,
}

/// Where the learner is in its life.
#[derive(Debug)]
enum Phase {
    Active,
    /// A successor waiting for its predecessor's state.
    Waiting(Successor),
    /// It handed over and ends.
    Retired,
}

/// What the learner sends for one sample.
#[derive(Debug, Clone, Copy)]
pub struct Answer {
    /// Its state, sent before the action it contains, so a learner killed between the two
    /// is resumed with the decision it was about to send.
    pub state: Option<LearnerState>,
    pub action: Action,
    /// A state to write to the checkpoint.
    pub checkpoint: Option<LearnerState>,
}

/// The learner of one set: a [`Learner`] per lane, its generation and its hand-over.
#[derive(Debug)]
pub struct LearnerService {
    config: RobotConfig,
    generation: u64,
    learners: Vec<Learner>,
    /// Per lane: samples answered in its current run.
    answered: Vec<u64>,
    phase: Phase,
    checkpoint_path: PathBuf,
    /// The generation of a successor that asked for the hand-over.
    successor: Option<u64>,
    /// Fleet learning, when `[learner.share]` turns it on.
    fleet: Option<FleetLink>,
}

impl LearnerService {
    /// Fresh learners of `generation` for `config`'s run.
    pub fn from_config(config: &RobotConfig, generation: u64) -> Self {
        let lanes = config.run.lanes();
        let mut service = Self {
            config: config.clone(),
            generation,
            learners: Vec::new(),
            answered: vec![0; lanes],
            phase: Phase::Active,
            checkpoint_path: PathBuf::new(),
            successor: None,
            fleet: None,
        };
        service.learners = (0..lanes as u32).map(|run| service.fresh(run)).collect();
        service
    }

    /// Checkpoints go to (and come from) the run folder `run_dir`.
    pub fn with_checkpoints_in(mut self, run_dir: &Path) -> Self {
        self.checkpoint_path = checkpoint::path(run_dir);
        self
    }

    /// One run in flight: its state is one [`LearnerState`] (it can resume and hand over).
    pub fn one_lane(&self) -> bool {
        self.learners.len() == 1
    }

    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Answers as `generation` from now on (a learner that goes on in another's place).
    pub fn set_generation(&mut self, generation: u64) {
        self.generation = generation;
    }

    /// A fresh learner for `run`.
    fn fresh(&self, run: u32) -> Learner {
        fresh_learner(&self.config, self.generation, run)
    }

    /// Continues from `state` (one lane).
    pub fn restore(&mut self, state: &LearnerState) {
        self.learners[0].restore(state);
    }

    /// Continues from a hand-over's state and the traces beside it (one lane).
    pub fn restore_handed_over(&mut self, handover: &Handover) {
        self.learners[0].restore(&handover.state);
        self.learners[0].restore_traces(&handover.traces);
    }

    /// The first lane's learner.
    pub fn learner(&self) -> &Learner {
        &self.learners[0]
    }

    /// The state of the first lane's learner at `now_ns`.
    pub fn state(&self, now_ns: u64) -> LearnerState {
        self.learners[0].state(self.generation, now_ns)
    }

    /// Continues from the run's checkpoint, when there is a readable one; one that cannot be
    /// read is moved aside.
    pub fn from_checkpoint(&mut self) -> bool {
        if !self.one_lane() {
            return false;
        }
        match checkpoint::load_with_traces(&self.checkpoint_path, &self.config.robot) {
            Ok(Some((state, traces))) => {
                self.learners[0].restore(&state);
                self.learners[0].restore_traces(&traces);
                true
            }
            Ok(None) => false,
            Err(e) => {
                match checkpoint::set_aside(&self.checkpoint_path, "unreadable") {
                    Ok(aside) => tracing::error!("{e}; kept aside as {}", aside.display()),
                    Err(move_error) => tracing::error!("{e}; cannot move it aside: {move_error}"),
                }
                false
            }
        }
    }

    /// What to send for `sample` at `now_ns`; `None` for a sample of an earlier run or one
    /// the learner does not answer.
    pub fn answer(&mut self, sample: &SensorSample, now_ns: u64) -> Option<Answer> {
        let lane = self.config.run.lane_of(sample.run);
        if sample.run < self.learners[lane].run() {
            return None; // left over from an earlier run of the set
        }
        if sample.run > self.learners[lane].run() {
            self.learners[lane] = self.fresh(sample.run);
            self.answered[lane] = 0;
            tracing::debug!(run = sample.run, "new run: fresh weights");
        }
        let one_lane = self.one_lane();
        let learner = &mut self.learners[lane];
        let decision = learner.on_sample(sample)?;
        self.answered[lane] += 1;
        let answered = self.answered[lane];
        let learning = &self.config.learner;
        let state = (answered.is_multiple_of(learning.state_every_steps)
            || !sample.follows_action())
        .then(|| learner.state(self.generation, now_ns));
        let checkpoint = (one_lane && answered.is_multiple_of(learning.checkpoint_every_steps))
            .then(|| learner.state(self.generation, now_ns));
        Some(Answer {
            state,
            action: Action {
                seq: sample.seq,
                stamp_ns: now_ns,
                sample_stamp_ns: sample.stamp_ns,
                generation: self.generation,
                action: decision.action,
                flags: if decision.explored {
                    ACTION_EXPLORED
                } else {
                    0
                },
            },
            checkpoint,
        })
    }

    /// The final state it hands over (everything received is answered); it then retires.
    pub fn hand_over(&mut self, now_ns: u64) -> LearnerState {
        let mut state = self.state(now_ns);
        state.flags |= LEARNER_HANDED_OVER;
        self.phase = Phase::Retired;
        state
    }

    /// Writes `state` (the first lane's) to the checkpoint, with that learner's traces.
    pub fn save_checkpoint(&self, state: &LearnerState) {
        let traces = self.learners[0].traces();
        let saved =
            checkpoint::save_with_traces(&self.checkpoint_path, &self.config.robot, state, &traces);
        if let Err(e) = saved {
            tracing::warn!("cannot write the checkpoint: {e}");
        }
    }

    /// A hand-over message of this generation to generation `to`, with the first lane's
    /// traces beside `state` (its own state: the final one, or the one it took over).
    pub fn handover(&self, kind: HandoverKind, state: LearnerState, to: u64) -> Handover {
        Handover {
            stamp_ns: monotonic_ns(),
            from_generation: self.generation,
            to_generation: to,
            kind: kind as u32,
            reserved: 0,
            state,
            traces: self.learners[0].traces(),
        }
    }

    /// Answers `sample` on `ports`: its state when due, the action, the checkpoint when due.
    pub fn send(&mut self, ports: &LearnerPorts, sample: &SensorSample) -> Result<(), String> {
        if self.fleet.is_some() && self.fleet_gate(sample) == Gate::Hold {
            return Ok(());
        }
        let Some(answer) = self.answer(sample, monotonic_ns()) else {
            return Ok(());
        };
        self.fleet_answered(sample);
        if let Some(state) = answer.state {
            ports.states.send(state).map_err(|e| e.to_string())?;
        }
        ports
            .actions
            .send(answer.action)
            .map_err(|e| e.to_string())?;
        if let Some(state) = answer.checkpoint {
            self.save_checkpoint(&state);
        }
        Ok(())
    }

    /// A waiting successor whose wait is over becomes active: it reports ready and answers
    /// what its predecessor had not.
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
        let requested_ns = successor.requested_ns;
        let mode = match outcome {
            TakeOver::HandedOver(h) => {
                self.restore_handed_over(&h);
                tracing::info!(
                    from = h.from_generation,
                    handover_us = h.stamp_ns.saturating_sub(requested_ns) / 1000,
                    "took over"
                );
                StartMode::HandedOver
            }
            TakeOver::TimedOut => {
                let mode = if self.from_checkpoint() {
                    StartMode::Checkpoint
                } else {
                    StartMode::Fresh
                };
                tracing::warn!(
                    "no hand-over within {} ms: started {}",
                    self.config.learner.handover_timeout_ms,
                    mode.as_str()
                );
                mode
            }
        };
        let Phase::Waiting(successor) = std::mem::replace(&mut self.phase, Phase::Active) else {
            unreachable!("waiting, as matched above");
        };
        let taken = self.state(now);
        let active = self.handover(HandoverKind::Active, taken, self.generation);
        ports.handover_out.send(active).map_err(|e| e.to_string())?;
        process.set_start_mode(mode);
        process.report_ready();
        for sample in successor.unanswered(&taken) {
            self.send(ports, &sample)?;
        }
        Ok(())
    }
}

impl Service for LearnerService {
    const ROLE: Role = Role::Learner;
    const ABOUT: &'static str = "phototaxis learner-service: the paper's NLMS Adaline";
    type Args = LearnerArgs;
    type Ports = LearnerPorts;

    fn open(ipc: &RobotIpc) -> Result<LearnerPorts, IpcError> {
        Ok(LearnerPorts {
            samples: ipc.inbox()?,
            control: ipc.inbox()?,
            handovers: ipc.inbox()?,
            handover_out: ipc.outbox()?,
            actions: ipc.outbox()?,
            states: ipc.outbox()?,
        })
    }

    fn inboxes(ports: &LearnerPorts) -> Vec<&dyn Wakeable> {
        vec![&ports.samples, &ports.control, &ports.handovers]
    }

    fn new(
        process: &mut ServiceProcess,
        args: &ServiceArgs,
        extra: &LearnerArgs,
        ports: &LearnerPorts,
    ) -> Self {
        let generation = extra
            .generation
            .unwrap_or(process.config.learner.generation);
        process.set_generation(generation);
        let mut learner =
            Self::from_config(&process.config, generation).with_checkpoints_in(&args.run_dir());
        learner.fleet = FleetLink::open(&process.config);
        let resumed = process.resume_state::<LearnerState>(args);
        if !learner.one_lane() && extra.takeover {
            fail(
                Role::Learner,
                exit::BAD_CONFIG,
                "a learner with several runs in flight (run.in_flight) cannot take over",
            );
        }
        if let Some(state) = resumed {
            learner.restore(&state);
            process.set_start_mode(StartMode::Resumed);
        } else if extra.takeover {
            let timeout_ms = process.config.learner.handover_timeout_ms;
            let successor = Successor::new(generation, monotonic_ns(), timeout_ms);
            // Samples from now on reach this process too; only then may the running learner
            // stop answering.
            let request = learner.handover(HandoverKind::Request, learner.state(0), generation);
            learner.phase = Phase::Waiting(successor);
            process.ipc(ports.handover_out.send(request));
        } else if learner.from_checkpoint() {
            process.set_start_mode(StartMode::Checkpoint);
            tracing::warn!(path = %learner.checkpoint_path.display(), "started from the checkpoint");
        }
        learner
    }

    fn ticks(&self) -> Ticks {
        match self.phase {
            Phase::Waiting(_) => {
                let timeout_ms = self.config.learner.handover_timeout_ms;
                Ticks::Every(Duration::from_millis((timeout_ms / 4).clamp(5, 100)))
            }
            // A held round looks for its peers' weights (they wake no one).
            _ if self.fleet_waits() => Ticks::Every(Duration::from_millis(1)),
            _ => Ticks::Never,
        }
    }

    fn ready_at_start(&self) -> bool {
        !matches!(self.phase, Phase::Waiting(_))
    }

    fn on_wake(&mut self, process: &mut ServiceProcess, ports: &LearnerPorts, _: bool) -> Next {
        let stop = match ports.control.stop_requested() {
            Ok(stop) => stop,
            Err(e) => return Next::End(LoopEnd::Failed(e.to_string())),
        };
        let mut received = Vec::new();
        let drained = ports.handovers.drain(|h| {
            if HandoverKind::from_u32(h.kind) == Some(HandoverKind::Request)
                && h.to_generation > self.generation
            {
                self.successor = Some(h.to_generation);
            }
            received.push(*h);
        });
        if let Err(e) = drained {
            return Next::End(LoopEnd::Failed(e.to_string()));
        }
        if let Err(e) = self.take_over(process, ports, &received) {
            return Next::End(LoopEnd::Failed(e));
        }
        if let Err(e) = self.fleet_rounds(ports) {
            return Next::End(LoopEnd::Failed(e));
        }
        let mut result = Ok(());
        let drained = ports.samples.drain(|sample| match &mut self.phase {
            Phase::Waiting(successor) => successor.hold(sample),
            Phase::Active if result.is_ok() => result = self.send(ports, sample),
            _ => {}
        });
        if let Err(e) = drained {
            return Next::End(LoopEnd::Failed(e.to_string()));
        }
        if let Err(e) = result.and_then(|_| self.fleet_rounds(ports)) {
            return Next::End(LoopEnd::Failed(e));
        }
        // Everything received is answered: hand over and end.
        if let (Some(to), Phase::Active) = (self.successor, &self.phase) {
            let state = self.hand_over(monotonic_ns());
            self.save_checkpoint(&state);
            let last = self.handover(HandoverKind::Final, state, to);
            if let Err(e) = ports.handover_out.send(last) {
                return Next::End(LoopEnd::Failed(e.to_string()));
            }
            tracing::info!(to, last_answered = state.last_answered_seq, "handed over");
            return Next::End(LoopEnd::Finished);
        }
        if stop {
            Next::End(LoopEnd::Finished)
        } else {
            Next::Wait
        }
    }

    fn finish(&mut self, _: &ServiceProcess, ports: &LearnerPorts, _: &LoopEnd) {
        // Handed over, the successor goes on with the runs: the fleet must keep waiting
        // for this robot's rounds, so no word that its runs are over.
        let retired = matches!(self.phase, Phase::Retired);
        self.leave_fleet(!retired);
        if retired {
            stay_for_successor(ports, self.generation);
            return;
        }
        for learner in &self.learners {
            let state = learner.state(self.generation, monotonic_ns());
            let _ = ports.states.send(state);
            if self.one_lane() {
                self.save_checkpoint(&state);
            }
        }
    }
}
