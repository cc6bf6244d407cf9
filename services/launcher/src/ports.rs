//! The launcher's iceoryx2 ports: the reports it waits on, the commands it sends, and a tap
//! on every process's output (for the status, resume files, hand-over figures and the
//! [`Flow`] that tells a hung process).

use std::path::{Path, PathBuf};

use anyhow::Result;
use phototaxis_runtime::ipc::{Inbox, Outbox, RobotIpc};
use phototaxis_runtime::resume;
use phototaxis_runtime::tap::Tap;
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::payloads::{
    Action, AdminReply, AdminRequest, ControlCommand, ControlKind, EpisodeEvent, EpisodeSummary,
    Handover, LearnerState, Lifecycle, MotorCommand, RawFrame, SafetyState, SensorSample,
    SetStatus,
};
use phototaxis_types::Role;

use crate::hang::Flow;

/// What the launcher waits on: the processes' reports and the episode summaries.
pub(crate) struct Reports {
    pub(crate) lifecycle: Inbox<Lifecycle>,
    pub(crate) summaries: Inbox<EpisodeSummary>,
    pub(crate) admin: Inbox<AdminRequest>,
}

impl Reports {
    pub(crate) fn open(ipc: &RobotIpc) -> Result<Self> {
        Ok(Self {
            lifecycle: ipc.inbox()?,
            summaries: ipc.inbox()?,
            admin: ipc.inbox()?,
        })
    }
}

/// The launcher's other ports: commands out and taps on every process's output.
pub(crate) struct LauncherPorts {
    pub(crate) control: Outbox<ControlCommand>,
    pub(crate) status: Outbox<SetStatus>,
    pub(crate) admin_reply: Outbox<AdminReply>,
    pub(crate) handovers: Tap<Handover>,
    pub(crate) frames: Tap<RawFrame>,
    pub(crate) samples: Tap<SensorSample>,
    pub(crate) actions: Tap<Action>,
    pub(crate) motors: Tap<MotorCommand>,
    pub(crate) verdicts: Tap<EpisodeEvent>,
    pub(crate) learner_states: Tap<LearnerState>,
    /// The watchdog's safety states: what carried out an operator's stop or resume.
    pub(crate) safety: Tap<SafetyState>,
    /// Who owes whom an answer, from what the taps saw.
    pub(crate) flow: Flow,
    // Dropped last: the ports above belong to it.
    pub(crate) ipc: RobotIpc,
}

impl LauncherPorts {
    pub(crate) fn open(robot_ipc: RobotIpc, learner_generation: u64) -> Result<Self> {
        Ok(Self {
            control: robot_ipc.outbox()?,
            status: robot_ipc.outbox()?,
            admin_reply: robot_ipc.outbox()?,
            handovers: robot_ipc.tap()?,
            frames: robot_ipc.tap()?,
            samples: robot_ipc.tap()?,
            actions: robot_ipc.tap()?,
            motors: robot_ipc.tap()?,
            verdicts: robot_ipc.tap()?,
            learner_states: robot_ipc.tap()?,
            safety: robot_ipc.tap()?,
            flow: Flow::new(learner_generation),
            ipc: robot_ipc,
        })
    }

    pub(crate) fn poll_taps(&mut self) {
        let flow = &mut self.flow;
        self.frames.poll_each(|f| flow.frame(f.seq));
        self.samples.poll_each(|s| flow.sample(s.seq));
        self.actions.poll_each(|a| flow.action(a.seq, a.generation));
        self.motors.poll_each(|m| flow.motor(m.seq));
        self.verdicts.poll_each(|v| flow.verdict(v.seq));
        self.learner_states.poll();
        self.safety.poll();
    }

    /// Stamp of the newest sample `role` published.
    pub(crate) fn last_output_ns(&self, role: Role) -> Option<u64> {
        match role {
            Role::Bridge => self.frames.latest().map(|s| s.stamp_ns),
            Role::Sensor => self.samples.latest().map(|s| s.stamp_ns),
            Role::Learner => self.actions.latest().map(|s| s.stamp_ns),
            Role::Actuator => self.motors.latest().map(|s| s.stamp_ns),
            Role::Watchdog => self.verdicts.latest().map(|s| s.stamp_ns),
            Role::Launcher => None,
        }
    }

    pub(crate) fn send_control(&self, kind: ControlKind) {
        let command = ControlCommand {
            seq: kind as u64,
            stamp_ns: monotonic_ns(),
            argument: 0,
            kind: kind as u32,
            reserved: 0,
        };
        if let Err(e) = self.control.send(command) {
            tracing::warn!("cannot send {kind:?}: {e}");
        }
    }

    /// Writes the state a respawned `role` continues from; `None` when there is none.
    pub(crate) fn write_resume(&self, run_dir: &Path, role: Role) -> Option<PathBuf> {
        let path = resume::path(run_dir, role);
        let written = match role {
            Role::Bridge => self.frames.latest().map(|s| resume::write(&path, s)),
            Role::Learner => self
                .learner_states
                .latest()
                .map(|s| resume::write(&path, s)),
            Role::Watchdog => self.verdicts.latest().map(|s| resume::write(&path, s)),
            _ => None,
        };
        match written {
            Some(Ok(())) => Some(path),
            Some(Err(e)) => {
                tracing::warn!(%role, "cannot write {}: {e}; it starts fresh", path.display());
                None
            }
            None => None,
        }
    }
}
