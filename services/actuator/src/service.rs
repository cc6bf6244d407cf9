//! actuator-service as a [`Service`]: actions in, motor commands out. Obeys only the
//! highest learner generation, stops on the watchdog's safe stop and when no fresh action
//! arrives in time (the no-action timeout). Waits as `ipc.wait` says, and at most until the
//! no-action timeout's deadline; allocates nothing per action.

use std::time::{Duration, Instant};

use phototaxis_runtime::ipc::{Inbox, IpcError, Outbox, RobotIpc, Wakeable};
use phototaxis_runtime::process::{ServiceArgs, ServiceProcess};
use phototaxis_runtime::service::{next_after, NoArgs, Service};
use phototaxis_runtime::wait::{LoopEnd, Next, Ticks};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::config::{Clock, RobotConfig};
use phototaxis_types::payloads::actuator_to_bridge::MOTOR_SAFE_STOP;
use phototaxis_types::payloads::{Action, ControlCommand, MotorCommand, SafetyReason, SafetyState};
use phototaxis_types::Role;

use crate::Actuator;

/// How far past the no-action timeout its deadline lies, so the stop's strict "older than
/// the timeout" holds when the loop wakes on time.
const DEADLINE_MARGIN_NS: u64 = 200_000;

/// What the actuator receives and sends.
#[derive(Debug)]
pub struct ActuatorPorts {
    pub actions: Inbox<Action>,
    pub safety: Inbox<SafetyState>,
    pub control: Inbox<ControlCommand>,
    pub motors: Outbox<MotorCommand>,
}

/// The actuator of one set: the action mapping and fencing ([`Actuator`]), the safe stop
/// and the no-action timeout.
#[derive(Debug)]
pub struct ActuatorService {
    pub actuator: Actuator,
    timeout_ms: u64,
    /// The last action driven: its sequence number and when it arrived.
    last_action: Option<(u64, u64)>,
    stopped_for_no_action: bool,
    /// The reason of the newest safety state.
    reason: SafetyReason,
}

impl ActuatorService {
    /// The no-action timeout is `action_timeout_ms` in real time and the lockstep stale
    /// deadline in lockstep.
    pub fn from_config(config: &RobotConfig) -> Self {
        let timeout_ms = match config.run.clock {
            Clock::Realtime => config.action_timeout_ms(),
            Clock::Lockstep => config.watchdog.lockstep_stale_ms,
        };
        Self {
            actuator: Actuator::new(&config.actuator, config.command_validity_ms())
                .with_lanes(config.run.lanes()),
            timeout_ms,
            last_action: None,
            stopped_for_no_action: false,
            reason: SafetyReason::Clear,
        }
    }

    /// When the no-action stop is due if no action comes first: just past the timeout after
    /// the last action's arrival (none while stopped for no action, or before any action).
    /// The loop sleeps until then instead of ticking, so actions arriving every period
    /// cost the actuator one wake-up each and nothing more.
    pub fn no_action_deadline(&self, now_ns: u64) -> Option<Instant> {
        let (_, arrived) = self.last_action?;
        if self.stopped_for_no_action {
            return None;
        }
        let due_ns = arrived + self.timeout_ms * 1_000_000 + DEADLINE_MARGIN_NS;
        Some(Instant::now() + Duration::from_nanos(due_ns.saturating_sub(now_ns)))
    }

    fn last_seq(&self) -> u64 {
        self.last_action.map_or(0, |(seq, _)| seq)
    }

    /// A safety state from the watchdog.
    pub fn on_safety(&mut self, state: &SafetyState) {
        self.actuator.set_safe_stop(state.stopped != 0);
        self.reason = SafetyReason::from_u32(state.reason);
    }

    /// The stop to send when the safety states just handled stopped the motors
    /// (`was_stopped`: the safe stop before them).
    pub fn stop_if_newly_stopped(&self, was_stopped: bool, now_ns: u64) -> Option<MotorCommand> {
        if !self.actuator.safe_stop() || was_stopped {
            return None;
        }
        if self.reason == SafetyReason::NotRunning {
            tracing::info!("watchdog ended: motors stopped");
        } else {
            tracing::warn!(reason = ?self.reason, "safe stop: motors stopped");
        }
        Some(self.actuator.stop(self.last_seq(), now_ns, MOTOR_SAFE_STOP))
    }

    /// The command for `action` (none when it is fenced or stale), which arrived at
    /// `arrived_ns`; `now_ns` stamps the command.
    pub fn on_action(
        &mut self,
        action: &Action,
        arrived_ns: u64,
        now_ns: u64,
    ) -> Option<MotorCommand> {
        let command = self.actuator.on_action(action, now_ns)?;
        self.last_action = Some((action.seq, arrived_ns));
        self.stopped_for_no_action = false;
        Some(command)
    }

    /// The stop once no fresh action arrived within the timeout (sent once per silence).
    pub fn no_action_stop(&mut self, now_ns: u64) -> Option<MotorCommand> {
        let (seq, arrived) = self.last_action?;
        if self.stopped_for_no_action
            || now_ns.saturating_sub(arrived) <= self.timeout_ms * 1_000_000
        {
            return None;
        }
        tracing::warn!(
            seq,
            "no fresh action in {} ms: motors stopped",
            self.timeout_ms
        );
        self.stopped_for_no_action = true;
        Some(self.actuator.no_action_stop(seq, now_ns))
    }

    /// The stop sent when the actuator ends.
    pub fn final_stop(&self, now_ns: u64) -> MotorCommand {
        self.actuator.stop(self.last_seq(), now_ns, 0)
    }
}

