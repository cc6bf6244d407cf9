//! How a process of the set waits for its next sample: the wait modes (`block`, `yield`,
//! `adaptive`), the wake-ups (futexes on the send counts, or iceoryx2 WaitSets), ticks for
//! housekeeping and control periods, and the signals that end the loop.

use std::time::{Duration, Instant};

use iceoryx2::prelude::{ipc, CallbackProgression, WaitSetBuilder};

use crate::ipc::Wakeable;
use crate::send_count::Woken;
use phototaxis_types::config::{WaitMode, WaitSettings, Wake};

/// Why a process's wait loop ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LoopEnd {
    /// SIGTERM.
    Terminated,
    /// SIGINT.
    Interrupted,
    /// The process decided to end (e.g. the launcher's stop).
    Finished,
    /// A fatal error.
    Failed(String),
}

/// What the body of a wait loop wants next.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Next {
    Wait,
    /// Wait, and wake by this instant at the latest (as a tick) if nothing came before: a
    /// deadline only the body knows, e.g. the actuator's no-action timeout, which costs no
    /// wake-up while actions keep coming.
    WaitUntil(Instant),
    End(LoopEnd),
}

/// When a wait loop wakes without a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ticks {
    Never,
    /// Housekeeping (checks, timeouts): a tick may come a little late.
    Every(Duration),
    /// A control period: in the polling modes the loop polls up to each tick instead of
    /// sleeping through it, so ticks come on time (the OS timer alone is off by up to a
    /// millisecond).
    OnTime(Duration),
}

impl Ticks {
    fn interval(self) -> Option<Duration> {
        match self {
            Ticks::Never => None,
            Ticks::Every(d) | Ticks::OnTime(d) => Some(d),
        }
    }
}

/// How far early a sleep may end, at worst.
const TIMER_SLACK: Duration = Duration::from_millis(1);

