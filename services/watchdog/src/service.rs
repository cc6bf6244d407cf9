//! watchdog-service as a [`Service`]: episode control (goal, reset, cap) on every sample,
//! and the safe stop when a process of the set is dead or missing (iceoryx2 node states,
//! [`Liveness`]), the sample stream goes stale, or the learner leaves samples unanswered
//! ([`Safety`]; its actions are read whenever a sample wakes the watchdog, they never wake
//! it themselves). Waits as `ipc.wait` says, and at most until the next thing it must
//! look at falls due ([`WatchdogService::next_deadline`]): samples that keep coming are all
//! that wake it. Allocates nothing per sample. The first sample of the set's next run
//! starts its episodes afresh; with several runs in flight (`run.in_flight`) each lane (run
//! `i` in lane `i % in_flight`) has its own episodes, and the watchdog cannot be resumed.
//! The operator's stop and resume come straight from the tool (`phototaxis stop`, a
//! gateway's `cmd/stop`) on the admin-request stream, so they need no launcher; each is
//! answered on admin-reply after the safety state that carries it out. The launcher learns
//! of the hold from that state and starts a watchdog it respawns held (`--held`). The
//! launcher's status is its heartbeat ([`LauncherWatch`]): a launcher that stops
//! publishing it for its hang timeout makes a safe stop.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use phototaxis_runtime::ipc::{Inbox, IpcError, Outbox, RobotIpc, Wakeable};
use phototaxis_runtime::process::{ServiceArgs, ServiceProcess};
use phototaxis_runtime::service::{next_after, Service};
use phototaxis_runtime::wait::{LoopEnd, Next, Ticks};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::RobotConfig;
use phototaxis_types::payloads::tool_to_launcher::{put_str, MAX_MESSAGE};
use phototaxis_types::payloads::{
    Action, AdminKind, AdminReply, AdminRequest, ControlCommand, ControlKind, EpisodeEvent,
    EpisodeSummary, SafetyReason, SafetyState, SensorSample, SetStatus,
};
use phototaxis_types::Role;

use crate::launcher::LauncherWatch;
use crate::liveness::Liveness;
use crate::safety::{HoldOutcome, LastSample, Safety};
use crate::EpisodeJudge;

/// Unanswered samples the watchdog keeps track of (more in flight than lockstep ever has).
const MAX_UNANSWERED: usize = 64;

/// What the watchdog receives and sends.
#[derive(Debug)]
pub struct WatchdogPorts {
    pub samples: Inbox<SensorSample>,
    pub control: Inbox<ControlCommand>,
    /// The operator's stop and resume, from any tool of the robot's owner.
    pub requests: Inbox<AdminRequest>,
    /// Read, never waited on: whether the learner answers.
    pub actions: Inbox<Action>,
    /// Read, never waited on: the launcher's heartbeat.
    pub launcher: Inbox<SetStatus>,
    pub episodes: Outbox<EpisodeEvent>,
    pub summaries: Outbox<EpisodeSummary>,
    pub safety: Outbox<SafetyState>,
    /// The answers to the operator's stops and resumes.
    pub replies: Outbox<AdminReply>,
}

/// The watchdog's options beyond the common ones.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct WatchdogArgs {
    /// Start under the operator's stop (the launcher respawns a watchdog so while the robot
    /// is held): the robot stays stopped until the operator's resume.
    #[arg(long)]
    pub held: bool,
}

/// The watchdog of one set.
#[derive(Debug)]
pub struct WatchdogService {
    config: RobotConfig,
    judges: Vec<EpisodeJudge>,
    liveness: Liveness,
    launcher: LauncherWatch,
    safety: Safety,
    stale_ns: u64,
    check_every: Duration,
    last_sample: Option<LastSample>,
    /// The newest sample an action answered.
    answered_seq: u64,
    /// Samples no action has answered yet (sequence number, arrival), oldest first.
    unanswered: VecDeque<(u64, u64)>,
    dead: Option<Role>,
    /// The newest answers to the operator's requests, for their repeats.
    answered: VecDeque<AdminReply>,
    /// Samples whose verdicts wait for the launcher to write the episodes before them
    /// ([`LauncherWatch::lagging`]), oldest first.
    held_samples: VecDeque<SensorSample>,
}

/// Answers to the operator's requests kept for their repeats (a tool repeats its request
/// for a few seconds at most, and operators send few).
const ANSWERS_KEPT: usize = 16;

