//! sensor-service as a [`Service`]: raw frames in, validated and calibrated samples out (with
//! the configured fault injection), one [`SensorPipeline`] per lane (`run.in_flight`), each
//! with its own stuck-channel history. Blocks on the frame stream's wake-ups; allocates
//! nothing per frame.

use phototaxis_runtime::ipc::{Inbox, IpcError, Outbox, RobotIpc, Wakeable};
use phototaxis_runtime::process::{ServiceArgs, ServiceProcess};
use phototaxis_runtime::service::{next_after, NoArgs, Service};
use phototaxis_runtime::wait::{LoopEnd, Next};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::{Clock, RobotConfig};
use phototaxis_types::payloads::{ControlCommand, RawFrame, SensorSample};
use phototaxis_types::Role;

use crate::SensorPipeline;

/// What the sensor receives and sends.
#[derive(Debug)]
pub struct SensorPorts {
    pub frames: Inbox<RawFrame>,
    pub control: Inbox<ControlCommand>,
    pub samples: Outbox<SensorSample>,
}

/// The sensor of one set: a pipeline per lane.
#[derive(Debug)]
pub struct SensorService {
    config: RobotConfig,
    pipelines: Vec<SensorPipeline>,
}

impl SensorService {
    /// Fresh pipelines for `config`: frames are stale after `sensor.stale_ms` in real time,
    /// never in lockstep.
    pub fn from_config(config: &RobotConfig) -> Self {
        let stale_ms = match config.run.clock {
            Clock::Realtime => config.sensor.stale_ms,
            Clock::Lockstep => 0,
        };
        Self {
            config: config.clone(),
            pipelines: (0..config.run.lanes())
                .map(|_| SensorPipeline::new(config.sensor.clone(), stale_ms))
                .collect(),
        }
    }

    /// The sample for `frame`, from its lane's pipeline; `now_ns` is its arrival.
    pub fn on_frame(&mut self, frame: &RawFrame, now_ns: u64) -> SensorSample {
        self.pipelines[self.config.run.lane_of(frame.run)].process(frame, now_ns)
    }

    /// Frames flagged invalid and stale, over every lane.
    pub fn flagged(&self) -> (u64, u64) {
        let invalid = self.pipelines.iter().map(|p| p.invalid_frames).sum();
        let stale = self.pipelines.iter().map(|p| p.stale_frames).sum();
        (invalid, stale)
    }
}

impl Service for SensorService {
    const ROLE: Role = Role::Sensor;
    const ABOUT: &'static str =
        "phototaxis sensor-service: validates, calibrates and fault-injects raw frames";
    type Args = NoArgs;
    type Ports = SensorPorts;

    fn open(ipc: &RobotIpc) -> Result<SensorPorts, IpcError> {
        Ok(SensorPorts {
            frames: ipc.inbox()?,
            control: ipc.inbox()?,
            samples: ipc.outbox()?,
        })
    }

    fn inboxes(ports: &SensorPorts) -> Vec<&dyn Wakeable> {
        vec![&ports.frames, &ports.control]
    }

    fn new(process: &mut ServiceProcess, _: &ServiceArgs, _: &NoArgs, _: &SensorPorts) -> Self {
        Self::from_config(&process.config)
    }

    fn on_wake(&mut self, _: &mut ServiceProcess, ports: &SensorPorts, _ticked: bool) -> Next {
        // Frames first: the learner and the watchdog wait for them, the stop can wait.
        let mut sent = Ok(());
        let drained = ports.frames.drain(|frame| {
            if sent.is_ok() {
                sent = ports.samples.send(self.on_frame(frame, monotonic_ns()));
            }
        });
        let error = drained.err().or(sent.err());
        match ports.control.stop_requested() {
            Ok(stop) => next_after(error, stop),
            Err(e) => next_after(error.or(Some(e)), false),
        }
    }

    fn finish(&mut self, _: &ServiceProcess, _: &SensorPorts, _: &LoopEnd) {
        let (invalid, stale) = self.flagged();
        if invalid > 0 || stale > 0 {
            tracing::warn!(invalid, stale, "frames flagged");
        }
    }
}