impl Service for ActuatorService {
    const ROLE: Role = Role::Actuator;
    const ABOUT: &'static str =
        "phototaxis actuator-service: maps actions to motor commands, fenced and stoppable";
    type Args = NoArgs;
    type Ports = ActuatorPorts;

    fn open(ipc: &RobotIpc) -> Result<ActuatorPorts, IpcError> {
        Ok(ActuatorPorts {
            actions: ipc.inbox()?,
            safety: ipc.inbox()?,
            control: ipc.inbox()?,
            motors: ipc.outbox()?,
        })
    }

    fn inboxes(ports: &ActuatorPorts) -> Vec<&dyn Wakeable> {
        vec![&ports.actions, &ports.safety, &ports.control]
    }

    fn new(process: &mut ServiceProcess, _: &ServiceArgs, _: &NoArgs, _: &ActuatorPorts) -> Self {
        Self::from_config(&process.config)
    }

    fn ticks(&self) -> Ticks {
        Ticks::Never
    }

    fn on_wake(&mut self, _: &mut ServiceProcess, ports: &ActuatorPorts, _ticked: bool) -> Next {
        let stop = match ports.control.stop_requested() {
            Ok(stop) => stop,
            Err(e) => return Next::End(LoopEnd::Failed(e.to_string())),
        };
        let was_stopped = self.actuator.safe_stop();
        if let Err(e) = ports.safety.drain(|s| self.on_safety(s)) {
            return Next::End(LoopEnd::Failed(e.to_string()));
        }
        let now = monotonic_ns();
        let mut sent = match self.stop_if_newly_stopped(was_stopped, now) {
            Some(command) => ports.motors.send(command),
            None => Ok(()),
        };
        let drained = ports.actions.drain(|action| {
            if sent.is_err() {
                return;
            }
            if let Some(command) = self.on_action(action, now, monotonic_ns()) {
                sent = ports.motors.send(command);
            }
        });
        if sent.is_ok() {
            if let Some(command) = self.no_action_stop(now) {
                sent = ports.motors.send(command);
            }
        }
        match next_after(drained.err().or(sent.err()), stop) {
            Next::Wait => self
                .no_action_deadline(monotonic_ns())
                .map_or(Next::Wait, Next::WaitUntil),
            next => next,
        }
    }

    fn finish(&mut self, process: &ServiceProcess, ports: &ActuatorPorts, _: &LoopEnd) {
        let _ = ports.motors.send(self.final_stop(monotonic_ns()));
        let path = process.run_dir().join("actuator-counters.toml");
        if let Err(e) = phototaxis_runtime::resume::write(&path, &self.actuator.counters) {
            tracing::warn!("cannot write {}: {e}", path.display());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phototaxis_types::config::Clock;

    fn action(seq: u64) -> Action {
        Action {
            seq,
            stamp_ns: 0,
            sample_stamp_ns: 0,
            generation: 1,
            action: 0,
            flags: 0,
        }
    }

    fn safety(stopped: bool, reason: SafetyReason) -> SafetyState {
        SafetyState {
            seq: 1,
            stamp_ns: 0,
            last_sample_seq: 0,
            safe_stops: 0,
            stopped: stopped as u32,
            reason: reason as u32,
            detail: 0,
            held: 0,
        }
    }

    fn realtime() -> RobotConfig {
        let mut config = RobotConfig::default();
        config.run.clock = Clock::Realtime;
        config.run.period_ms = 20.0;
        config
    }

    #[test]
    fn no_fresh_action_within_the_timeout_stops_the_motors_once() {
        let config = realtime();
        let timeout_ns = config.action_timeout_ms() * 1_000_000;
        let mut a = ActuatorService::from_config(&config);
        assert!(
            a.no_action_stop(10 * timeout_ns).is_none(),
            "nothing driven yet"
        );
        assert!(a.on_action(&action(7), 1_000, 1_000).is_some());
        assert!(
            a.no_action_stop(1_000 + timeout_ns).is_none(),
            "not past it yet"
        );
        let stop = a
            .no_action_stop(1_001 + timeout_ns)
            .expect("past the timeout");
        assert_eq!((stop.seq, stop.wheel_speed), (7, [0.0, 0.0]));
        assert!(
            a.no_action_stop(2 * timeout_ns).is_none(),
            "once per silence"
        );
        assert!(a.on_action(&action(8), 3 * timeout_ns, 0).is_some());
        assert!(
            a.no_action_stop(5 * timeout_ns).is_some(),
            "again after the next"
        );
    }

    #[test]
    fn a_safe_stop_sends_one_stop_and_holds_the_motors_until_lifted() {
        let mut a = ActuatorService::from_config(&realtime());
        assert!(a.on_action(&action(3), 0, 0).is_some());
        let was = a.actuator.safe_stop();
        a.on_safety(&safety(true, SafetyReason::SampleStale));
        let stop = a.stop_if_newly_stopped(was, 5).expect("newly stopped");
        assert_eq!((stop.seq, stop.wheel_speed), (3, [0.0, 0.0]));
        let was = a.actuator.safe_stop();
        a.on_safety(&safety(true, SafetyReason::SampleStale));
        assert!(a.stop_if_newly_stopped(was, 6).is_none(), "already stopped");
        let held = a.on_action(&action(4), 7, 7).expect("answered with a stop");
        assert_eq!(
            held.wheel_speed,
            [0.0, 0.0],
            "nothing driven during a safe stop"
        );
        a.on_safety(&safety(false, SafetyReason::Clear));
        let driven = a.on_action(&action(5), 8, 8).expect("driven again");
        assert_ne!(driven.wheel_speed, [0.0, 0.0]);
    }
}
