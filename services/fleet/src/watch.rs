//! Looking at the robots of this machine from outside their sets: which run (the robot
//! registry every launcher joins) and the status each launcher publishes. `up`, `down` and
//! `top` look through here.

use anyhow::{Context, Result};
use phototaxis_runtime::ipc::RobotIpc;
use phototaxis_runtime::registry::{registered_robots, RegisteredRobot};
use phototaxis_runtime::tap::Tap;
use phototaxis_types::payloads::{ProcessState, SetStatus};
use phototaxis_types::Role;

/// The robot `robot` as the registry has it while its launcher is alive.
pub fn running(robot: &str) -> Result<Option<RegisteredRobot>> {
    Ok(registered_robots()
        .context("cannot read the robot registry")?
        .into_iter()
        .find(|r| r.robot == robot && r.alive))
}

/// A tool's look at one running robot's status.
#[derive(Debug)]
pub struct StatusWatch {
    // Declared before the node it was opened on, so it goes first.
    status: Tap<SetStatus>,
    ipc: RobotIpc,
}

impl StatusWatch {
    /// Opens a tool node `tool` on `robot`, whose services live under `prefix`.
    pub fn open(robot: &str, prefix: &str, tool: &str) -> Result<Self> {
        let ipc = RobotIpc::open_tool(robot, prefix, tool)
            .with_context(|| format!("cannot look at robot {robot:?}"))?;
        let status = ipc
            .tap::<SetStatus>()
            .with_context(|| format!("cannot read the status of robot {robot:?}"))?;
        Ok(Self { status, ipc })
    }

    /// The newest status published so far.
    pub fn status(&mut self) -> Option<SetStatus> {
        self.status.poll().copied()
    }

    pub fn ipc(&self) -> &RobotIpc {
        &self.ipc
    }
}

/// True once every process of the set runs and the bridge has published a frame: the
/// robot's loop goes round (a bridge that cannot reach its robot publishes none).
pub fn all_running(status: &SetStatus) -> bool {
    let bridge = Role::SERVICE_SET.iter().position(|r| *r == Role::Bridge);
    let framed = bridge.is_some_and(|i| status.processes[i].last_sample_age_ms.is_finite());
    framed
        && status
            .processes
            .iter()
            .all(|p| ProcessState::from_u32(p.state) == Some(ProcessState::Running))
}
