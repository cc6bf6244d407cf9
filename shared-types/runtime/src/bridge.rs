//! What every bridge (the simulated robot and the real one) does the same way around its
//! robot: take the set's answer to the current frame (the motor command and the watchdog's
//! verdict), follow the watchdog's safe stop and the launcher's start and stop, decide what
//! the next step is, and log every drive and stop to the motor log.
//!
//! Per step nothing is allocated.

use crate::ipc::Outbox;
use crate::ipc::{Inbox, IpcError, Lazy, Wakeable};
use crate::measure::LoopTimer;
use crate::motor_log::{MotorEvent, MotorLog};
use crate::process::{exit_after, fail, ServiceArgs, ServiceProcess};
use crate::wait::LoopEnd;
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::names::Role;
use phototaxis_types::payloads::watchdog_to_all::EPISODE_RUN_COMPLETE;
use phototaxis_types::payloads::{
    ControlCommand, ControlKind, EpisodeEvent, MotorCommand, RawFrame, SafetyReason, SafetyState,
    Verdict,
};

/// A started bridge process: its ports and its motor log.
#[derive(Debug)]
pub struct BridgeProcess {
    pub process: ServiceProcess,
    pub frames: Outbox<RawFrame>,
    pub inboxes: BridgeInboxes,
    pub log: MotorLog,
}

impl BridgeProcess {
    /// Starts the process as the robot's bridge; exits with the matching status when its
    /// config, ports or motor log cannot be had.
    pub fn start(args: &ServiceArgs) -> Self {
        let process = ServiceProcess::start(Role::Bridge, args);
        let frames = process.ipc(process.ipc.outbox::<RawFrame>());
        let inboxes = BridgeInboxes::open(&process);
        let log = MotorLog::open(&args.run_dir()).unwrap_or_else(|e| {
            fail(
                Role::Bridge,
                phototaxis_types::exit::RUNTIME_FAILURE,
                format!("cannot open the motor log: {e}"),
            )
        });
        Self {
            process,
            frames,
            inboxes,
            log,
        }
    }
}

/// Whatever ended the bridge's loop: the motors are recorded stopped, the loop's timings
/// written, the launcher told, and the process exits as `end` says.
pub fn wind_up(
    process: &ServiceProcess,
    log: &mut MotorLog,
    timer: &LoopTimer,
    args: &ServiceArgs,
    seq: u64,
    end: LoopEnd,
) -> ! {
    stop_and_report(process, log, timer, args, seq);
    exit_after(Role::Bridge, end)
}

/// [`wind_up`] for a bridge that cannot go on however often it is restarted (e.g. a
/// recording played to its end): it exits with [`phototaxis_types::exit::BAD_CONFIG`].
pub fn wind_up_for_good(
    process: &ServiceProcess,
    log: &mut MotorLog,
    timer: &LoopTimer,
    args: &ServiceArgs,
    seq: u64,
    message: String,
) -> ! {
    stop_and_report(process, log, timer, args, seq);
    fail(Role::Bridge, phototaxis_types::exit::BAD_CONFIG, message)
}

fn stop_and_report(
    process: &ServiceProcess,
    log: &mut MotorLog,
    timer: &LoopTimer,
    args: &ServiceArgs,
    seq: u64,
) {
    log.record(MotorEvent::Stop, monotonic_ns(), seq, None);
    if let Err(e) = timer.write(&args.run_dir()) {
        tracing::warn!("cannot write latency.csv: {e}");
    }
    process.report_stopping();
}

/// Where a bridge is in its set's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Ports open, waiting for the launcher's start.
    WaitingForStart,
    Running,
    /// Run complete or stopped by the launcher: motors stopped, no more frames.
    Stopped,
}

/// What the launcher and the watchdog said since the last wake-up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Wake {
    /// The launcher's start (again, when a process was respawned).
    pub start: bool,
    /// The launcher's stop: the bridge ends.
    pub stop: bool,
    /// The watchdog's safe stop began with this wake-up: the motors must stop now.
    pub safe_stop_began: bool,
}