impl WatchdogService {
    /// A watchdog for `config`'s set, judging each lane afresh, unless `resumed` holds the
    /// verdict a predecessor last sent (one lane only).
    pub fn from_config(
        config: &RobotConfig,
        liveness: Liveness,
        resumed: Option<&EpisodeEvent>,
    ) -> Self {
        let mut judges: Vec<EpisodeJudge> = (0..config.run.lanes())
            .map(|_| {
                EpisodeJudge::new(
                    config.watchdog.goal_reading,
                    config.run.max_steps_per_episode,
                    config.run.episodes,
                )
            })
            .collect();
        if let Some(last) = resumed {
            judges[0].restore(last);
        }
        let stale_ms = config.sample_stale_ms();
        let check_ms = config.watchdog.liveness_check_ms.min((stale_ms / 4).max(1));
        Self {
            config: config.clone(),
            judges,
            liveness,
            // The launcher is judged as the set's processes are.
            launcher: LauncherWatch::new(config.hang_timeout_ms()),
            safety: Safety::default(),
            stale_ns: stale_ms * 1_000_000,
            check_every: Duration::from_millis(check_ms),
            last_sample: None,
            answered_seq: 0,
            unanswered: VecDeque::with_capacity(MAX_UNANSWERED),
            dead: None,
            answered: VecDeque::with_capacity(ANSWERS_KEPT),
            held_samples: VecDeque::with_capacity(MAX_UNANSWERED),
        }
    }

    /// The first safety state: clear, or stopped for a resumed watchdog, which lifts the
    /// stop once it has seen the set whole and a fresh sample; under the operator's stop
    /// when `held`, until the operator's resume.
    pub fn initial_state(&mut self, resumed: bool, held: bool) -> SafetyState {
        if held {
            return self.safety.start_held();
        }
        let stop = resumed.then_some((SafetyReason::ServiceDead, Role::Watchdog as u32));
        self.safety.state(stop, 0)
    }

    /// The operator's stop (`hold`) or resume at `now_ns`: the state to send, which the
    /// launcher waits for before it answers the operator.
    pub fn on_operator(&mut self, hold: bool, now_ns: u64) -> HoldOutcome {
        let outcome = if hold {
            let seq = self.last_sample.map_or(0, |s| s.seq);
            self.safety.hold(seq, now_ns)
        } else {
            self.safety
                .release(self.dead, self.last_sample, now_ns, self.stale_ns)
        };
        if outcome.new_stop {
            self.judges
                .iter_mut()
                .for_each(EpisodeJudge::count_safe_stop);
        }
        outcome
    }

    /// The verdict on `sample` (and the episode's summary when it ends one), arrived at
    /// `now_ns`; `None` for a sample of an earlier run.
    pub fn on_sample(
        &mut self,
        sample: &SensorSample,
        now_ns: u64,
    ) -> Option<(EpisodeEvent, Option<EpisodeSummary>)> {
        let judge = &mut self.judges[self.config.run.lane_of(sample.run)];
        let verdict = judge.judge(sample, now_ns)?;
        // A full list keeps its oldest samples: the age of the oldest is what counts.
        if sample.seq > self.answered_seq && self.unanswered.len() < MAX_UNANSWERED {
            self.unanswered.push_back((sample.seq, now_ns));
        }
        self.last_sample = Some(LastSample {
            seq: sample.seq,
            arrived_ns: now_ns,
            unanswered_since_ns: self.unanswered.front().map(|u| u.1),
        });
        Some(verdict)
    }

    /// The learner answered sample `seq` (and, as it answers in order, every one before).
    pub fn on_action(&mut self, seq: u64) {
        self.answered_seq = self.answered_seq.max(seq);
        while self
            .unanswered
            .front()
            .is_some_and(|u| u.0 <= self.answered_seq)
        {
            self.unanswered.pop_front();
        }
        if let Some(last) = self.last_sample.as_mut() {
            last.unanswered_since_ns = self.unanswered.front().map(|u| u.1);
        }
    }

