//! actuator-service logic: action → motor command, generation fencing, stops.
//!
//! Hot path ([`Actuator::on_action`]): no heap allocation. The process around it is
//! [`service`].

pub mod service;

use phototaxis_types::config::{ActuatorConfig, MAX_IN_FLIGHT};
use phototaxis_types::payloads::actuator_to_bridge::{
    MOTOR_NO_ACTION, MOTOR_SAFE_STOP, MOTOR_STOP,
};
use phototaxis_types::payloads::learner_to_actuator::ACTION_COUNT;
use phototaxis_types::payloads::{Action, MotorCommand};

#[derive(Debug)]
pub struct Actuator {
    /// Wheel speeds (cm/s) per action.
    speeds: [[f64; 2]; ACTION_COUNT],
    action_ms: u32,
    validity_ns: u64,
    highest_generation: u64,
    safe_stop: bool,
    /// Sequence number and action of the last accepted action, per lane (the runs in flight
    /// number their frames `lane + k * lanes`).
    last: [Option<(u64, u32)>; MAX_IN_FLIGHT as usize],
    lanes: u64,
    pub counters: ActionCounters,
}

/// What the actuator saw of the action stream: the evidence that every sample was answered
/// by exactly one learner.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ActionCounters {
    /// Actions acted on.
    pub accepted: u64,
    /// Actions dropped because a newer learner generation is active.
    pub fenced: u64,
    /// The same sample answered again with the same action (a repeated frame, answered by
    /// the learner or by its successor from the handed-over state).
    pub repeats: u64,
    /// The same sample answered with two different actions: two learners decided on it.
    pub duplicates: u64,
    /// Samples skipped between two accepted actions.
    pub gaps: u64,
    pub highest_generation: u64,
}

impl Actuator {
    pub fn new(config: &ActuatorConfig, validity_ms: u64) -> Self {
        let seconds = config.action_ms as f64 / 1000.0;
        let max = config.max_wheel_speed_cm_s;
        let speeds = config.wheel_travel_cm.map(|[l, r]| {
            [
                (l / seconds).clamp(-max, max),
                (r / seconds).clamp(-max, max),
            ]
        });
        Self {
            speeds,
            action_ms: config.action_ms as u32,
            validity_ns: validity_ms * 1_000_000,
            highest_generation: 0,
            safe_stop: false,
            last: [None; MAX_IN_FLIGHT as usize],
            lanes: 1,
            counters: ActionCounters::default(),
        }
    }

    /// The same actuator for a set with `lanes` runs in flight.
    pub fn with_lanes(self, lanes: usize) -> Self {
        Self {
            lanes: lanes as u64,
            ..self
        }
    }

    pub fn set_safe_stop(&mut self, stop: bool) {
        self.safe_stop = stop;
    }

    pub fn safe_stop(&self) -> bool {
        self.safe_stop
    }

    pub fn highest_generation(&self) -> u64 {
        self.highest_generation
    }

    /// The motor command answering `action`, or `None` when its generation is stale.
    pub fn on_action(&mut self, action: &Action, now_ns: u64) -> Option<MotorCommand> {
        if action.generation < self.highest_generation {
            self.counters.fenced += 1;
            return None;
        }
        self.highest_generation = action.generation;
        let c = &mut self.counters;
        c.accepted += 1;
        c.highest_generation = action.generation;
        let last = &mut self.last[(action.seq % self.lanes) as usize];
        let stride = self.lanes;
        match *last {
            Some((seq, chosen)) if action.seq == seq => {
                if chosen == action.action {
                    c.repeats += 1;
                } else {
                    c.duplicates += 1;
                }
            }
            Some((seq, _)) if action.seq > seq + stride => {
                c.gaps += (action.seq - seq) / stride - 1
            }
            _ => {}
        }
        *last = Some((action.seq, action.action));
        let index = action.action as usize;
        if self.safe_stop {
            return Some(self.stop(action.seq, now_ns, MOTOR_SAFE_STOP));
        }
        if index >= ACTION_COUNT {
            return Some(self.stop(action.seq, now_ns, 0));
        }
        Some(MotorCommand {
            seq: action.seq,
            stamp_ns: now_ns,
            deadline_ns: now_ns + self.validity_ns,
            generation: action.generation,
            sample_stamp_ns: action.sample_stamp_ns,
            action_stamp_ns: action.stamp_ns,
            wheel_speed: self.speeds[index],
            duration_ms: self.action_ms,
            flags: 0,
        })
    }

