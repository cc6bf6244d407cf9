//! learner-service: samples in, actions out; publishes its state (weights, counters) before
//! every action, writes checkpoints, and hands over to a successor without losing a step.
//! Waits as `ipc.wait` says; allocates nothing per sample. The first sample of the set's
//! next run (`run.runs`) starts it afresh, with that run's seed. With several runs in flight
//! (`run.in_flight`) it keeps one learner per lane (run `i` in lane `i % in_flight`); it then
//! writes no checkpoint and cannot be resumed or take over: one state cannot hold them all.
//!
//! Start: from `--resume` (its predecessor's last published state, after a crash), from the
//! running learner's hand-over (`--takeover`), else from the run's checkpoint if there is
//! one, else fresh. A checkpoint that cannot be read is moved aside, never overwritten.

use std::time::Duration;

use clap::Parser;
use phototaxis_learner::checkpoint;
use phototaxis_learner::Learner;
use phototaxis_runtime::process::{
    exit_after, wait_loop, LoopEnd, Next, ServiceArgs, ServiceProcess, Ticks,
};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::SeedStream;
use phototaxis_types::payloads::learner_to_actuator::ACTION_EXPLORED;
use phototaxis_types::payloads::learner_to_all::LEARNER_HANDED_OVER;
use phototaxis_types::payloads::{
    Action, ControlCommand, Handover, HandoverKind, LearnerState, SensorSample, StartMode,
};
use phototaxis_types::Role;

#[derive(Debug, Parser)]
#[command(about = "phototaxis learner-service: the paper's NLMS Adaline")]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
    /// Learner generation (default: the config's `learner.generation`).
    #[arg(long)]
    generation: Option<u64>,
    /// Take over from the running learner (hand-over of its complete state).
    #[arg(long)]
    takeover: bool,
}

/// How long a learner that handed over keeps its ports after its successor is active.
const RETIRE_GRACE: Duration = Duration::from_millis(50);

/// Samples a successor holds while it waits for the hand-over.
const MAX_QUEUED: usize = 64;

enum Phase {
    Active,
    AwaitingHandover { deadline_ns: u64, requested_ns: u64 },
    Retired,
}

