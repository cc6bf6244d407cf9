//! Whether the launcher still answers, as the watchdog judges it: on the status the launcher
//! publishes on every tick of its supervisor loop (tens of milliseconds apart), a heartbeat
//! the watchdog reads whenever it wakes. A launcher that publishes nothing for its hang
//! timeout (frozen by `kill -STOP` or a debugger, deadlocked, looping) cannot respawn a
//! crashed process or kill a hung one, so the watchdog holds a safe stop
//! ([`phototaxis_types::payloads::SafetyReason::LauncherHung`]) until it publishes again. A
//! launcher that dies takes the set with it (its children's parent-death signal); that needs
//! no watching here.
//!
//! Judged on the status's own stamp (the machine's monotonic clock), not on its arrival: the
//! stream keeps its newest status for new subscribers, and a watchdog started beside a
//! frozen launcher must not take that old status for a fresh one.
//!
//! The status also says how many episode summaries the launcher has written. Summaries wait
//! for it in the stream's buffer ([`phototaxis_runtime::ipc::stream_settings`]); a lockstep
//! set finishes hundreds of episodes a second, so a launcher frozen for a moment would lose
//! some. The watchdog holds its verdicts while [`MAX_SUMMARY_LAG`] summaries are unwritten
//! ([`LauncherWatch::lagging`]): the lockstep bridge waits for them, and the set goes on
//! when the launcher has caught up.

/// Summaries sent and not yet written by the launcher at which the watchdog holds its
/// verdicts: half the summary stream's buffer.
pub const MAX_SUMMARY_LAG: u64 = 128;

/// The launcher's heartbeat as the watchdog last saw it.
#[derive(Debug)]
pub struct LauncherWatch {
    bound_ns: u64,
    /// The newest status's stamp and the launcher's pid.
    last: Option<(u64, u32)>,
    hung: bool,
    /// Summaries this watchdog sent.
    summaries_sent: u64,
    /// At the first status: the episodes the launcher had written and the summaries this
    /// watchdog had sent (a respawned watchdog counts from there).
    base: Option<(u64, u64)>,
    /// The episodes the launcher has written, by its newest status.
    written: u64,
}

impl LauncherWatch {
    /// A launcher is hung after `bound_ms` without a status.
    pub fn new(bound_ms: u64) -> Self {
        Self {
            bound_ns: bound_ms.saturating_mul(1_000_000),
            last: None,
            hung: false,
            summaries_sent: 0,
            base: None,
            written: 0,
        }
    }

    /// A status of the launcher `pid`, stamped `stamp_ns`, saying it has written
    /// `episodes_written` episodes, arrived at `now_ns`.
    pub fn on_status(&mut self, pid: u32, stamp_ns: u64, episodes_written: u32, now_ns: u64) {
        if self.last.is_some_and(|(newest, _)| newest >= stamp_ns) {
            return;
        }
        self.last = Some((stamp_ns, pid));
        self.written = episodes_written.into();
        if self.base.is_none() {
            self.base = Some((self.written, self.summaries_sent));
        }
        if self.hung && now_ns.saturating_sub(stamp_ns) <= self.bound_ns {
            self.hung = false;
            tracing::warn!(pid, "the launcher answers again");
        }
    }

    /// The watchdog sent an episode's summary.
    pub fn summary_sent(&mut self) {
        self.summaries_sent += 1;
    }

    /// True while [`MAX_SUMMARY_LAG`] or more of the summaries sent are not written yet:
    /// verdicts wait. Nothing waits before the launcher's first status.
    pub fn lagging(&self) -> bool {
        self.base.is_some_and(|(written, sent)| {
            let sent_since = self.summaries_sent - sent;
            let written_since = self.written.saturating_sub(written);
            sent_since.saturating_sub(written_since) >= MAX_SUMMARY_LAG
        })
    }

    /// When the launcher is hung if no status comes before (monotonic ns): none before its
    /// first status or while it is hung.
    pub fn hung_from_ns(&self) -> Option<u64> {
        let (stamp_ns, _) = self.last?;
        (!self.hung).then_some(stamp_ns + self.bound_ns + 1)
    }

    /// The pid of the launcher when it is hung at `now_ns`; nothing is judged before its
    /// first status.
    pub fn hung(&mut self, now_ns: u64) -> Option<u32> {
        let (stamp_ns, pid) = self.last?;
        let quiet_ns = now_ns.saturating_sub(stamp_ns);
        if quiet_ns <= self.bound_ns {
            return None;
        }
        if !self.hung {
            self.hung = true;
            tracing::error!(
                pid,
                "launcher (pid {pid}) hung: no status for {} ms; safe stop until it answers again",
                quiet_ns / 1_000_000
            );
        }
        Some(pid)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_launcher_is_hung_after_its_bound_without_a_status_and_answers_again() {
        let mut watch = LauncherWatch::new(1000);
        assert_eq!(
            watch.hung(5000 * MS),
            None,
            "nothing judged before a status"
        );
        watch.on_status(42, 100 * MS, 0, 101 * MS);
        assert_eq!(watch.hung(1100 * MS), None, "exactly the bound is not hung");
        assert_eq!(watch.hung(1101 * MS), Some(42));
        // An older status (kept by the stream) does not count as an answer.
        watch.on_status(42, 90 * MS, 0, 1200 * MS);
        assert_eq!(watch.hung(1200 * MS), Some(42));
        watch.on_status(42, 1250 * MS, 0, 1251 * MS);
        assert_eq!(watch.hung(1260 * MS), None);
    }

    #[test]
    fn an_old_status_kept_for_new_subscribers_is_not_a_heartbeat() {
        let mut watch = LauncherWatch::new(1000);
        // A watchdog started 5 s after the launcher's last status.
        watch.on_status(7, 100 * MS, 0, 5100 * MS);
        assert_eq!(watch.hung(5100 * MS), Some(7));
    }

    #[test]
    fn verdicts_wait_while_the_launcher_has_not_written_half_the_buffer_of_summaries() {
        let mut watch = LauncherWatch::new(1000);
        (0..500).for_each(|_| watch.summary_sent());
        assert!(!watch.lagging(), "nothing waits before the first status");
        // A respawned watchdog: the launcher has written 40 episodes so far.
        watch.on_status(1, 10 * MS, 40, 10 * MS);
        (0..MAX_SUMMARY_LAG - 1).for_each(|_| watch.summary_sent());
        assert!(!watch.lagging());
        watch.summary_sent();
        assert!(watch.lagging(), "{MAX_SUMMARY_LAG} unwritten");
        watch.on_status(1, 20 * MS, 41, 20 * MS);
        assert!(!watch.lagging(), "one written");
    }
}