    /// A stop command for frame `seq`; `reason` is a `MOTOR_*` bit.
    pub fn stop(&self, seq: u64, now_ns: u64, reason: u32) -> MotorCommand {
        MotorCommand {
            seq,
            stamp_ns: now_ns,
            deadline_ns: now_ns + self.validity_ns,
            generation: self.highest_generation,
            sample_stamp_ns: 0,
            action_stamp_ns: 0,
            wheel_speed: [0.0, 0.0],
            duration_ms: self.action_ms,
            flags: MOTOR_STOP | reason,
        }
    }

    /// The stop sent when no fresh action arrived in time.
    pub fn no_action_stop(&self, seq: u64, now_ns: u64) -> MotorCommand {
        self.stop(seq, now_ns, MOTOR_NO_ACTION)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phototaxis_types::payloads::learner_to_actuator::ACTION_STOP;

    fn action(seq: u64, generation: u64, action: u32) -> Action {
        Action {
            seq,
            stamp_ns: 0,
            sample_stamp_ns: 0,
            generation,
            action,
            flags: 0,
        }
    }

    #[test]
    fn actions_map_to_the_configured_wheel_speeds() {
        let mut a = Actuator::new(&ActuatorConfig::default(), 900);
        let forward = a.on_action(&action(1, 1, 0), 100).unwrap();
        assert!((forward.wheel_speed[0] - 5.0 / 0.45).abs() < 1e-9);
        assert_eq!(forward.seq, 1);
        assert_eq!(forward.deadline_ns, 100 + 900_000_000);
        let spin = a.on_action(&action(2, 1, 3), 0).unwrap();
        assert!(spin.wheel_speed[0] < 0.0 && spin.wheel_speed[1] > 0.0);
    }

    #[test]
    fn speeds_are_clamped() {
        let config = ActuatorConfig {
            max_wheel_speed_cm_s: 10.0,
            ..ActuatorConfig::default()
        };
        let mut a = Actuator::new(&config, 900);
        let c = a.on_action(&action(1, 1, 0), 0).unwrap();
        assert_eq!(c.wheel_speed, [10.0, 10.0]);
    }

    #[test]
    fn stale_generation_is_fenced() {
        let mut a = Actuator::new(&ActuatorConfig::default(), 900);
        assert!(a.on_action(&action(1, 2, 0), 0).is_some());
        assert!(
            a.on_action(&action(2, 1, 0), 0).is_none(),
            "generation 1 after 2"
        );
        assert_eq!(a.counters.fenced, 1);
        assert!(a.on_action(&action(2, 3, 0), 0).is_some());
    }

    #[test]
    fn safe_stop_and_stop_action_stop_the_motors() {
        let mut a = Actuator::new(&ActuatorConfig::default(), 900);
        assert!(a
            .on_action(&action(1, 1, ACTION_STOP), 0)
            .unwrap()
            .is_stop());
        a.set_safe_stop(true);
        let c = a.on_action(&action(2, 1, 0), 0).unwrap();
        assert!(c.is_stop() && c.flags & MOTOR_SAFE_STOP != 0);
        assert_eq!(c.wheel_speed, [0.0, 0.0]);
    }

    #[test]
    fn counters_tell_repeats_duplicates_and_gaps_apart() {
        let mut a = Actuator::new(&ActuatorConfig::default(), 900);
        let answers = [
            (0, 1, 0),
            (1, 1, 2),
            (1, 1, 2),
            (2, 1, 0),
            (2, 2, 3),
            (5, 2, 0),
        ];
        for (seq, generation, chosen) in answers {
            a.on_action(&action(seq, generation, chosen), 0);
        }
        let c = a.counters;
        assert_eq!((c.accepted, c.repeats, c.duplicates, c.gaps), (6, 1, 1, 2));
    }
}
