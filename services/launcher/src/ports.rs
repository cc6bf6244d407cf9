//! The launcher's iceoryx2 ports: the reports it waits on, the commands it sends, and a tap
//! on every process's output (for the status, resume files and hand-over figures).

use std::path::{Path, PathBuf};

use anyhow::Result;
use phototaxis_runtime::ipc::{Inbox, Outbox, RobotIpc};
use phototaxis_runtime::resume;
use phototaxis_runtime::tap::Tap;
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::payloads::{
    Action, AdminReply, AdminRequest, ControlCommand, ControlKind, EpisodeEvent, EpisodeSummary,
    Handover, LearnerState, Lifecycle, MotorCommand, RawFrame, SensorSample, SetStatus,
};
use phototaxis_types::Role;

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
    // Dropped last: the ports above belong to it.
    pub(crate) ipc: RobotIpc,
}

impl LauncherPorts {
    pub(crate) fn open(robot_ipc: RobotIpc) -> Result<Self> {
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
            ipc: robot_ipc,
        })
    }

    pub(crate) fn poll_taps(&mut self) {
        self.frames.poll();
        self.samples.poll();
        self.actions.poll();
        self.motors.poll();
        self.verdicts.poll();
        self.learner_states.poll();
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
