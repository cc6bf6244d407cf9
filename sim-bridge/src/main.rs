//! sim-bridge: the simulated robot as the bridge process. Publishes raw frames and executes
//! motor commands, under the same service names as a hardware bridge.
//!
//! Lockstep: frame n+1 is produced once the motor command and the watchdog's verdict for
//! frame n are both here. Real time: one frame per period; a command that is missing, for
//! another frame or past its deadline is not driven (the bridge's own dead-man).
//! Per step nothing is allocated.

use std::time::Duration;

use clap::Parser;
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::{Clock, SeedStream};
use phototaxis_types::payloads::watchdog_to_all::EPISODE_RUN_COMPLETE;
use phototaxis_types::payloads::{
    ControlCommand, ControlKind, EpisodeEvent, MotorCommand, RawFrame, SafetyState,
};
use phototaxis_types::process::{
    exit_after, wait_loop, LoopEnd, Next, ServiceArgs, ServiceProcess,
};
use phototaxis_types::Role;
use sim_bridge::SimStepper;

#[derive(Debug, Parser)]
#[command(about = "phototaxis sim-bridge: the simulated light-seeking robot")]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    WaitingForStart,
    Running,
    /// Run complete or stopped by the launcher: motors stopped, no more frames.
    Stopped,
}

fn main() {
    let cli = Cli::parse();
    let process = ServiceProcess::start(Role::Bridge, &cli.service);
    let frames = process.ipc(process.ipc.outbox::<RawFrame>());
    let motors = process.ipc(process.ipc.inbox::<MotorCommand>());
    let verdicts = process.ipc(process.ipc.inbox::<EpisodeEvent>());
    let safety = process.ipc(process.ipc.inbox::<SafetyState>());
    let control = process.ipc(process.ipc.inbox::<ControlCommand>());
    let config = &process.config;
    let clock = config.run.clock;
    let mut stepper = SimStepper::new(config.world.clone(), config.run.seed_for(SeedStream::World));
    let mut phase = Phase::WaitingForStart;
    let mut motor: Option<MotorCommand> = None;
    let mut verdict: Option<EpisodeEvent> = None;
    let mut safe_stop = false;
    let mut idle_periods: u64 = 0;
    process.report_ready();

    let tick = match clock {
        Clock::Realtime => Some(Duration::from_millis(config.run.period_ms)),
        Clock::Lockstep => None,
    };
    let listeners = [
        motors.listener(),
        verdicts.listener(),
        safety.listener(),
        control.listener(),
    ];
    let end = wait_loop(&listeners, tick, |ticked| {
        let mut start = false;
        let mut stop = false;
        let drained = control.drain(|c| match ControlKind::from_u32(c.kind) {
            Some(ControlKind::Start) => start = true,
            Some(ControlKind::Stop) => stop = true,
            None => tracing::warn!(kind = c.kind, "unknown control command ignored"),
        });
        let drained = drained
            .and_then(|_| safety.drain(|s| safe_stop = s.stopped != 0))
            .and_then(|_| {
                let current = stepper.seq();
                motors.drain(|m| {
                    if m.seq == current {
                        motor = Some(*m);
                    }
                })
            })
            .and_then(|_| {
                let current = stepper.seq();
                verdicts.drain(|v| {
                    if v.seq == current {
                        verdict = Some(*v);
                    }
                })
            });
        if let Err(e) = drained {
            return Next::End(LoopEnd::Failed(e.to_string()));
        }
        if stop && phase != Phase::Stopped {
            phase = Phase::Stopped;
            tracing::info!(seq = stepper.seq(), "stop requested: motors stopped");
            return Next::End(LoopEnd::Finished);
        }
        let now = monotonic_ns();
        let frame = match phase {
            Phase::WaitingForStart if start => {
                phase = Phase::Running;
                Some(stepper.first_frame(now))
            }
            Phase::Running => {
                let ready = match clock {
                    Clock::Lockstep => verdict.is_some() && motor.is_some(),
                    Clock::Realtime => ticked,
                };
                if !ready {
                    None
                } else if verdict.is_some_and(|v| v.flags & EPISODE_RUN_COMPLETE != 0) {
                    phase = Phase::Stopped;
                    tracing::info!(seq = stepper.seq(), "run complete: motors stopped");
                    None
                } else {
                    let drivable = motor.filter(|m| {
                        !safe_stop && (clock == Clock::Lockstep || now <= m.deadline_ns)
                    });
                    let frame = match verdict {
                        Some(v) => stepper.next_frame(&v, drivable.as_ref(), now),
                        None => {
                            idle_periods += 1;
                            stepper.idle_frame(now)
                        }
                    };
                    motor = None;
                    verdict = None;
                    Some(frame)
                }
            }
            _ => None,
        };
        match frame.map(|f| frames.send(f)) {
            Some(Err(e)) => Next::End(LoopEnd::Failed(e.to_string())),
            _ => Next::Wait,
        }
    });
    // Whatever ended the loop, the motors are stopped before the process goes.
    tracing::info!(
        seq = stepper.seq(),
        idle_periods,
        "bridge ending: motors stopped"
    );
    process.report_stopping();
    exit_after(Role::Bridge, end)
}