    /// When the watchdog must look again if no sample wakes it before: the next liveness
    /// check, the instant the newest sample goes stale, the oldest unanswered one's learner
    /// deadline, the launcher's hang deadline; while the robot is stopped, at least every
    /// check interval (a stop is lifted by what it sees then). None before the first sample
    /// and after the last episode, as [`WatchdogService::check`] judges nothing then.
    pub fn next_deadline(&self, now_ns: u64) -> Option<Instant> {
        let last = self.last_sample?;
        if self.judges.iter().all(EpisodeJudge::is_complete) {
            return None;
        }
        let now = Instant::now();
        let mut due = self.liveness.next_check().max(now);
        // Just past each bound: `check` takes a wait longer than the bound as stale.
        let stale = |since_ns: u64| since_ns + self.stale_ns + 1;
        let at = [
            Some(stale(last.arrived_ns)),
            last.unanswered_since_ns.map(stale),
            self.launcher.hung_from_ns(),
        ];
        // A bound already passed has had its say (`check` just judged it): it sets no
        // deadline, or the loop would wake at once, again and again, while the stop lasts.
        for at_ns in at.into_iter().flatten().filter(|at_ns| *at_ns > now_ns) {
            due = due.min(now + Duration::from_nanos(at_ns - now_ns));
        }
        if self.safety.stopped() || self.launcher.hung_from_ns().is_none() {
            due = due.min(now + self.check_every);
        }
        Some(due)
    }

    /// Looks at the set's liveness (once its interval has passed) and the sample stream: the
    /// safety state to send when a safe stop begins or is lifted. Nothing is judged before
    /// the first sample or after the last episode.
    pub fn check(&mut self, now_ns: u64) -> Option<SafetyState> {
        let last = self.last_sample?;
        if self.judges.iter().all(EpisodeJudge::is_complete) {
            return None;
        }
        self.dead = self.liveness.first_dead();
        self.safety.set_launcher_hung(self.launcher.hung(now_ns));
        let stops = self.safety.safe_stops();
        let state = self.safety.decide(self.dead, last, now_ns, self.stale_ns)?;
        if self.safety.safe_stops() > stops {
            self.judges
                .iter_mut()
                .for_each(EpisodeJudge::count_safe_stop);
        }
        Some(state)
    }

    /// The state sent when the watchdog ends: the set is not running any more.
    pub fn final_state(&mut self) -> SafetyState {
        let seq = self.last_sample.map_or(0, |s| s.seq);
        self.safety.state(Some((SafetyReason::NotRunning, 0)), seq)
    }
}

impl WatchdogService {
    /// Sends the verdict on `sample` (and the summary of the episode it ends).
    fn judge(&mut self, ports: &WatchdogPorts, sample: &SensorSample) -> Result<(), IpcError> {
        let Some((event, summary)) = self.on_sample(sample, monotonic_ns()) else {
            return Ok(());
        };
        ports.episodes.send(event)?;
        if let Some(summary) = summary {
            ports.summaries.send(summary)?;
            self.launcher.summary_sent();
        }
        Ok(())
    }
}

/// The answer to the operator's stop (`hold`) or resume `id`, carried out as `outcome` says.
fn operator_reply(id: u64, hold: bool, outcome: &HoldOutcome) -> AdminReply {
    let message = match (hold, outcome.changed) {
        (true, true) => "stopped: the watchdog holds a safe stop until resume".to_string(),
        (true, false) => "already stopped: held until resume".to_string(),
        (false, true) => outcome.state.after_resume(),
        (false, false) => "not stopped by the operator: nothing to resume".to_string(),
    };
    let mut reply = AdminReply {
        id,
        stamp_ns: monotonic_ns(),
        generation: 0,
        handover_ns: 0,
        safety_seq: outcome.state.seq,
        safety_stamp_ns: outcome.state.stamp_ns,
        ok: 1,
        mode: 0,
        message_len: 0,
        changed: outcome.changed as u32,
        message: [0; MAX_MESSAGE],
    };
    reply.message_len = put_str(&mut reply.message, &message);
    reply
}

impl Service for WatchdogService {
    const ROLE: Role = Role::Watchdog;
    const ABOUT: &'static str = "phototaxis watchdog-service: episodes, resets and safe stops";
    type Args = WatchdogArgs;
    type Ports = WatchdogPorts;

    fn open(ipc: &RobotIpc) -> Result<WatchdogPorts, IpcError> {
        Ok(WatchdogPorts {
            samples: ipc.inbox()?,
            control: ipc.inbox()?,
            requests: ipc.inbox()?,
            actions: ipc.inbox()?,
            launcher: ipc.inbox()?,
            episodes: ipc.outbox()?,
            summaries: ipc.outbox()?,
            safety: ipc.outbox()?,
            replies: ipc.outbox()?,
        })
    }

