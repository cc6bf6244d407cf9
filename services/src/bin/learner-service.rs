//! learner-service: samples in, actions out; publishes its state (weights, counters).
//! Blocks on the sample stream's wake-ups; allocates nothing per sample.

use clap::Parser;
use phototaxis_services::learner::Learner;
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::SeedStream;
use phototaxis_types::payloads::learner_to_actuator::ACTION_EXPLORED;
use phototaxis_types::payloads::{Action, ControlCommand, ControlKind, LearnerState, SensorSample};
use phototaxis_types::process::{
    exit_after, wait_loop, LoopEnd, Next, ServiceArgs, ServiceProcess,
};
use phototaxis_types::Role;

#[derive(Debug, Parser)]
#[command(about = "phototaxis learner-service: the paper's NLMS Adaline, epsilon-greedy")]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
    /// Learner generation (default: the config's `learner.generation`).
    #[arg(long)]
    generation: Option<u64>,
}

fn main() {
    let cli = Cli::parse();
    let mut process = ServiceProcess::start(Role::Learner, &cli.service);
    let generation = cli.generation.unwrap_or(process.config.learner.generation);
    process.set_generation(generation);
    let samples = process.ipc(process.ipc.inbox::<SensorSample>());
    let control = process.ipc(process.ipc.inbox::<ControlCommand>());
    let actions = process.ipc(process.ipc.outbox::<Action>());
    let states = process.ipc(process.ipc.outbox::<LearnerState>());
    let config = &process.config;
    let mut learner = Learner::new(&config.learner, config.run.seed_for(SeedStream::Learner));
    if let Some(state) = process.resume_state::<LearnerState>(&cli.service) {
        learner.restore(&state);
    }
    let state_every = config.learner.state_every_steps;
    let mut answered: u64 = 0;
    process.report_ready();

    let end = wait_loop(&[samples.listener(), control.listener()], None, |_| {
        let mut stop = false;
        if let Err(e) =
            control.drain(|c| stop |= ControlKind::from_u32(c.kind) == Some(ControlKind::Stop))
        {
            return Next::End(LoopEnd::Failed(e.to_string()));
        }
        let mut result = Ok(());
        let drained = samples.drain(|sample| {
            if result.is_err() {
                return;
            }
            let Some(decision) = learner.on_sample(sample) else {
                return;
            };
            let now = monotonic_ns();
            answered += 1;
            // The state goes out before the action it contains, so a learner killed between
            // the two is resumed with the decision it was about to send.
            if answered.is_multiple_of(state_every) || !sample.follows_action() {
                result = states.send(learner.state(generation, now));
            }
            if result.is_ok() {
                result = actions.send(Action {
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
                });
            }
        });
        match (drained, result, stop) {
            (Err(e), _, _) | (_, Err(e), _) => Next::End(LoopEnd::Failed(e.to_string())),
            (_, _, true) => Next::End(LoopEnd::Finished),
            _ => Next::Wait,
        }
    });
    // The last state, so whoever watches has the final weights.
    let _ = states.send(learner.state(generation, monotonic_ns()));
    process.report_stopping();
    exit_after(Role::Learner, end)
}