/// Waits on `inboxes` the way `wait` says until a sample arrives or a tick (or the
/// deadline of the body's last [`Next::WaitUntil`]) is due, then calls `on_wake(ticked)`. The body drains its inboxes itself; the loop consumes their
/// wake-ups. An inbox that is not [`Wakeable::wanted`] does not wake the loop (the body
/// still drains it whenever it runs). Ends on SIGTERM, SIGINT or when the body says so.
///
/// Woken by futexes, a wait while a wanted inbox has a publisher that keeps no send count
/// ([`Wakeable::uncounted`], a stock iceoryx2 client) blocks on the listeners instead:
/// every publisher notifies them.
pub fn wait_loop(
    inboxes: &[&dyn Wakeable],
    ticks: Ticks,
    wait: WaitSettings,
    mut on_wake: impl FnMut(bool) -> Next,
) -> LoopEnd {
    let futex_wake = wait.wake == Wake::Futex;
    let create = || {
        WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| LoopEnd::Failed(format!("cannot create WaitSet: {e:?}")))
    };
    // Woken by events (also in futex wake-up, for stock clients): a WaitSet, and a second
    // one when an inbox is lazy, without the lazy ones (a listener left notified would end
    // every wait at once).
    let any_lazy = inboxes.iter().any(|inbox| inbox.is_lazy());
    let (every, eager) = match (create(), any_lazy.then(create).transpose()) {
        (Ok(a), Ok(b)) => (a, b),
        (Err(e), _) | (_, Err(e)) => return e,
    };
    let attach = |waitset, lazy_too: bool| {
        let mut guards = Vec::with_capacity(inboxes.len());
        for (index, inbox) in inboxes.iter().enumerate() {
            if lazy_too || !inbox.is_lazy() {
                match iceoryx2::waitset::WaitSet::attach_notification(waitset, inbox.listener()) {
                    Ok(g) => guards.push((index, g)),
                    Err(e) => {
                        return Err(LoopEnd::Failed(format!("cannot attach listener: {e:?}")))
                    }
                }
            }
        }
        Ok(guards)
    };
    let every_guards = match attach(&every, true) {
        Ok(g) => g,
        Err(e) => return e,
    };
    let eager_guards = match eager.as_ref().map(|w| attach(w, false)).transpose() {
        Ok(g) => g.unwrap_or_default(),
        Err(e) => return e,
    };
    // Woken by futexes: the counts of the wanted inboxes, gathered anew before each sleep.
    let mut watched = Vec::with_capacity(inboxes.len());
    // Ticks are kept here, on the monotonic clock, in every mode.
    let interval = ticks.interval();
    let on_time = matches!(ticks, Ticks::OnTime(_));
    let mut next_tick = interval.map(|d| Instant::now() + d);
    // True when a tick is due at `now`, and then the next one is set.
    let take_tick = |next_tick: &mut Option<Instant>, now: Instant| {
        let ticked = next_tick.is_some_and(|t| now >= t);
        if let (true, Some(d), Some(t)) = (ticked, interval, next_tick.as_mut()) {
            // A late tick is not made up for with a burst.
            *t = (*t + d).max(now);
        }
        ticked
    };
    let mut last_sample = Instant::now();
    // The body's own deadline, from its last `Next::WaitUntil`.
    let deadline = std::cell::Cell::new(None::<Instant>);
    let mut on_wake = |ticked: bool| match on_wake(ticked) {
        Next::Wait => {
            deadline.set(None);
            None
        }
        Next::WaitUntil(t) => {
            deadline.set(Some(t));
            None
        }
        Next::End(end) => Some(end),
    };
    // A tick is due, or the body's deadline (taken: the body sets it anew).
    let due = |next_tick: &mut Option<Instant>, now: Instant| {
        let ticked = take_tick(next_tick, now);
        let late = deadline.get().is_some_and(|t| now >= t);
        if late {
            deadline.set(None);
        }
        ticked || late
    };
    loop {
        let now = Instant::now();
        // Blocking on events: the listeners say when a sample came. Otherwise the send counts
        // are looked at, and a listener stays notified, so senders skip the notifier's
        // system call.
        let pending = (wait.mode != WaitMode::Block || futex_wake)
            && inboxes
                .iter()
                .any(|inbox| inbox.wanted() && inbox.has_pending());
        let until_tick = match (next_tick, deadline.get()) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
        .map(|t| t.saturating_duration_since(now));
        if pending || until_tick == Some(Duration::ZERO) {
            let ticked = due(&mut next_tick, now);
            // Only samples make the next one likely soon; a tick does not.
            if pending {
                last_sample = now;
            }
            if let Some(end) = on_wake(ticked) {
                return end;
            }
            continue;
        }
        if let Some(end) = requested_end() {
            return end;
        }
        let tick_near = on_time && until_tick.is_some_and(|d| d <= wait.spin + TIMER_SLACK);
        let block = match wait.mode {
            WaitMode::Block => true,
            WaitMode::Adaptive => now - last_sample >= wait.spin && !tick_near,
            WaitMode::Yield => false,
        };
        if !block {
            std::thread::yield_now();
            continue;
        }
        // Read anew before each sleep (a stock publisher may have come or gone), and so
        // before the last looks below, which then ask its subscriber.
        let uncounted = inboxes
            .iter()
            .any(|inbox| inbox.wanted() && inbox.uncounted());
        let futex = futex_wake && !uncounted;
        let timeout = match until_tick {
            None => None,
            // Polling, wake early enough to poll up to the tick.
            Some(d) if on_time && wait.mode != WaitMode::Block => {
                Some(d.saturating_sub(wait.spin + TIMER_SLACK))
            }
            Some(d) => Some(d),
        };
        if futex {
            watched.clear();
            watched.extend(
                inboxes
                    .iter()
                    .filter(|inbox| inbox.wanted())
                    .map(|inbox| inbox.send_count()),
            );
            if let (true, Some(timeout)) = (watched.is_empty(), timeout) {
                // Nothing to wait on but the clock (a loop of ticks only).
                std::thread::sleep(timeout);
                continue;
            }
            // What changed (or the tick) is taken at the top of the loop.
            match crate::send_count::wait_for_change(&watched, timeout) {
                Ok(Woken::Interrupted) => {
                    if let Some(end) = requested_end() {
                        return end;
                    }
                }
                Ok(_) => {}
                Err(e) => return LoopEnd::Failed(e.to_string()),
            }
            continue;
        }
        let everything = inboxes.iter().all(|inbox| inbox.wanted());
        // Only a lazy inbox can be unwanted, so then there is the eager WaitSet.
        let (waitset, guards) = match (everything, &eager) {
            (false, Some(eager)) => (eager, &eager_guards),
            _ => (&every, &every_guards),
        };
        // Wake-ups are consumed before the last look, so a sample sent after that look finds
        // the listener idle and notifies it. Blocking on events, only those that may be left
        // over: the lazy ones (every wait consumes what woke it). Polling, or woken by
        // futexes until now, the listeners were left notified.
        let stale = |inbox: &&&dyn Wakeable| match (wait.mode, futex_wake) {
            (WaitMode::Block, false) => inbox.is_lazy() && everything,
            _ => inbox.wanted(),
        };
        let mut looked = inboxes.iter().filter(stale).peekable();
        if looked.peek().is_some() {
            if let Err(e) = inboxes
                .iter()
                .filter(stale)
                .try_for_each(|inbox| inbox.consume_wakeups())
            {
                return LoopEnd::Failed(e.to_string());
            }
            if looked.any(|inbox| inbox.has_pending()) {
                // Polling, the next look takes it.
                if wait.mode == WaitMode::Block {
                    let ticked = due(&mut next_tick, Instant::now());
                    if let Some(end) = on_wake(ticked) {
                        return end;
                    }
                }
                continue;
            }
        }
        let timeout = timeout.unwrap_or(Duration::MAX);
        let mut consumed = Ok(());
        if guards.is_empty() && timeout != Duration::MAX {
            // Nothing to wait on but the clock (a loop of ticks only).
            std::thread::sleep(timeout);
        } else {
            let result = waitset.wait_and_process_once_with_timeout(
                |id| {
                    // Blocking, what woke the loop is consumed now; polling, before it blocks.
                    if wait.mode == WaitMode::Block {
                        for (index, guard) in guards {
                            if id.has_event_from(guard) && consumed.is_ok() {
                                consumed = inboxes[*index].consume_wakeups();
                            }
                        }
                    }
                    CallbackProgression::Continue
                },
                timeout,
            );
            if let Some(end) = end_of(result) {
                return end;
            }
        }
        if let Err(e) = consumed {
            return LoopEnd::Failed(e.to_string());
        }
        if wait.mode == WaitMode::Block {
            let ticked = due(&mut next_tick, Instant::now());
            if let Some(end) = on_wake(ticked) {
                return end;
            }
        }
    }
}