    fn inboxes(ports: &WatchdogPorts) -> Vec<&dyn Wakeable> {
        vec![&ports.samples, &ports.control, &ports.requests]
    }

    fn new(
        process: &mut ServiceProcess,
        args: &ServiceArgs,
        extra: &WatchdogArgs,
        ports: &WatchdogPorts,
    ) -> Self {
        let config = &process.config;
        let liveness = Liveness::of_robot(
            config.robot.clone(),
            config.prefix(),
            Duration::from_millis(config.watchdog.liveness_check_ms),
        );
        let resumed = process.resume_state::<EpisodeEvent>(args);
        let mut watchdog = Self::from_config(config, liveness, resumed.as_ref());
        let initial = watchdog.initial_state(resumed.is_some(), extra.held);
        process.ipc(ports.safety.send(initial));
        watchdog
    }

    fn ticks(&self) -> Ticks {
        Ticks::Never
    }

    fn on_wake(&mut self, _: &mut ServiceProcess, ports: &WatchdogPorts, _: bool) -> Next {
        let mut stop = false;
        let mut sent = Ok(());
        let control = ports
            .control
            .drain(|c| match ControlKind::from_u32(c.kind) {
                Some(ControlKind::Stop) => stop = true,
                Some(kind @ (ControlKind::Hold | ControlKind::Release)) => {
                    let outcome = self.on_operator(kind == ControlKind::Hold, monotonic_ns());
                    if sent.is_ok() {
                        sent = ports.safety.send(outcome.state);
                    }
                }
                Some(ControlKind::Start) | None => {}
            });
        let requests = ports.requests.drain(|r| {
            let hold = match AdminKind::from_u32(r.kind) {
                Some(AdminKind::Stop) => true,
                Some(AdminKind::Resume) => false,
                // A learner swap is the launcher's.
                _ => return,
            };
            // A tool sends its request again until it is answered: a repeat is answered as
            // the first was and does nothing again (a resume sent twice must not lift a
            // stop that came between the two).
            if let Some(reply) = self.answered.iter().find(|a| a.id == r.id) {
                if sent.is_ok() {
                    sent = ports.replies.send(*reply);
                }
                return;
            }
            let outcome = self.on_operator(hold, monotonic_ns());
            tracing::info!(
                request = r.id,
                changed = outcome.changed,
                "operator's {}",
                if hold { "stop" } else { "resume" }
            );
            // The state first: the answer says the stop holds, so it must already.
            if sent.is_ok() {
                sent = ports.safety.send(outcome.state);
            }
            let reply = operator_reply(r.id, hold, &outcome);
            if self.answered.len() == ANSWERS_KEPT {
                self.answered.pop_front();
            }
            self.answered.push_back(reply);
            if sent.is_ok() {
                sent = ports.replies.send(reply);
            }
        });
        if let Err(e) = control.and(requests) {
            return Next::End(LoopEnd::Failed(e.to_string()));
        }
        let now_ns = monotonic_ns();
        let heard = ports.launcher.drain(|s| {
            let watch = &mut self.launcher;
            watch.on_status(s.launcher_pid, s.stamp_ns, s.episodes_done, now_ns);
        });
        let drained = ports.samples.drain(|sample| {
            if self.held_samples.len() == MAX_UNANSWERED {
                // Never a sample lost: the oldest is judged however far the launcher lags.
                let oldest = self.held_samples.pop_front().expect("full");
                if sent.is_ok() {
                    sent = self.judge(ports, &oldest);
                }
            }
            self.held_samples.push_back(*sample);
        });
        while !self.launcher.lagging() && sent.is_ok() {
            let Some(sample) = self.held_samples.pop_front() else {
                break;
            };
            sent = self.judge(ports, &sample);
        }
        let answered = ports.actions.drain(|action| self.on_action(action.seq));
        // `phototaxis status` and other taps see the robot's safety at once.
        ports.safety.connect_new_receivers();
        if sent.is_ok() {
            // Liveness is looked at on any wake once its interval has passed.
            if let Some(state) = self.check(monotonic_ns()) {
                sent = ports.safety.send(state);
            }
        }
        let next = next_after(
            drained
                .err()
                .or(answered.err())
                .or(heard.err())
                .or(sent.err()),
            stop,
        );
        match next {
            Next::Wait => self
                .next_deadline(monotonic_ns())
                .map_or(Next::Wait, Next::WaitUntil),
            next => next,
        }
    }

