//! watchdog-service: episode control (goal, reset, cap) on every sample, and the safe stop
//! when a process of the set is dead or missing (iceoryx2 node states) or the sample stream
//! goes stale. The stop is lifted only when every process is alive again and a fresh sample
//! arrived after the stop. Waits as `ipc.wait` says, with a check timer; allocates nothing per
//! sample. The first sample of the set's next run starts its episodes afresh; with several
//! runs in flight (`run.in_flight`) each lane (run `i` in lane `i % in_flight`) has its own
//! episodes, and the watchdog cannot be resumed.

use std::time::Duration;

use clap::Parser;
use phototaxis_runtime::ipc::robot_nodes;
use phototaxis_runtime::process::{
    exit_after, wait_loop, LoopEnd, Next, ServiceArgs, ServiceProcess, Ticks, Watched,
};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::payloads::{
    ControlCommand, EpisodeEvent, EpisodeSummary, SafetyReason, SafetyState, SensorSample,
};
use phototaxis_types::Role;
use phototaxis_watchdog::EpisodeJudge;

#[derive(Debug, Parser)]
#[command(about = "phototaxis watchdog-service: episodes, resets and safe stops")]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

struct Safety {
    seq: u64,
    stopped: bool,
    stopped_since_ns: u64,
    safe_stops: u64,
}

impl Safety {
    fn state(&mut self, stop: Option<(SafetyReason, u32)>, last_sample_seq: u64) -> SafetyState {
        self.seq += 1;
        let now = monotonic_ns();
        if stop.is_some() && !self.stopped {
            self.stopped_since_ns = now;
        }
        self.stopped = stop.is_some();
        let (reason, detail) = stop.unwrap_or((SafetyReason::Clear, 0));
        SafetyState {
            seq: self.seq,
            stamp_ns: now,
            last_sample_seq,
            safe_stops: self.safe_stops,
            stopped: self.stopped as u32,
            reason: reason as u32,
            detail,
            reserved: 0,
        }
    }
}

/// Which processes of the set are alive. A full iceoryx2 node list costs about a
/// millisecond of CPU, too much for every check on an idle robot; between lists the
/// processes it found are watched through pidfds (one `poll` each), and any that ended
/// triggers a new list at once.
struct Liveness {
    robot: String,
    prefix: String,
    /// The set's processes (other than the watchdog) alive at the last list.
    alive: Vec<(Role, Watched)>,
    listed: Option<std::time::Instant>,
    /// How often the processes are looked at (`watchdog.liveness_check_ms`), and when they were.
    check_every: Duration,
    checked: Option<std::time::Instant>,
    dead: Option<Role>,
}

/// A list is made at least this often, to see processes that replaced others.
const FULL_LIST_EVERY: Duration = Duration::from_secs(5);

impl Liveness {
    fn new(robot: String, prefix: String, check_every: Duration) -> Self {
        Self {
            robot,
            prefix,
            alive: Vec::new(),
            listed: None,
            check_every,
            checked: None,
            dead: None,
        }
    }

    /// The first process of the set (other than the watchdog) that was not alive at the
    /// last check; checks again when `check_every` has passed.
    fn first_dead(&mut self) -> Option<Role> {
        if self.checked.is_none_or(|t| t.elapsed() >= self.check_every) {
            self.checked = Some(std::time::Instant::now());
            self.dead = self.check();
        }
        self.dead
    }

    fn check(&mut self) -> Option<Role> {
        let due = self.listed.is_none_or(|t| t.elapsed() >= FULL_LIST_EVERY);
        // An ended process is dropped at once: it counts as missing even if the list fails.
        let watched = self.alive.len();
        self.alive.retain(|(_, process)| !process.has_ended());
        let ended = self.alive.len() < watched;
        // While one is missing, every check lists: its replacement is seen as soon as it is
        // up (the launcher's node is listed too, so counting nodes would not tell).
        if due || ended || self.first_missing().is_some() {
            self.list();
        }
        self.first_missing()
    }

    fn first_missing(&self) -> Option<Role> {
        Role::SERVICE_SET
            .into_iter()
            .filter(|role| *role != Role::Watchdog)
            .find(|role| !self.alive.iter().any(|(r, _)| r == role))
    }

