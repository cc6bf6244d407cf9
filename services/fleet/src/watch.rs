//! Looking at the robots of this machine from outside their sets: which run (the robot
//! registry every launcher joins), the status each launcher publishes, and the loop as the
//! streams show it. `up`, `down`, `top` and the fleet bench look through here.

use anyhow::{Context, Result};
use phototaxis_runtime::ipc::RobotIpc;
use phototaxis_runtime::registry::{registered_robots, RegisteredRobot};
use phototaxis_runtime::tap::Tap;
use std::collections::VecDeque;

use phototaxis_types::payloads::bridge_to_sensor::FRAME_IDLE;
use phototaxis_types::payloads::{MotorCommand, ProcessState, SensorSample, SetStatus};
use phototaxis_types::Role;

/// Each robot of `names` as the registry has it while its launcher is alive (`None`: not
/// running); the registry is read once for all of them.
pub fn running(names: &[String]) -> Result<Vec<(String, Option<RegisteredRobot>)>> {
    let registered = registered_robots().context("cannot read the robot registry")?;
    Ok(names
        .iter()
        .map(|name| {
            let alive = registered.iter().find(|r| &r.robot == name && r.alive);
            (name.clone(), alive.cloned())
        })
        .collect())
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

/// Samples whose frame stamps are kept for the motor commands that answer them.
const FRAMES_KEPT: usize = 4096;

/// A running robot's loop as its streams show it: every sample and every motor command,
/// read through taps that hold a thousand samples between reads and wake no process.
#[derive(Debug)]
pub struct LoopTap {
    samples: Tap<SensorSample>,
    motors: Tap<MotorCommand>,
    /// (sample stamp, its frame's stamp) of recent samples.
    frames: VecDeque<(u64, u64)>,
}

/// What a [`LoopTap::drain`] took in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Drained {
    pub samples: u64,
    /// Samples of frames that followed no action: the set's answer came too late for its
    /// period, or a safe stop held the motors.
    pub idle: u64,
    pub newest_sample_ns: Option<u64>,
}

impl LoopTap {
    /// Taps the streams of the robot `ipc` looks at.
    pub fn open(ipc: &RobotIpc) -> Result<Self> {
        let what = || format!("cannot read the streams of robot {:?}", ipc.robot());
        Ok(Self {
            samples: ipc.recording_tap().with_context(what)?,
            motors: ipc.recording_tap().with_context(what)?,
            frames: VecDeque::new(),
        })
    }

    /// Takes in what came since the last call (call it more often than the taps fill: a
    /// thousand samples); hands `on_loop` each motor command's stamp and the time from its
    /// frame to it (frame published → motor command published, ns).
    pub fn drain(&mut self, mut on_loop: impl FnMut(u64, u64)) -> Drained {
        let mut drained = Drained::default();
        let frames = &mut self.frames;
        self.samples.poll_each(|s| {
            if frames.len() == FRAMES_KEPT {
                frames.pop_front();
            }
            frames.push_back((s.stamp_ns, s.frame_stamp_ns));
            drained.samples += 1;
            if s.flags & FRAME_IDLE != 0 {
                drained.idle += 1;
            }
            drained.newest_sample_ns = Some(s.stamp_ns);
        });
        let frames = &self.frames;
        self.motors.poll_each(|m| {
            // A stop no action asked for answers no frame.
            if m.action_stamp_ns == 0 {
                return;
            }
            if let Some((_, frame_ns)) = frames.iter().rev().find(|(s, _)| *s == m.sample_stamp_ns)
            {
                on_loop(m.stamp_ns, m.stamp_ns.saturating_sub(*frame_ns));
            }
        });
        drained
    }
}