    fn finish(&mut self, _: &ServiceProcess, ports: &WatchdogPorts, _: &LoopEnd) {
        let _ = ports.safety.send(self.final_state());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phototaxis_types::config::Clock;

    /// A watchdog at a 20 ms real-time period (samples stale after 60 ms) whose set is all
    /// alive, looked at every `liveness`.
    fn watchdog(liveness: Duration) -> WatchdogService {
        let mut config = RobotConfig::default();
        config.run.clock = Clock::Realtime;
        config.run.period_ms = 20.0;
        let me = std::process::id();
        let lister = move || Ok(Role::SERVICE_SET.into_iter().map(|r| (r, me)).collect());
        WatchdogService::from_config(&config, Liveness::new(Box::new(lister), liveness), None)
    }

    /// Milliseconds from now to the watchdog's next deadline, its clock at `now_ns` (the
    /// samples' deadlines are then the same however late the test runs): measured from just
    /// after the call (at most what it meant) and from just before it (at least), so that
    /// a test preempted in between still judges its bounds right.
    fn due_in_ms(w: &WatchdogService, now_ns: u64) -> std::ops::RangeInclusive<f64> {
        let before = Instant::now();
        let due = w.next_deadline(now_ns).expect("a deadline");
        let after = Instant::now();
        let ms = |from: Instant| due.saturating_duration_since(from).as_secs_f64() * 1e3;
        ms(after)..=ms(before)
    }

    /// Due within `bound` ms (up to `bound - 1` ms early).
    fn due_about(due: &std::ops::RangeInclusive<f64>, bound: f64) -> bool {
        *due.start() <= bound + 0.1 && *due.end() >= bound - 1.0
    }

    #[test]
    fn the_watchdog_sleeps_until_the_first_thing_it_must_look_at() {
        let mut w = watchdog(Duration::from_secs(10));
        assert_eq!(
            w.next_deadline(monotonic_ns()),
            None,
            "no sample, nothing to judge"
        );
        let now = monotonic_ns();
        w.launcher.on_status(1, now, 0, now);
        w.on_sample(&SensorSample::healthy(1, [60.0; 3]), now);
        // Never looked at the processes: at once.
        let due = due_in_ms(&w, now);
        assert!(*due.start() < 1.0, "due in {due:?} ms");
        assert_eq!(w.check(now), None, "all alive, samples fresh");
        // The sample unanswered: the learner's deadline, when the stream goes stale too.
        let due = due_in_ms(&w, now);
        assert!(due_about(&due, 60.0), "stale in 60 ms, due in {due:?} ms");
        w.on_action(1);
        let due = due_in_ms(&w, now);
        assert!(due_about(&due, 60.0), "answered: {due:?} ms");
        // Processes looked at every 20 ms: that comes first.
        let mut w = watchdog(Duration::from_millis(20));
        w.launcher.on_status(1, now, 0, now);
        w.on_sample(&SensorSample::healthy(1, [60.0; 3]), now);
        w.check(now);
        let due = due_in_ms(&w, now);
        assert!(
            *due.start() <= 20.1,
            "liveness every 20 ms, due in {due:?} ms"
        );
        // Stopped, it looks at least every check interval (15 ms: a quarter of the stale
        // bound), to see what lifts the stop.
        let mut w = watchdog(Duration::from_secs(10));
        w.launcher.on_status(1, now, 0, now);
        w.on_sample(&SensorSample::healthy(1, [60.0; 3]), now);
        w.check(now);
        w.on_operator(true, now);
        let due = due_in_ms(&w, now);
        assert!(due_about(&due, 15.0), "held: due in {due:?} ms");
        // Past the stale bound, stopped for it: every check interval, not at once.
        let mut w = watchdog(Duration::from_secs(10));
        w.launcher.on_status(1, now, 0, now);
        w.on_sample(&SensorSample::healthy(1, [60.0; 3]), now);
        w.on_action(1);
        let later = now + 100_000_000;
        w.launcher.on_status(1, later, 0, later);
        let stop = w.check(later).expect("stale after 100 ms: a safe stop");
        assert_eq!(stop.reason, SafetyReason::SampleStale as u32, "{stop:?}");
        let due = due_in_ms(&w, later);
        assert!(
            due_about(&due, 15.0),
            "stopped for a stale stream: due in {due:?} ms, not at once"
        );
    }
}