    fn list(&mut self) {
        match robot_nodes(&self.robot, &self.prefix) {
            Ok(nodes) => {
                // A process that ended since the list cannot be watched: it counts as missing.
                self.alive = nodes
                    .iter()
                    .filter(|n| n.alive && n.role.is_some_and(|r| r != Role::Watchdog))
                    .filter_map(|n| Some((n.role?, Watched::open(n.pid)?)))
                    .collect();
                self.listed = Some(std::time::Instant::now());
            }
            // Nothing is concluded from a failed look.
            Err(e) => tracing::warn!("cannot check liveness: {e}"),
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
    let mut liveness = Liveness::new(
        config.robot.clone(),
        config.prefix(),
        Duration::from_millis(config.watchdog.liveness_check_ms),
    );
    let lanes = config.run.lanes();
    let mut judges: Vec<EpisodeJudge> = (0..lanes)
        .map(|_| {
            EpisodeJudge::new(
                config.watchdog.goal_reading,
                config.run.max_steps_per_episode,
                config.run.episodes,
            )
        })
        .collect();
    let resumed = process.resume_state::<EpisodeEvent>(&cli.service);
    if let Some(last) = &resumed {
        judges[0].restore(last);
    }
    let stale_ms = config.sample_stale_ms();
    let stale_ns = stale_ms * 1_000_000;
    let mut safety = Safety {
        seq: 0,
        stopped: false,
        stopped_since_ns: 0,
        safe_stops: 0,
    };
    // A resumed watchdog starts stopped: it lifts the stop once it has seen the set whole
    // and a fresh sample.
    let initial = resumed.map(|_| (SafetyReason::ServiceDead, Role::Watchdog as u32));
    process.ipc(safety_out.send(safety.state(initial, 0)));
    let mut last_sample: Option<(u64, u64)> = None; // (seq, arrival)
    let mut dead: Option<Role> = None;
    process.report_ready();

    let check_ms = config.watchdog.liveness_check_ms.min((stale_ms / 4).max(1));
    let end = wait_loop(
        &[&samples, &control],
        Ticks::Every(Duration::from_millis(check_ms)),
        process.wait_settings(),
        |ticked| {
            let stop = match control.stop_requested() {
                Ok(stop) => stop,
                Err(e) => return Next::End(LoopEnd::Failed(e.to_string())),
            };
            let mut result = Ok(());
            let drained = samples.drain(|sample| {
                if result.is_err() {
                    return;
                }
                let now = monotonic_ns();
                let judge = &mut judges[config.run.lane_of(sample.run)];
                let Some((event, summary)) = judge.judge(sample, now) else {
                    return;
                };
                last_sample = Some((sample.seq, now));
                result = episodes.send(event);
                if let (Ok(()), Some(summary)) = (&result, summary) {
                    result = summaries.send(summary);
                }
            });
            let armed = last_sample.is_some() && !judges.iter().all(EpisodeJudge::is_complete);
            if ticked && armed {
                dead = liveness.first_dead();
            }
            let now = monotonic_ns();
            if let (Ok(()), Some((seq, arrived)), true) = (&result, last_sample, armed) {
                let wanted = match dead {
                    Some(role) => Some((SafetyReason::ServiceDead, role as u32)),
                    None if now.saturating_sub(arrived) > stale_ns => {
                        Some((SafetyReason::SampleStale, 0))
                    }
                    None => None,
                };
                if let (Some((reason, detail)), false) = (wanted, safety.stopped) {
                    safety.safe_stops += 1;
                    judges.iter_mut().for_each(EpisodeJudge::count_safe_stop);
                    let what = Role::from_u32(detail).map_or(String::new(), |r| format!(" ({r})"));
                    tracing::warn!(seq, ?reason, "safe stop{what}");
                    result = safety_out.send(safety.state(wanted, seq));
                } else if wanted.is_none() && safety.stopped && arrived > safety.stopped_since_ns {
                    tracing::warn!(seq, "every process alive and samples fresh: stop lifted");
                    result = safety_out.send(safety.state(None, seq));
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
    let _ = safety_out.send(safety.state(Some((SafetyReason::NotRunning, 0)), seq));
    process.report_stopping();
    exit_after(Role::Watchdog, end)
}