/// How a WaitSet wait ends the loop, if it does.
fn end_of(
    result: Result<iceoryx2::waitset::WaitSetRunResult, iceoryx2::waitset::WaitSetRunError>,
) -> Option<LoopEnd> {
    use iceoryx2::waitset::WaitSetRunResult;
    match result {
        Ok(WaitSetRunResult::TerminationRequest) => Some(LoopEnd::Terminated),
        // Any signal interrupts the wait, also the SIGCONT that resumes a stopped process
        // (Ctrl-Z and `fg`, a debugger): only SIGINT and SIGTERM end the loop.
        Ok(WaitSetRunResult::Interrupt) => requested_end(),
        Ok(_) => None,
        Err(e) => Some(LoopEnd::Failed(format!("WaitSet failed: {e:?}"))),
    }
}

/// SIGTERM or SIGINT, as iceoryx2's own waits see them (for a process busy outside its
/// wait loop, e.g. waiting on a device).
pub fn requested_end() -> Option<LoopEnd> {
    use iceoryx2_bb_posix::signal::{NonFatalFetchableSignal, SignalHandler};
    match SignalHandler::last_signal() {
        Some(NonFatalFetchableSignal::Terminate) => Some(LoopEnd::Terminated),
        Some(NonFatalFetchableSignal::Interrupt) => Some(LoopEnd::Interrupted),
        _ => None,
    }
}

