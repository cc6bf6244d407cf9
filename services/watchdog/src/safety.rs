//! The safe stop: when the watchdog stops the motors (a process of the set dead or missing,
//! or the sample stream stale) and when it lifts the stop again (every process alive and a
//! sample that arrived after the stop). Pure logic over times and sequence numbers; the
//! service sends the states it returns.

use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::payloads::{SafetyReason, SafetyState};
use phototaxis_types::Role;

/// The watchdog's safety state and how many safe stops it commanded.
#[derive(Debug, Default)]
pub struct Safety {
    seq: u64,
    stopped: bool,
    stopped_since_ns: u64,
    safe_stops: u64,
}

/// What the watchdog last saw of the sample stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LastSample {
    pub seq: u64,
    /// When it arrived (monotonic ns).
    pub arrived_ns: u64,
}

impl Safety {
    pub fn stopped(&self) -> bool {
        self.stopped
    }

    pub fn safe_stops(&self) -> u64 {
        self.safe_stops
    }

    /// The next state to send: stopped for `stop`'s reason and detail, or clear.
    pub fn state(
        &mut self,
        stop: Option<(SafetyReason, u32)>,
        last_sample_seq: u64,
    ) -> SafetyState {
        self.state_at(stop, last_sample_seq, monotonic_ns())
    }

    fn state_at(
        &mut self,
        stop: Option<(SafetyReason, u32)>,
        last_sample_seq: u64,
        now_ns: u64,
    ) -> SafetyState {
        self.seq += 1;
        if stop.is_some() && !self.stopped {
            self.stopped_since_ns = now_ns;
        }
        self.stopped = stop.is_some();
        let (reason, detail) = stop.unwrap_or((SafetyReason::Clear, 0));
        SafetyState {
            seq: self.seq,
            stamp_ns: now_ns,
            last_sample_seq,
            safe_stops: self.safe_stops,
            stopped: self.stopped as u32,
            reason: reason as u32,
            detail,
            reserved: 0,
        }
    }

    /// Looks at the set at `now_ns`: `dead` is the first process found dead or missing,
    /// `last` the newest sample, `stale_ns` how old it may be. Returns the state to send when
    /// the stop begins (a new safe stop, counted) or is lifted; `None` when nothing changes.
    pub fn decide(
        &mut self,
        dead: Option<Role>,
        last: LastSample,
        now_ns: u64,
        stale_ns: u64,
    ) -> Option<SafetyState> {
        let wanted = match dead {
            Some(role) => Some((SafetyReason::ServiceDead, role as u32)),
            None if now_ns.saturating_sub(last.arrived_ns) > stale_ns => {
                Some((SafetyReason::SampleStale, 0))
            }
            None => None,
        };
        match wanted {
            Some((reason, detail)) if !self.stopped => {
                self.safe_stops += 1;
                let what = Role::from_u32(detail).map_or(String::new(), |r| format!(" ({r})"));
                tracing::warn!(seq = last.seq, ?reason, "safe stop{what}");
                Some(self.state_at(wanted, last.seq, now_ns))
            }
            None if self.stopped && last.arrived_ns > self.stopped_since_ns => {
                tracing::warn!(
                    seq = last.seq,
                    "every process alive and samples fresh: stop lifted"
                );
                Some(self.state_at(None, last.seq, now_ns))
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn sample(seq: u64, arrived_ns: u64) -> LastSample {
        LastSample { seq, arrived_ns }
    }

    #[test]
    fn a_stale_stream_stops_once_and_a_sample_after_the_stop_lifts_it() {
        let mut safety = Safety::default();
        assert_eq!(
            safety.decide(None, sample(1, 100 * MS), 130 * MS, 60 * MS),
            None
        );
        let stop = safety
            .decide(None, sample(1, 100 * MS), 161 * MS, 60 * MS)
            .expect("stale after 60 ms");
        assert_eq!(stop.stopped, 1);
        assert_eq!(
            SafetyReason::from_u32(stop.reason),
            SafetyReason::SampleStale
        );
        assert_eq!((stop.last_sample_seq, safety.safe_stops()), (1, 1));
        assert_eq!(
            safety.decide(None, sample(1, 100 * MS), 300 * MS, 60 * MS),
            None,
            "one stop per stale spell"
        );
        let lifted = safety
            .decide(None, sample(2, 301 * MS), 302 * MS, 60 * MS)
            .expect("a fresh sample lifts the stop");
        assert_eq!((lifted.stopped, lifted.last_sample_seq), (0, 2));
        assert_eq!(safety.safe_stops(), 1);
    }

    #[test]
    fn a_dead_process_stops_the_robot_until_it_is_back_and_samples_are_fresh() {
        let mut safety = Safety::default();
        let stop = safety
            .decide(Some(Role::Learner), sample(5, 10 * MS), 11 * MS, 60 * MS)
            .expect("a dead learner stops the robot");
        assert_eq!(
            SafetyReason::from_u32(stop.reason),
            SafetyReason::ServiceDead
        );
        assert_eq!(stop.detail, Role::Learner as u32);
        // Back, but the newest sample arrived before the stop: still stopped.
        assert_eq!(
            safety.decide(None, sample(5, 10 * MS), 12 * MS, 60 * MS),
            None
        );
        assert!(safety.stopped());
        // Still dead, whatever the samples.
        assert_eq!(
            safety.decide(Some(Role::Learner), sample(6, 13 * MS), 13 * MS, 60 * MS),
            None
        );
        let lifted = safety.decide(None, sample(7, 14 * MS), 14 * MS, 60 * MS);
        assert!(lifted.is_some_and(|s| s.stopped == 0));
    }

    #[test]
    fn states_are_numbered_and_carry_the_stop_count() {
        let mut safety = Safety::default();
        let first = safety.state(None, 0);
        let stop = safety
            .decide(None, sample(3, 0), 100 * MS, 60 * MS)
            .expect("stale");
        assert_eq!((first.seq, stop.seq), (1, 2));
        assert_eq!(stop.safe_stops, 1);
    }
}
