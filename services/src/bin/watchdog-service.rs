//! watchdog-service: episode control (goal, reset, cap) on every sample, and the safe stop
//! when the sample stream goes stale. Blocks on wake-ups and a staleness timer; allocates
//! nothing per sample.

use std::time::Duration;

use clap::Parser;
use phototaxis_services::watchdog::EpisodeJudge;
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::payloads::{
    ControlCommand, ControlKind, EpisodeEvent, EpisodeSummary, SafetyReason, SafetyState,
    SensorSample,
};
use phototaxis_types::process::{
    exit_after, wait_loop, LoopEnd, Next, ServiceArgs, ServiceProcess,
};
use phototaxis_types::Role;

#[derive(Debug, Parser)]
#[command(about = "phototaxis watchdog-service: episodes, resets and safe stops")]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

struct Safety {
    seq: u64,
    stopped: bool,
    safe_stops: u64,
}

impl Safety {
    fn state(&mut self, stopped: bool, reason: SafetyReason, last_sample_seq: u64) -> SafetyState {
        self.seq += 1;
        self.stopped = stopped;
        SafetyState {
            seq: self.seq,
            stamp_ns: monotonic_ns(),
            last_sample_seq,
            safe_stops: self.safe_stops,
            stopped: stopped as u32,
            reason: reason as u32,
        }
    }
}

fn main() {
    let cli = Cli::parse();
    let process = ServiceProcess::start(Role::Watchdog, &cli.service);
    let samples = process.ipc(process.ipc.inbox::<SensorSample>());
    let control = process.ipc(process.ipc.inbox::<ControlCommand>());
    let episodes = process.ipc(process.ipc.outbox::<EpisodeEvent>());
    let summaries = process.ipc(process.ipc.outbox::<EpisodeSummary>());
    let safety_out = process.ipc(process.ipc.outbox::<SafetyState>());
    let config = &process.config;
    let mut judge = EpisodeJudge::new(
        config.watchdog.goal_reading,
        config.run.max_steps_per_episode,
        config.run.episodes,
    );
    let stale_ms = config.sample_stale_ms();
    let stale_ns = stale_ms * 1_000_000;
    let mut safety = Safety {
        seq: 0,
        stopped: false,
        safe_stops: 0,
    };
    process.ipc(safety_out.send(safety.state(false, SafetyReason::Clear, 0)));
    let mut last_sample: Option<(u64, u64)> = None; // (seq, arrival)
    process.report_ready();

    let check_every = Duration::from_millis((stale_ms / 4).max(1));
    let end = wait_loop(
        &[samples.listener(), control.listener()],
        Some(check_every),
        |_| {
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
                let now = monotonic_ns();
                last_sample = Some((sample.seq, now));
                if safety.stopped {
                    tracing::warn!(seq = sample.seq, "samples flow again: safe stop lifted");
                    result = safety_out.send(safety.state(false, SafetyReason::Clear, sample.seq));
                }
                let (event, summary) = judge.judge(sample, now);
                if result.is_ok() {
                    result = episodes.send(event);
                }
                if let (Ok(()), Some(summary)) = (&result, summary) {
                    result = summaries.send(summary);
                }
            });
            let now = monotonic_ns();
            if let (Ok(()), Some((seq, arrived))) = (&result, last_sample) {
                if !safety.stopped && !judge.is_complete() && now.saturating_sub(arrived) > stale_ns
                {
                    safety.safe_stops += 1;
                    judge.count_safe_stop();
                    tracing::warn!(seq, "no sample for {stale_ms} ms: safe stop");
                    result = safety_out.send(safety.state(true, SafetyReason::SampleStale, seq));
                }
            }
            match (drained, result, stop) {
                (Err(e), _, _) | (_, Err(e), _) => Next::End(LoopEnd::Failed(e.to_string())),
                (_, _, true) => Next::End(LoopEnd::Finished),
                _ => Next::Wait,
            }
        },
    );
    let seq = last_sample.map_or(0, |(seq, _)| seq);
    let _ = safety_out.send(safety.state(true, SafetyReason::NotRunning, seq));
    process.report_stopping();
    exit_after(Role::Watchdog, end)
}
