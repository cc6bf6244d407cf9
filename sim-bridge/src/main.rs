//! sim-bridge: the simulated robot as the bridge process. Publishes raw frames and executes
//! motor commands, under the same service names as a hardware bridge.
//!
//! Lockstep: frame n+1 is produced once the motor command and the watchdog's verdict for
//! frame n are both here; when the verdict completes a run and the set has more
//! (`run.runs`), frame n+1 starts the next run in a fresh world. Frame n is published again
//! when it goes unanswered for `run.lockstep_resend_ms` (a sample lost while a process was
//! respawned). Real time: one frame per period, on time (the loop polls up to each tick).
//! In both, a command past its own deadline, for another frame, or under a safe stop is
//! never driven (the bridge's dead-man), and every drive and stop goes to the motor log.
//! The bridge times every hop of the loop (`latency.csv`). A respawned bridge resumes from
//! the last frame its predecessor published. Per step nothing is allocated.

use std::time::Duration;

use clap::Parser;
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::{Clock, SeedStream};
use phototaxis_types::ipc::Wakeable;
use phototaxis_types::measure::LoopTimer;
use phototaxis_types::motor_log::{MotorEvent, MotorLog};
use phototaxis_types::payloads::watchdog_to_all::EPISODE_RUN_COMPLETE;
use phototaxis_types::payloads::{
    ControlCommand, ControlKind, EpisodeEvent, MotorCommand, RawFrame, SafetyReason, SafetyState,
    Verdict,
};
use phototaxis_types::process::{
    exit_after, fail, wait_loop, LoopEnd, Next, ServiceArgs, ServiceProcess, Ticks,
};
use phototaxis_types::{exit, Role};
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
    let mut log = MotorLog::open(&cli.service.run_dir()).unwrap_or_else(|e| {
        fail(
            Role::Bridge,
            exit::RUNTIME_FAILURE,
            format!("cannot open the motor log: {e}"),
        )
    });
    let resumed = process.resume_state::<RawFrame>(&cli.service);
    // A respawned bridge draws other noise than the one it replaces.
    let seed = resumed.map_or(config.run.seed_for(SeedStream::World), |f| {
        config.run.seed_for_run(SeedStream::World, f.run) ^ f.seq.rotate_left(17)
    });
    let mut stepper = SimStepper::new(config.world.clone(), seed);
    let mut phase = Phase::WaitingForStart;
    let mut current: Option<RawFrame> = None;
    let mut last_sent_ns = 0;
    let mut motor: Option<MotorCommand> = None;
    let mut verdict: Option<EpisodeEvent> = None;
    let mut safe_stop = false;
    let mut stop_reason = SafetyReason::Clear;
    let mut idle_periods: u64 = 0;
    let mut resends: u64 = 0;
    process.report_ready();
    if let Some(last) = resumed {
        phase = Phase::Running;
        let frame = stepper.resume(&last);
        current = Some(RawFrame {
            stamp_ns: monotonic_ns(),
            ..frame
        });
        log.record(MotorEvent::Start, monotonic_ns(), frame.seq, None);
        tracing::warn!(seq = frame.seq, episode = frame.episode, pose = ?frame.pose, "resumed");
    }
    if let Some(frame) = current {
        process.ipc(frames.send(frame));
        last_sent_ns = frame.stamp_ns;
    }

    let ticks = match clock {
        Clock::Realtime => Ticks::OnTime(Duration::from_millis(config.run.period_ms)),
        Clock::Lockstep => Ticks::Every(Duration::from_millis(config.run.lockstep_resend_ms)),
    };
    let resend_ns = config.run.lockstep_resend_ms * 1_000_000;
    let period_ns = match clock {
        Clock::Realtime => config.run.period_ms * 1_000_000,
        Clock::Lockstep => 0,
    };
    let mut timer = LoopTimer::default();
    let inboxes: [&dyn Wakeable; 4] = [&motors, &verdicts, &safety, &control];
    let end = wait_loop(&inboxes, ticks, process.wait_settings(), |ticked| {
        let mut start = false;
        let mut stop = false;
        let drained = control.drain(|c| match ControlKind::from_u32(c.kind) {
            Some(ControlKind::Start) => start = true,
            Some(ControlKind::Stop) => stop = true,
            None => tracing::warn!(kind = c.kind, "unknown control command ignored"),
        });
        let was_safe_stop = safe_stop;
        let current_seq = current.map(|f| f.seq);
        let current_stamp = current.map_or(0, |f| f.stamp_ns);
        let drained = drained
            .and_then(|_| {
                safety.drain(|s| {
                    safe_stop = s.stopped != 0;
                    stop_reason = SafetyReason::from_u32(s.reason);
                })
            })
            .and_then(|_| {
                motors.drain(|m| {
                    if Some(m.seq) == current_seq {
                        motor = Some(*m);
                        timer.command_taken(current_stamp, m, monotonic_ns());
                    }
                })
            })
            .and_then(|_| {
                verdicts.drain(|v| {
                    if Some(v.seq) == current_seq {
                        verdict = Some(*v);
                    }
                })
            });
        if let Err(e) = drained {
            return Next::End(LoopEnd::Failed(e.to_string()));
        }
        let now = monotonic_ns();
        if safe_stop && !was_safe_stop && phase == Phase::Running {
            let seq = current_seq.unwrap_or(0);
            log.record(MotorEvent::Stop, now, seq, motor.as_ref());
            if stop_reason == SafetyReason::NotRunning {
                tracing::info!(seq, "the watchdog ended: motors stopped");
            } else {
                tracing::warn!(seq, reason = ?stop_reason, "safe stop: motors stopped");
            }
        }
        if stop && phase != Phase::Stopped {
            phase = Phase::Stopped;
            tracing::info!(seq = stepper.seq(), "stop requested: motors stopped");
            return Next::End(LoopEnd::Finished);
        }
        let next = match phase {
            Phase::WaitingForStart if start => {
                phase = Phase::Running;
                log.record(MotorEvent::Start, now, 0, None);
                Some(stepper.first_frame(now))
            }
            Phase::Running => {
                let ready = match clock {
                    Clock::Lockstep => verdict.is_some() && motor.is_some(),
                    Clock::Realtime => ticked,
                };
                if !ready {
                    // Lockstep: an unanswered frame goes out again, after a while or at once
                    // when the launcher says a process was respawned (a repeated start).
                    let overdue = now - last_sent_ns > resend_ns;
                    match current {
                        Some(frame) if clock == Clock::Lockstep && (overdue || start) => {
                            resends += 1;
                            if let Err(e) = frames.send(RawFrame {
                                stamp_ns: now,
                                ..frame
                            }) {
                                return Next::End(LoopEnd::Failed(e.to_string()));
                            }
                            last_sent_ns = now;
                        }
                        _ => {}
                    }
                    None
                } else if let Some(v) = verdict
                    .filter(|v| v.flags & EPISODE_RUN_COMPLETE != 0 && v.run + 1 < config.run.runs)
                {
                    let run = v.run + 1;
                    (motor, verdict) = (None, None);
                    tracing::debug!(run, "next run");
                    Some(stepper.start_run(
                        run,
                        config.run.seed_for_run(SeedStream::World, run),
                        now,
                    ))
                } else if verdict.is_some_and(|v| v.flags & EPISODE_RUN_COMPLETE != 0) {
                    phase = Phase::Stopped;
                    log.record(MotorEvent::Stop, now, stepper.seq(), None);
                    tracing::info!(seq = stepper.seq(), "run complete: motors stopped");
                    None
                } else {
                    let drivable = motor.filter(|m| !safe_stop && now <= m.deadline_ns);
                    let frame = match verdict {
                        Some(v) => {
                            let places =
                                Verdict::from_u32(v.verdict).is_some_and(Verdict::places_robot);
                            match drivable {
                                Some(m) if !places && !m.is_stop() => {
                                    log.record(MotorEvent::Drive, now, m.seq, Some(&m));
                                }
                                Some(m) if !places && m.is_stop() => {
                                    log.record(MotorEvent::Stop, now, m.seq, Some(&m));
                                }
                                _ => {}
                            }
                            if drivable.is_none() && !places {
                                idle_periods += 1;
                            }
                            stepper.next_frame(&v, drivable.as_ref(), now)
                        }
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
        if let Some(frame) = next {
            current = Some(frame);
            last_sent_ns = now;
            timer.frame_published(frame.stamp_ns, period_ns);
            if let Err(e) = frames.send(frame) {
                return Next::End(LoopEnd::Failed(e.to_string()));
            }
        }
        Next::Wait
    });
    // Whatever ended the loop, the motors are stopped before the process goes.
    log.record(MotorEvent::Stop, monotonic_ns(), stepper.seq(), None);
    if let Err(e) = timer.write(&cli.service.run_dir()) {
        tracing::warn!("cannot write latency.csv: {e}");
    }
    tracing::info!(
        seq = stepper.seq(),
        idle_periods,
        resends,
        "bridge ending: motors stopped"
    );
    process.report_stopping();
    exit_after(Role::Bridge, end)
}
