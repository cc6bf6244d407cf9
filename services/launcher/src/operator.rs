//! The operator's stop and resume on the launcher's side: a `Stop` or `Resume` request from
//! a tool ([`crate::client`]) becomes a `Hold` or `Release` command to the watchdog, which
//! owns the safe stop; the request is answered once the watchdog has published the safety
//! state that carries it out (so "stopped" means the motors were told to stop), or with a
//! refusal after [`CONFIRM_WITHIN`].
//!
//! The launcher keeps the hold: a watchdog respawned while the robot is held starts held
//! (`--held`) and is sent the hold again once it is ready, so a crash of the watchdog never
//! lets the robot drive. Requests are carried out one at a time, in the order they came.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::payloads::tool_to_launcher::{put_str, MAX_MESSAGE};
use phototaxis_types::payloads::{
    AdminReply, AdminRequest, ControlKind, SafetyReason, SafetyState,
};

use crate::supervision::ServiceSet;

/// How long the watchdog has to publish the state that carries out a stop or resume.
pub const CONFIRM_WITHIN: Duration = Duration::from_secs(2);

/// The operator's hold as the launcher knows it, and the requests not yet answered.
#[derive(Debug, Default)]
pub(crate) struct OperatorHold {
    /// The operator asked for a stop and has not resumed since.
    pub(crate) held: bool,
    /// The safety state that carried out the last request, for the answers to requests that
    /// change nothing.
    confirmed: Option<SafetyState>,
    /// Sent to the watchdog, waiting for its state.
    pending: Option<Pending>,
    waiting: VecDeque<(AdminRequest, bool)>,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    request: AdminRequest,
    hold: bool,
    sent_ns: u64,
    deadline: Instant,
}

/// True when `state` carries out a hold (`hold`) or a release sent at `sent_ns`.
fn confirms(state: &SafetyState, hold: bool, sent_ns: u64) -> bool {
    state.stamp_ns >= sent_ns && (state.held != 0) == hold && (!hold || state.stopped != 0)
}

/// What the robot does after a confirmed resume.
fn after_resume(state: &SafetyState) -> String {
    match SafetyReason::from_u32(state.reason) {
        _ if state.stopped == 0 => "resumed: the robot drives again".to_string(),
        SafetyReason::OperatorStop => {
            "resumed: the robot drives again with the next fresh sample".to_string()
        }
        reason => format!("resumed, but the robot stays in the set's own safe stop ({reason:?})"),
    }
}

fn reply(
    request: &AdminRequest,
    ok: bool,
    changed: bool,
    state: Option<&SafetyState>,
    message: &str,
) -> AdminReply {
    let mut reply = AdminReply {
        id: request.id,
        stamp_ns: monotonic_ns(),
        generation: 0,
        handover_ns: 0,
        safety_seq: state.map_or(0, |s| s.seq),
        safety_stamp_ns: state.map_or(0, |s| s.stamp_ns),
        ok: ok as u32,
        mode: 0,
        message_len: 0,
        changed: changed as u32,
        message: [0; MAX_MESSAGE],
    };
    reply.message_len = put_str(&mut reply.message, message);
    reply
}

impl ServiceSet {
    /// True while the operator's stop holds the robot.
    pub fn held(&self) -> bool {
        self.operator.held
    }

    /// An operator's stop (`hold`) or resume from a tool: carried out now, or after the
    /// requests before it.
    pub(crate) fn handle_operator(&mut self, request: &AdminRequest, hold: bool) {
        self.operator.waiting.push_back((*request, hold));
        self.next_operator_request();
    }

    fn next_operator_request(&mut self) {
        while self.operator.pending.is_none() {
            let Some((request, hold)) = self.operator.waiting.pop_front() else {
                return;
            };
            let verb = if hold { "stop" } else { "resume" };
            if !self.started {
                let message = format!("cannot {verb}: the run has not started yet");
                self.send_reply(reply(&request, false, false, None, &message));
                continue;
            }
            // A stop or resume that timed out is sent again: its answer must be the
            // watchdog's.
            let carried_out = match self.operator.confirmed {
                Some(state) => (state.held != 0) == hold,
                None => !hold,
            };
            if hold == self.operator.held && carried_out {
                let state = self
                    .operator
                    .confirmed
                    .or_else(|| self.ports.as_ref()?.safety.latest().copied());
                let message = if hold {
                    "already stopped: held until resume"
                } else {
                    "not stopped by the operator: nothing to resume"
                };
                self.send_reply(reply(&request, true, false, state.as_ref(), message));
                continue;
            }
            self.operator.held = hold;
            self.operator.confirmed = None;
            let sent_ns = monotonic_ns();
            let kind = if hold {
                ControlKind::Hold
            } else {
                ControlKind::Release
            };
            self.ports().send_control(kind);
            tracing::warn!(
                request = request.id,
                "operator's {verb}: sent to the watchdog"
            );
            self.operator.pending = Some(Pending {
                request,
                hold,
                sent_ns,
                deadline: Instant::now() + CONFIRM_WITHIN,
            });
        }
    }