/// Where the set's answer to the current frame leads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Answer {
    /// The lane's last run is complete: no more frames for it.
    Complete,
    /// The robot carries out a step, then the next frame follows.
    Step(Step),
}

/// What the set's answer to the current frame asks the robot to do next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Step {
    /// The run is complete and the set has another: its first frame, robot placed.
    NextRun(u32),
    /// The episode ended: place the robot at the start, then the frame of `next_episode`.
    Place(EpisodeEvent),
    /// Drive the command, then the next frame.
    Drive(EpisodeEvent, MotorCommand),
    /// The command says stop: motors stopped, the next frame follows no action.
    Halt(EpisodeEvent, MotorCommand),
    /// Nothing to drive (a stop, an expired command, a safe stop, no command, or in real
    /// time no verdict in time): the next frame follows no action.
    Idle(Option<EpisodeEvent>),
}

/// The bridge's inboxes.
#[derive(Debug)]
pub struct BridgeInboxes {
    motors: Inbox<MotorCommand>,
    /// The watchdog's verdict is one hop from the sensor, the command two: it is nearly
    /// always here when the command wakes the bridge, which then wakes once per step. It
    /// wakes the bridge itself only while the command is held without it.
    verdicts: Lazy<EpisodeEvent>,
    safety: Inbox<SafetyState>,
    control: Inbox<ControlCommand>,
}

impl BridgeInboxes {
    /// Opens them, or exits with the IPC failure status.
    pub fn open(process: &ServiceProcess) -> Self {
        Self {
            motors: process.ipc(process.ipc.inbox()),
            verdicts: Lazy::new(process.ipc(process.ipc.inbox())),
            safety: process.ipc(process.ipc.inbox()),
            control: process.ipc(process.ipc.inbox()),
        }
    }

    /// True when the launcher asked the bridge to stop (for a bridge busy with its robot;
    /// other control commands are dropped, as a stopping bridge needs none).
    pub fn stop_requested(&self) -> bool {
        self.control.stop_requested().unwrap_or(true)
    }

    /// The inboxes to wait on.
    pub fn wakeables(&self) -> [&dyn Wakeable; 4] {
        [&self.motors, &self.verdicts, &self.safety, &self.control]
    }

    /// Takes everything that arrived into `held`, keeping a motor command or verdict only
    /// when it answers one of the frames last published (`current`, one per run in flight,
    /// `held[i]` for `current[i]`), and times the command's hops. The safety state goes to
    /// every lane.
    pub fn drain(
        &self,
        held: &mut [Held],
        current: &[Option<RawFrame>],
        timer: &mut LoopTimer,
    ) -> Result<Wake, IpcError> {
        let mut wake = Wake::default();
        self.control
            .drain(|c| match ControlKind::from_u32(c.kind) {
                Some(ControlKind::Start) => wake.start = true,
                Some(ControlKind::Stop) => wake.stop = true,
                // The watchdog's: the bridge follows the safe stop it publishes.
                Some(ControlKind::Hold | ControlKind::Release) => {}
                None => tracing::warn!(kind = c.kind, "unknown control command ignored"),
            })?;
        let was_safe_stop = held.iter().any(|h| h.safe_stop);
        self.safety.drain(|s| {
            for h in held.iter_mut() {
                h.safe_stop = s.stopped != 0;
                h.operator_hold = s.held != 0;
                h.stop_reason = SafetyReason::from_u32(s.reason);
            }
        })?;
        wake.safe_stop_began = held.iter().any(|h| h.safe_stop) && !was_safe_stop;
        let lane_of = |seq: u64| current.iter().position(|f| f.is_some_and(|f| f.seq == seq));
        self.motors.drain(|m| {
            if let Some(lane) = lane_of(m.seq) {
                held[lane].motor = Some(*m);
                let stamp = current[lane].map_or(0, |f| f.stamp_ns);
                timer.command_taken(stamp, m, monotonic_ns());
            }
        })?;
        self.verdicts.drain(|v| {
            if let Some(lane) = lane_of(v.seq) {
                held[lane].verdict = Some(*v);
            }
        })?;
        self.verdicts.set_wanted(
            held.iter()
                .any(|h| h.motor.is_some() && h.verdict.is_none()),
        );
        Ok(wake)
    }
}

