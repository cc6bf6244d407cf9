//! actuator-service: actions in, motor commands out. Obeys only the highest learner
//! generation, stops on the watchdog's safe stop and when no fresh action arrives in time.
//! Waits as `ipc.wait` says (with a timer for the no-action check); allocates nothing per
//! action.

use std::time::Duration;

use clap::Parser;
use phototaxis_actuator::Actuator;
use phototaxis_runtime::process::{
    exit_after, wait_loop, LoopEnd, Next, ServiceArgs, ServiceProcess, Ticks,
};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::Clock;
use phototaxis_types::payloads::actuator_to_bridge::MOTOR_SAFE_STOP;
use phototaxis_types::payloads::{Action, ControlCommand, MotorCommand, SafetyReason, SafetyState};
use phototaxis_types::Role;

#[derive(Debug, Parser)]
#[command(
    about = "phototaxis actuator-service: maps actions to motor commands, fenced and stoppable"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() {
    let cli = Cli::parse();
    let process = ServiceProcess::start(Role::Actuator, &cli.service);
    let actions = process.ipc(process.ipc.inbox::<Action>());
    let safety = process.ipc(process.ipc.inbox::<SafetyState>());
    let control = process.ipc(process.ipc.inbox::<ControlCommand>());
    let motors = process.ipc(process.ipc.outbox::<MotorCommand>());
    let config = &process.config;
    let mut actuator = Actuator::new(&config.actuator, config.command_validity_ms())
        .with_lanes(config.run.lanes());
    let timeout_ms = match config.run.clock {
        Clock::Realtime => config.action_timeout_ms(),
        Clock::Lockstep => config.watchdog.lockstep_stale_ms,
    };
    let timeout_ns = timeout_ms * 1_000_000;
    let check_every = Duration::from_millis((timeout_ms / 4).max(1));
    let mut last_action: Option<(u64, u64)> = None; // (seq, arrival)
    let mut stopped_for_no_action = false;
    process.report_ready();

    let end = wait_loop(
        &[&actions, &safety, &control],
        Ticks::Every(check_every),
        process.wait_settings(),
        |_| {
            let stop = match control.stop_requested() {
                Ok(stop) => stop,
                Err(e) => return Next::End(LoopEnd::Failed(e.to_string())),
            };
            let mut result = Ok(());
            let was_stopped = actuator.safe_stop();
            let mut reason = SafetyReason::Clear;
            let drained = safety.drain(|s| {
                actuator.set_safe_stop(s.stopped != 0);
                reason = SafetyReason::from_u32(s.reason);
            });
            if let Err(e) = drained {
                return Next::End(LoopEnd::Failed(e.to_string()));
            }
            let now = monotonic_ns();
            if actuator.safe_stop() && !was_stopped {
                if reason == SafetyReason::NotRunning {
                    tracing::info!("watchdog ended: motors stopped");
                } else {
                    tracing::warn!(?reason, "safe stop: motors stopped");
                }
                let seq = last_action.map_or(0, |(seq, _)| seq);
                result = motors.send(actuator.stop(seq, now, MOTOR_SAFE_STOP));
            }
            let drained = actions.drain(|action| {
                if result.is_err() {
                    return;
                }
                if let Some(command) = actuator.on_action(action, monotonic_ns()) {
                    last_action = Some((action.seq, now));
                    stopped_for_no_action = false;
                    result = motors.send(command);
                }
            });
            if let (Ok(()), Some((seq, arrived))) = (&result, last_action) {
                if !stopped_for_no_action && now.saturating_sub(arrived) > timeout_ns {
                    tracing::warn!(seq, "no fresh action in {timeout_ms} ms: motors stopped");
                    stopped_for_no_action = true;
                    result = motors.send(actuator.no_action_stop(seq, now));
                }
            }
            match (drained, result, stop) {
                (Err(e), _, _) | (_, Err(e), _) => Next::End(LoopEnd::Failed(e.to_string())),
                (_, _, true) => Next::End(LoopEnd::Finished),
                _ => Next::Wait,
            }
        },
    );
    let seq = last_action.map_or(0, |(seq, _)| seq);
    let _ = motors.send(actuator.stop(seq, monotonic_ns(), 0));
    let counters = actuator.counters;
    let path = cli.service.run_dir().join("actuator-counters.toml");
    if let Err(e) = phototaxis_runtime::resume::write(&path, &counters) {
        tracing::warn!("cannot write {}: {e}", path.display());
    }
    process.report_stopping();
    exit_after(Role::Actuator, end)
}