    /// Answers the pending stop or resume once the watchdog's state carries it out (call
    /// after the taps were polled), or refuses it at its deadline; the hold asked for stays.
    pub(crate) fn finish_operator(&mut self) {
        let Some(pending) = self.operator.pending else {
            return;
        };
        let latest = self.ports.as_ref().and_then(|p| p.safety.latest().copied());
        let verb = if pending.hold { "stop" } else { "resume" };
        match latest {
            Some(state) if confirms(&state, pending.hold, pending.sent_ns) => {
                let message = if pending.hold {
                    "stopped: the watchdog holds a safe stop until resume".to_string()
                } else {
                    after_resume(&state)
                };
                tracing::warn!(
                    request = pending.request.id,
                    seq = state.seq,
                    "operator's {verb} carried out"
                );
                self.operator.confirmed = Some(state);
                self.send_reply(reply(&pending.request, true, true, Some(&state), &message));
            }
            _ if Instant::now() > pending.deadline => {
                let what = if pending.hold {
                    "the stop stays requested: a respawned watchdog starts held"
                } else {
                    "the resume stays requested"
                };
                let message = format!(
                    "the watchdog did not carry out the {verb} within {} ms (its last safety state: {}); {what}",
                    CONFIRM_WITHIN.as_millis(),
                    latest.map_or("none".to_string(), |s| format!(
                        "seq {}, {}",
                        s.seq,
                        if s.stopped != 0 { "stopped" } else { "clear" }
                    ))
                );
                tracing::error!("{message}");
                self.send_reply(reply(
                    &pending.request,
                    false,
                    true,
                    latest.as_ref(),
                    &message,
                ));
            }
            _ => return,
        }
        self.operator.pending = None;
        self.next_operator_request();
    }

    /// The watchdog reported ready after a respawn: it is told the hold again (it started
    /// held, but a stop sent while it was starting may have missed it).
    pub(crate) fn hold_again_after_respawn(&mut self) {
        if self.operator.held {
            self.ports().send_control(ControlKind::Hold);
        }
    }

    /// Requests the set cannot carry out any more (it is shutting down) are refused.
    pub(crate) fn refuse_operator_requests(&mut self) {
        let pending = self.operator.pending.take().map(|p| p.request);
        let waiting = self.operator.waiting.drain(..).map(|(r, _)| r);
        let requests: Vec<AdminRequest> = pending.into_iter().chain(waiting).collect();
        for request in requests {
            self.send_reply(reply(
                &request,
                false,
                false,
                None,
                "the set is shutting down",
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(stamp_ns: u64, stopped: bool, reason: SafetyReason, held: bool) -> SafetyState {
        SafetyState {
            seq: 7,
            stamp_ns,
            last_sample_seq: 0,
            safe_stops: 0,
            stopped: stopped as u32,
            reason: reason as u32,
            detail: 0,
            held: held as u32,
        }
    }

    #[test]
    fn only_a_held_stop_published_after_the_request_confirms_a_stop() {
        let held = state(100, true, SafetyReason::OperatorStop, true);
        assert!(confirms(&held, true, 100));
        assert!(!confirms(&held, true, 101), "published before the request");
        let other = state(200, true, SafetyReason::SampleStale, false);
        assert!(
            !confirms(&other, true, 100),
            "a stop of the set's own is not the hold"
        );
        assert!(
            confirms(&other, false, 100),
            "a resume confirms whatever else stops"
        );
        assert!(!confirms(&held, false, 100));
    }

    #[test]
    fn a_resume_says_whether_the_robot_drives_again() {
        let clear = state(1, false, SafetyReason::Clear, false);
        assert!(after_resume(&clear).contains("drives again"));
        let dead = state(1, true, SafetyReason::ServiceDead, false);
        assert!(after_resume(&dead).contains("stays in the set's own safe stop (ServiceDead)"));
    }
}
