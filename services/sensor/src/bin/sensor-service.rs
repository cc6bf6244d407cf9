//! sensor-service: raw frames in, validated and calibrated samples out (with the configured
//! fault injection). Blocks on the frame stream's wake-ups; allocates nothing per frame. With
//! several runs in flight (`run.in_flight`) each lane has its own stuck-channel history.

use clap::Parser;
use phototaxis_runtime::process::{
    exit_after, wait_loop, LoopEnd, Next, ServiceArgs, ServiceProcess, Ticks,
};
use phototaxis_sensor::SensorPipeline;
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::Clock;
use phototaxis_types::payloads::{ControlCommand, RawFrame, SensorSample};
use phototaxis_types::Role;

#[derive(Debug, Parser)]
#[command(about = "phototaxis sensor-service: validates, calibrates and fault-injects raw frames")]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() {
    let cli = Cli::parse();
    let process = ServiceProcess::start(Role::Sensor, &cli.service);
    let frames = process.ipc(process.ipc.inbox::<RawFrame>());
    let control = process.ipc(process.ipc.inbox::<ControlCommand>());
    let samples = process.ipc(process.ipc.outbox::<SensorSample>());
    let stale_ms = match process.config.run.clock {
        Clock::Realtime => process.config.sensor.stale_ms,
        Clock::Lockstep => 0,
    };
    let lanes = process.config.run.lanes();
    let mut pipelines: Vec<SensorPipeline> = (0..lanes)
        .map(|_| SensorPipeline::new(process.config.sensor.clone(), stale_ms))
        .collect();
    process.report_ready();

    let end = wait_loop(
        &[&frames, &control],
        Ticks::Never,
        process.wait_settings(),
        |_| {
            // Frames first: the learner and the watchdog wait for them, the stop can wait.
            let mut result = Ok(());
            let drained = frames.drain(|frame| {
                if result.is_ok() {
                    let pipeline = &mut pipelines[process.config.run.lane_of(frame.run)];
                    result = samples.send(pipeline.process(frame, monotonic_ns()));
                }
            });
            match (drained, result, control.stop_requested()) {
                (Err(e), _, _) | (_, Err(e), _) | (_, _, Err(e)) => {
                    Next::End(LoopEnd::Failed(e.to_string()))
                }
                (_, _, Ok(true)) => Next::End(LoopEnd::Finished),
                _ => Next::Wait,
            }
        },
    );
    let invalid: u64 = pipelines.iter().map(|p| p.invalid_frames).sum();
    let stale: u64 = pipelines.iter().map(|p| p.stale_frames).sum();
    if invalid > 0 || stale > 0 {
        tracing::warn!(invalid, stale, "frames flagged");
    }
    process.report_stopping();
    exit_after(Role::Sensor, end)
}