/// Has iceoryx2 catch SIGTERM and SIGINT from now on, leaving a signal that already came
/// for [`requested_end`] to see (asking for it takes it, so it is raised again).
pub fn catch_end_signals() {
    use nix::sys::signal::{raise, Signal};
    match requested_end() {
        Some(LoopEnd::Terminated) => {
            let _ = raise(Signal::SIGTERM);
        }
        Some(LoopEnd::Interrupted) => {
            let _ = raise(Signal::SIGINT);
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::{RobotIpc, Wakeable};
    use phototaxis_types::names::Role;
    use phototaxis_types::payloads::{ControlCommand, Message, SensorSample};
    use std::sync::mpsc;

    fn command(seq: u64) -> ControlCommand {
        ControlCommand {
            seq,
            stamp_ns: 0,
            argument: 0,
            kind: 0,
            reserved: 0,
        }
    }

    /// A blocking loop over an eager inbox (control) and a lazy one (samples): what the
    /// loop's body saw at each wake, while another thread sends as `plan` says.
    fn wakes_for(
        prefix: &str,
        wake: Wake,
        lazy_wanted: bool,
        plan: &[&str],
    ) -> Vec<(usize, usize)> {
        let robot = "lazytest";
        let ipc = RobotIpc::open(robot, prefix, Role::Bridge).expect("node");
        let control = ipc.inbox::<ControlCommand>().expect("control inbox");
        let samples = crate::ipc::Lazy::new(ipc.inbox::<SensorSample>().expect("sample inbox"));
        samples.set_wanted(lazy_wanted);
        let (ready_tx, ready_rx) = mpsc::channel();
        let (go_tx, go_rx) = mpsc::channel::<()>();
        let (done_tx, done_rx) = mpsc::channel::<()>();
        let (prefix_owned, plan): (String, Vec<String>) =
            (prefix.into(), plan.iter().map(|s| s.to_string()).collect());
        let sender = std::thread::spawn(move || {
            let ipc = RobotIpc::open(robot, &prefix_owned, Role::Launcher).expect("node");
            let commands = ipc.outbox::<ControlCommand>().expect("control outbox");
            let sample_out = ipc.outbox::<SensorSample>().expect("sample outbox");
            ready_tx.send(()).unwrap();
            for (seq, what) in plan.iter().enumerate() {
                // The loop's body answers each wake; the plan goes on once it has.
                let _ = go_rx.recv_timeout(Duration::from_millis(200));
                match what.as_str() {
                    "sample" => sample_out.send(SensorSample::healthy(seq as u64, [60.0; 3])),
                    _ => commands.send(command(seq as u64)),
                }
                .expect("send");
            }
            // A publisher's samples go with it: it stays until they were taken.
            let _ = done_rx.recv_timeout(Duration::from_secs(30));
        });
        ready_rx.recv().unwrap();
        let _ = go_tx.send(());
        let (mut seen, mut wakes) = ((0, 0), Vec::new());
        let end = wait_loop(
            &[&control, &samples],
            Ticks::Every(Duration::from_secs(10)),
            WaitSettings {
                wake,
                ..WaitSettings::BLOCK
            },
            |_| {
                seen.0 += control.drain(|_| {}).unwrap();
                seen.1 += samples.drain(|_| {}).unwrap();
                wakes.push(seen);
                let _ = go_tx.send(());
                if seen.0 + seen.1 == 3 {
                    Next::End(LoopEnd::Finished)
                } else {
                    Next::Wait
                }
            },
        );
        let _ = done_tx.send(());
        sender.join().unwrap();
        assert_eq!(end, LoopEnd::Finished);
        drop((control, samples, ipc));
        crate::ipc::remove_leftover_files(prefix);
        wakes
    }

    /// Removes the files of a test's prefix when dropped.
    struct Leftovers(String);
    impl Drop for Leftovers {
        fn drop(&mut self) {
            crate::ipc::remove_leftover_files(&self.0);
        }
    }

    /// A publisher as iceoryx2's examples write one: no port name, no send count; it
    /// publishes, then notifies the stream's event service.
    fn stock_publisher(
        robot: &str,
        prefix: &str,
    ) -> (
        iceoryx2::node::Node<ipc::Service>,
        iceoryx2::port::publisher::Publisher<ipc::Service, SensorSample, ()>,
        iceoryx2::port::notifier::Notifier<ipc::Service>,
    ) {
        let config = crate::ipc::iceoryx_config(prefix).expect("config");
        let node = iceoryx2::prelude::NodeBuilder::new()
            .config(&config)
            .create::<ipc::Service>()
            .expect("stock node");
        let name = phototaxis_types::names::service_name(robot, SensorSample::STREAM);
        let name = iceoryx2::prelude::ServiceName::new(&name).expect("name");
        let publisher = node
            .service_builder(&name)
            .publish_subscribe::<SensorSample>()
            .open()
            .expect("open the sample stream")
            .publisher_builder()
            .create()
            .expect("stock publisher");
        let notifier = node
            .service_builder(&name)
            .event()
            .open()
            .expect("open the sample event")
            .notifier_builder()
            .create()
            .expect("stock notifier");
        (node, publisher, notifier)
    }

    #[test]
    fn samples_of_a_stock_publisher_wake_every_wait_mode_and_wake_up() {
        let robot = "stocktest";
        for (index, (mode, wake)) in [
            (WaitMode::Block, Wake::Event),
            (WaitMode::Block, Wake::Futex),
            (WaitMode::Yield, Wake::Event),
            (WaitMode::Adaptive, Wake::Event),
            (WaitMode::Adaptive, Wake::Futex),
        ]
        .into_iter()
        .enumerate()
        {
            let prefix = format!("px_test_stock_{}_{index}_", std::process::id());
            // Declared first, dropped last: the files go also when an assertion fails.
            let _files = Leftovers(prefix.clone());
            let ipc = RobotIpc::open(robot, &prefix, Role::Learner).expect("node");
            let samples = ipc.inbox::<SensorSample>().expect("sample inbox");
            let (sent_tx, sent_rx) = mpsc::channel::<()>();
            let stock_prefix = prefix.clone();
            let sender = std::thread::spawn(move || {
                let (_node, publisher, notifier) = stock_publisher(robot, &stock_prefix);
                for seq in 0..5u64 {
                    // One sample at a time: the next goes once the loop took this one.
                    publisher
                        .send_copy(SensorSample::healthy(seq, [60.0; 3]))
                        .expect("send");
                    notifier.notify().expect("notify");
                    if sent_rx.recv_timeout(Duration::from_secs(5)).is_err() {
                        return;
                    }
                }
                // The samples go with their publisher: it stays until they were taken.
                let _ = sent_rx.recv_timeout(Duration::from_secs(5));
            });
            let started = Instant::now();
            let (mut seqs, mut uncounted) = (Vec::new(), false);
            let end = wait_loop(
                &[&samples],
                Ticks::Every(Duration::from_secs(10)),
                WaitSettings {
                    mode,
                    spin: Duration::from_micros(100),
                    wake,
                },
                |ticked| {
                    if ticked {
                        return Next::End(LoopEnd::Failed("ticked: no sample within 10 s".into()));
                    }
                    uncounted |= samples.uncounted();
                    let _ = samples.drain(|s| seqs.push(s.seq));
                    let _ = sent_tx.send(());
                    if seqs.len() == 5 {
                        Next::End(LoopEnd::Finished)
                    } else {
                        Next::Wait
                    }
                },
            );
            let _ = sent_tx.send(());
            sender.join().unwrap();
            assert_eq!(
                (end, &seqs[..]),
                (LoopEnd::Finished, &[0, 1, 2, 3, 4][..]),
                "{mode:?}/{wake}: after {:?}",
                started.elapsed()
            );
            assert!(
                uncounted,
                "{mode:?}/{wake}: the stock publisher was not told apart"
            );
        }
    }

    #[test]
    fn a_lazy_inbox_wakes_the_loop_only_while_it_is_wanted() {
        for wake in [Wake::Event, Wake::Futex] {
            let prefix = format!("px_test_lazy_{}_{wake}", std::process::id());
            // Unwanted: the samples wait for the control command that wakes the loop.
            let wakes = wakes_for(
                &format!("{prefix}a"),
                wake,
                false,
                &["sample", "sample", "control"],
            );
            assert_eq!(wakes.last(), Some(&(1, 2)), "{wake}: {wakes:?}");
            assert!(
                wakes.iter().all(|w| w.0 == 1),
                "{wake}: woken by a sample: {wakes:?}"
            );
            // Wanted: each sample wakes it.
            let wakes = wakes_for(
                &format!("{prefix}b"),
                wake,
                true,
                &["sample", "control", "sample"],
            );
            assert_eq!(wakes.last(), Some(&(1, 2)), "{wake}: {wakes:?}");
            assert!(
                wakes.contains(&(0, 1)),
                "{wake}: not woken by the first sample: {wakes:?}"
            );
        }
    }

    #[test]
    fn the_body_s_deadline_wakes_the_loop_once_and_no_earlier() {
        for (index, (mode, wake)) in [
            (WaitMode::Block, Wake::Event),
            (WaitMode::Block, Wake::Futex),
            (WaitMode::Yield, Wake::Event),
            (WaitMode::Adaptive, Wake::Futex),
        ]
        .into_iter()
        .enumerate()
        {
            let prefix = format!("px_test_deadline_{}_{index}_", std::process::id());
            let _files = Leftovers(prefix.clone());
            let ipc = RobotIpc::open("deadlinetest", &prefix, Role::Actuator).expect("node");
            let samples = ipc.inbox::<SensorSample>().expect("sample inbox");
            let out = ipc.outbox::<SensorSample>().expect("sample outbox");
            out.send(SensorSample::healthy(0, [60.0; 3])).expect("send");
            let after = Duration::from_millis(30);
            let mut deadline = None;
            let mut wakes = Vec::new();
            let end = wait_loop(
                &[&samples],
                Ticks::Never,
                WaitSettings {
                    mode,
                    spin: Duration::from_micros(100),
                    wake,
                },
                |ticked| {
                    let taken = samples.drain(|_| {}).unwrap_or(0);
                    wakes.push((ticked, taken));
                    match deadline {
                        // The sample's wake sets the deadline ...
                        None => {
                            let t = Instant::now() + after;
                            deadline = Some(t);
                            Next::WaitUntil(t)
                        }
                        // ... which comes as a tick, not before it.
                        Some(t) if ticked && Instant::now() >= t => Next::End(LoopEnd::Finished),
                        Some(t) if Instant::now() > t + Duration::from_secs(10) => {
                            Next::End(LoopEnd::Failed("no tick by the deadline".into()))
                        }
                        Some(t) => Next::WaitUntil(t),
                    }
                },
            );
            assert_eq!(end, LoopEnd::Finished, "{mode:?}/{wake}: wakes {wakes:?}");
            assert_eq!(
                wakes,
                [(false, 1), (true, 0)],
                "{mode:?}/{wake}: one wake for the sample, one at the deadline"
            );
        }
    }
}