/// What the bridge holds from its inboxes: the answer to the current frame and the safety
/// state.
#[derive(Debug, Clone, Copy)]
pub struct Held {
    motor: Option<MotorCommand>,
    verdict: Option<EpisodeEvent>,
    safe_stop: bool,
    operator_hold: bool,
    stop_reason: SafetyReason,
}

impl Default for Held {
    fn default() -> Self {
        Self {
            motor: None,
            verdict: None,
            safe_stop: false,
            operator_hold: false,
            stop_reason: SafetyReason::Clear,
        }
    }
}

impl Held {
    pub fn safe_stop(&self) -> bool {
        self.safe_stop
    }

    /// The operator's stop holds the robot (until the operator's resume).
    pub fn operator_hold(&self) -> bool {
        self.operator_hold
    }

    /// Both halves of the answer to the current frame are here (lockstep's condition).
    pub fn answered(&self) -> bool {
        self.motor.is_some() && self.verdict.is_some()
    }

    /// The command for the current frame, if it may be driven now: not past its deadline
    /// and not under a safe stop (the bridge's dead-man).
    pub fn drivable(&self, now_ns: u64) -> Option<MotorCommand> {
        self.motor
            .filter(|m| !self.safe_stop && now_ns <= m.deadline_ns)
    }

    /// What comes next for the answer held (call once it is complete, or on a real-time
    /// tick), in a set of `runs` runs that go through it in `lanes` lanes (a lane's next
    /// run is `lanes` on from its last). The answer is used up.
    pub fn next_step(&mut self, now_ns: u64, runs: u32, lanes: u32) -> Answer {
        let drivable = self.drivable(now_ns);
        let (verdict, _) = (self.verdict.take(), self.motor.take());
        let Some(v) = verdict else {
            return Answer::Step(Step::Idle(None));
        };
        if v.flags & EPISODE_RUN_COMPLETE != 0 {
            return if v.run + lanes < runs {
                Answer::Step(Step::NextRun(v.run + lanes))
            } else {
                Answer::Complete
            };
        }
        if Verdict::from_u32(v.verdict).is_some_and(Verdict::places_robot) {
            return Answer::Step(Step::Place(v));
        }
        Answer::Step(match drivable {
            Some(m) if m.is_stop() => Step::Halt(v, m),
            Some(m) => Step::Drive(v, m),
            None => Step::Idle(Some(v)),
        })
    }

    /// Logs the start of a safe stop (the motors stop now) and says why.
    pub fn log_safe_stop(&self, log: &mut MotorLog, seq: u64) {
        log.record(MotorEvent::Stop, monotonic_ns(), seq, self.motor.as_ref());
        if self.stop_reason == SafetyReason::NotRunning {
            tracing::info!(seq, "the watchdog ended: motors stopped");
        } else {
            tracing::warn!(seq, reason = ?self.stop_reason, "safe stop: motors stopped");
        }
    }
}

/// The motor log's record of a step the bridge carries out.
pub fn log_step(log: &mut MotorLog, step: &Step, now_ns: u64) {
    match step {
        Step::Drive(_, m) => log.record(MotorEvent::Drive, now_ns, m.seq, Some(m)),
        Step::Halt(_, m) => log.record(MotorEvent::Stop, now_ns, m.seq, Some(m)),
        Step::NextRun(_) | Step::Place(_) | Step::Idle(_) => {}
    }
}

/// The motor log's record of the end of the last run: motors stopped after step `seq`.
pub fn log_complete(log: &mut MotorLog, now_ns: u64, seq: u64) {
    log.record(MotorEvent::Stop, now_ns, seq, None);
}