fn main() {
    let cli = Cli::parse();
    let mut process = ServiceProcess::start(Role::Learner, &cli.service);
    let generation = cli.generation.unwrap_or(process.config.learner.generation);
    process.set_generation(generation);
    let samples = process.ipc(process.ipc.inbox::<SensorSample>());
    let control = process.ipc(process.ipc.inbox::<ControlCommand>());
    let handovers = process.ipc(process.ipc.inbox::<Handover>());
    let handover_out = process.ipc(process.ipc.outbox::<Handover>());
    let actions = process.ipc(process.ipc.outbox::<Action>());
    let states = process.ipc(process.ipc.outbox::<LearnerState>());
    let config = process.config.clone();
    let robot = config.robot.clone();
    // Generation 1 draws exactly what the in-process path draws; successors draw anew.
    let seed_for_run = |run: u32| {
        config.run.seed_for_run(SeedStream::Learner, run)
            ^ (generation - 1).wrapping_mul(0x9E37_79B9)
    };
    let lanes = config.run.lanes() as u32;
    let fresh_learner = |run: u32| {
        Learner::for_run(&config.learner, seed_for_run(run), run).with_frame_stride(lanes.into())
    };
    let mut learners: Vec<Learner> = (0..lanes).map(&fresh_learner).collect();
    let one_lane = lanes == 1;
    let checkpoint_path = checkpoint::path(&cli.service.run_dir());

    let from_checkpoint = |learner: &mut Learner| -> bool {
        if !one_lane {
            return false;
        }
        match checkpoint::load(&checkpoint_path, &robot) {
            Ok(Some(state)) => {
                learner.restore(&state);
                true
            }
            Ok(None) => false,
            Err(e) => {
                match checkpoint::set_aside(&checkpoint_path, "unreadable") {
                    Ok(aside) => tracing::error!("{e}; kept aside as {}", aside.display()),
                    Err(move_error) => tracing::error!("{e}; cannot move it aside: {move_error}"),
                }
                false
            }
        }
    };

    let mut phase = Phase::Active;
    let resumed = process.resume_state::<LearnerState>(&cli.service);
    if !one_lane && cli.takeover {
        phototaxis_runtime::process::fail(
            Role::Learner,
            phototaxis_types::exit::BAD_CONFIG,
            "a learner with several runs in flight (run.in_flight) cannot take over",
        );
    }
    if let Some(state) = resumed {
        learners[0].restore(&state);
        process.set_start_mode(StartMode::Resumed);
    } else if cli.takeover {
        let now = monotonic_ns();
        let timeout_ns = config.learner.handover_timeout_ms * 1_000_000;
        phase = Phase::AwaitingHandover {
            deadline_ns: now + timeout_ns,
            requested_ns: now,
        };
    } else if from_checkpoint(&mut learners[0]) {
        process.set_start_mode(StartMode::Checkpoint);
        tracing::warn!(path = %checkpoint_path.display(), "started from the checkpoint");
    }

    let send_handover = |kind: HandoverKind, state: LearnerState, to: u64| {
        handover_out.send(Handover {
            stamp_ns: monotonic_ns(),
            from_generation: generation,
            to_generation: to,
            kind: kind as u32,
            reserved: 0,
            state,
        })
    };
    if let Phase::AwaitingHandover { .. } = phase {
        // Samples from now on reach this process too; only then may the running learner
        // stop answering.
        process.ipc(send_handover(
            HandoverKind::Request,
            learners[0].state(generation, 0),
            generation,
        ));
    } else {
        process.report_ready();
    }

    let state_every = config.learner.state_every_steps;
    let checkpoint_every = config.learner.checkpoint_every_steps;
    // Per lane: samples answered in its current run.
    let mut answered = vec![0u64; learners.len()];
    let mut queued: Vec<SensorSample> = Vec::with_capacity(MAX_QUEUED);
    let timeout_tick =
        Duration::from_millis((config.learner.handover_timeout_ms / 4).clamp(5, 100));
    let tick = cli.takeover.then_some(timeout_tick);

    let mut answer = |learners: &mut [Learner], sample: &SensorSample| -> Result<(), String> {
        let lane = config.run.lane_of(sample.run);
        let learner = &mut learners[lane];
        if sample.run < learner.run() {
            return Ok(()); // left over from an earlier run of the set
        }
        if sample.run > learner.run() {
            *learner = fresh_learner(sample.run);
            answered[lane] = 0;
            tracing::debug!(run = sample.run, "new run: fresh weights");
        }
        let Some(decision) = learner.on_sample(sample) else {
            return Ok(());
        };
        let now = monotonic_ns();
        answered[lane] += 1;
        let answered = answered[lane];
        // The state goes out before the action it contains, so a learner killed between
        // the two is resumed with the decision it was about to send.
        if answered.is_multiple_of(state_every) || !sample.follows_action() {
            states
                .send(learner.state(generation, now))
                .map_err(|e| e.to_string())?;
        }
        actions
            .send(Action {
                seq: sample.seq,
                stamp_ns: now,
                sample_stamp_ns: sample.stamp_ns,
                generation,
                action: decision.action,
                flags: if decision.explored {
                    ACTION_EXPLORED
                } else {
                    0
                },
            })
            .map_err(|e| e.to_string())?;
        if one_lane && answered.is_multiple_of(checkpoint_every) {
            if let Err(e) =
                checkpoint::save(&checkpoint_path, &robot, &learner.state(generation, now))
            {
                tracing::warn!("cannot write the checkpoint: {e}");
            }
        }
        Ok(())
    };

    let end = wait_loop(
        &[&samples, &control, &handovers],
        tick.map_or(Ticks::Never, Ticks::Every),
        process.wait_settings(),
        |_| {
            let stop = match control.stop_requested() {
                Ok(stop) => stop,
                Err(e) => return Next::End(LoopEnd::Failed(e.to_string())),
            };
            let mut successor: Option<u64> = None;
            let mut handed: Option<Handover> = None;
            let drained = handovers.drain(|h| match HandoverKind::from_u32(h.kind) {
                Some(HandoverKind::Request) if h.to_generation > generation => {
                    successor = Some(h.to_generation)
                }
                Some(HandoverKind::Final) if h.to_generation == generation => handed = Some(*h),
                _ => {}
            });
            if let Err(e) = drained {
                return Next::End(LoopEnd::Failed(e.to_string()));
            }
            let now = monotonic_ns();
            // A successor that got the hand-over (or gave up waiting for it) becomes active.
            if let Phase::AwaitingHandover {
                deadline_ns,
                requested_ns,
            } = phase
            {
                let mode = if let Some(h) = handed {
                    learners[0].restore(&h.state);
                    tracing::info!(
                        from = h.from_generation,
                        handover_us = (h.stamp_ns.saturating_sub(requested_ns)) / 1000,
                        "took over"
                    );
                    Some(StartMode::HandedOver)
                } else if now > deadline_ns {
                    let mode = if from_checkpoint(&mut learners[0]) {
                        StartMode::Checkpoint
                    } else {
                        StartMode::Fresh
                    };
                    tracing::warn!(
                        "no hand-over within {} ms: started {}",
                        config.learner.handover_timeout_ms,
                        mode.as_str()
                    );
                    Some(mode)
                } else {
                    None
                };
                if let Some(mode) = mode {
                    phase = Phase::Active;
                    let taken = learners[0].state(generation, now);
                    if let Err(e) = send_handover(HandoverKind::Active, taken, generation) {
                        return Next::End(LoopEnd::Failed(e.to_string()));
                    }
                    process.set_start_mode(mode);
                    process.report_ready();
                    // Answer what arrived meanwhile and was not answered before the hand-over.
                    let last = taken.last_answered_seq;
                    let fresh = taken.decisions == 0;
                    for sample in std::mem::take(&mut queued) {
                        if fresh || sample.seq > last {
                            if let Err(e) = answer(&mut learners, &sample) {
                                return Next::End(LoopEnd::Failed(e));
                            }
                        }
                    }
                }
            }
            let mut result = Ok(());
            let drained = samples.drain(|sample| match phase {
                Phase::AwaitingHandover { .. } => {
                    if queued.len() == MAX_QUEUED {
                        queued.remove(0);
                    }
                    queued.push(*sample);
                }
                Phase::Active if result.is_ok() => result = answer(&mut learners, sample),
                _ => {}
            });
            if let Err(e) = drained {
                return Next::End(LoopEnd::Failed(e.to_string()));
            }
            if let Err(e) = result {
                return Next::End(LoopEnd::Failed(e));
            }
            // Everything received is answered: hand over and end.
            if let (Some(to), Phase::Active) = (successor, &phase) {
                let mut state = learners[0].state(generation, monotonic_ns());
                state.flags |= LEARNER_HANDED_OVER;
                if let Err(e) = checkpoint::save(&checkpoint_path, &robot, &state) {
                    tracing::warn!("cannot write the checkpoint: {e}");
                }
                if let Err(e) = send_handover(HandoverKind::Final, state, to) {
                    return Next::End(LoopEnd::Failed(e.to_string()));
                }
                tracing::info!(to, last_answered = state.last_answered_seq, "handed over");
                phase = Phase::Retired;
                return Next::End(LoopEnd::Finished);
            }
            if stop {
                Next::End(LoopEnd::Finished)
            } else {
                Next::Wait
            }
        },
    );
    if matches!(phase, Phase::Retired) {
        // Stay until the successor says it is active (it has read the final state) and a
        // little longer, so that whoever watches the hand-over can read it too: samples of a
        // publisher that is gone cannot be received any more.
        let deadline = std::time::Instant::now() + Duration::from_secs(2);
        let mut confirmed = false;
        while !confirmed && std::time::Instant::now() < deadline {
            let _ = handovers.drain(|h| {
                confirmed |=
                    h.kind == HandoverKind::Active as u32 && h.from_generation > generation;
            });
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(RETIRE_GRACE);
    } else {
        for learner in &learners {
            let state = learner.state(generation, monotonic_ns());
            let _ = states.send(state);
            if one_lane {
                if let Err(e) = checkpoint::save(&checkpoint_path, &robot, &state) {
                    tracing::warn!("cannot write the checkpoint: {e}");
                }
            }
        }
    }
    process.report_stopping();
    exit_after(Role::Learner, end)
}
