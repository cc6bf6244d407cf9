//! The bridge's step logic over the simulated world, shared by the `sim-bridge` process and
//! the in-process path: what happens between frame n and frame n+1.
//!
//! Hot path ([`SimStepper::next_frame`]): no heap allocation.

use phototaxis_types::config::WorldConfig;
use phototaxis_types::payloads::bridge_to_sensor::{
    FRAME_IDLE, FRAME_OUT_OF_BOUNDS, FRAME_PLACED, FRAME_TOUCH_FRONT, FRAME_TOUCH_REAR,
};
use phototaxis_types::payloads::{EpisodeEvent, MotorCommand, RawFrame, Verdict};

use crate::world::World;

#[derive(Debug)]
pub struct SimStepper {
    world: World,
    seq: u64,
    episode: u32,
    run: u32,
    /// How far apart its frames are numbered: the bridge's lanes, each numbering its frames
    /// `lane + k * lanes`, so that frame numbers are unique across the runs in flight.
    stride: u64,
    /// The number of its first frame: its lane.
    first_seq: u64,
}

impl SimStepper {
    pub fn new(config: WorldConfig, seed: u64) -> Self {
        Self {
            world: World::new(config, seed),
            seq: 0,
            episode: 1,
            run: 0,
            stride: 1,
            first_seq: 0,
        }
    }

    /// The stepper of lane `lane` of `lanes`: its first run is run `lane` (the world must be
    /// seeded for it), its frames are numbered `lane + k * lanes`.
    pub fn in_lane(self, lane: u32, lanes: u32) -> Self {
        Self {
            run: lane,
            stride: lanes.into(),
            first_seq: lane.into(),
            ..self
        }
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// Sequence number of the last frame produced.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Continues from the last frame a previous bridge published: the robot stands where
    /// that frame says, at that step and episode. Returns the frame to publish again.
    pub fn resume(&mut self, last: &RawFrame) -> RawFrame {
        let [x, y, heading_deg] = last.pose;
        if x.is_finite() && y.is_finite() && heading_deg.is_finite() {
            self.world
                .set_pose(crate::world::Pose { x, y, heading_deg });
        }
        self.seq = last.seq;
        self.episode = last.episode;
        self.run = last.run;
        self.move_lamp_for_episode();
        *last
    }

    /// The first frame (0, or its lane in a bridge of several): the robot placed at the start
    /// of episode 1.
    pub fn first_frame(&mut self, now_ns: u64) -> RawFrame {
        self.seq = self.first_seq;
        self.episode = 1;
        self.world.place_at_start();
        self.frame(FRAME_PLACED, now_ns)
    }

    /// The first frame of run `run` of the set: a fresh world seeded `seed`, the robot
    /// placed at the start of episode 1; the step number counts on.
    pub fn start_run(&mut self, run: u32, seed: u64, now_ns: u64) -> RawFrame {
        self.world = World::new(self.world.config().clone(), seed);
        self.run = run;
        self.episode = 1;
        self.seq += self.stride;
        self.world.place_at_start();
        self.frame(FRAME_PLACED, now_ns)
    }

    /// The frame after the current one: place the robot if the verdict says so, else drive the
    /// motor command if there is one to drive (`None` or a stop leaves the robot idle).
    pub fn next_frame(
        &mut self,
        verdict: &EpisodeEvent,
        motor: Option<&MotorCommand>,
        now_ns: u64,
    ) -> RawFrame {
        let flags = if Verdict::from_u32(verdict.verdict).is_some_and(Verdict::places_robot) {
            self.world.place_at_start();
            FRAME_PLACED
        } else {
            match motor {
                Some(command) if !command.is_stop() => {
                    let seconds = command.duration_ms as f64 / 1000.0;
                    self.world.drive([
                        command.wheel_speed[0] * seconds,
                        command.wheel_speed[1] * seconds,
                    ]);
                    0
                }
                _ => FRAME_IDLE,
            }
        };
        self.episode = verdict.next_episode;
        self.move_lamp_for_episode();
        self.seq += self.stride;
        self.frame(flags, now_ns)
    }

    /// A frame at the current state where nothing was executed (real-time mode without a
    /// command or a verdict in time).
    pub fn idle_frame(&mut self, now_ns: u64) -> RawFrame {
        self.seq += self.stride;
        self.frame(FRAME_IDLE, now_ns)
    }

    /// The configured lamp move takes effect from its episode on.
    fn move_lamp_for_episode(&mut self) {
        if let Some(m) = self.world.config().lamp_moves {
            if self.episode >= m.from_episode && self.world.lamp() != m.position {
                self.world.set_lamp(m.position);
            }
        }
    }

    fn frame(&mut self, mut flags: u32, now_ns: u64) -> RawFrame {
        let light = self.world.scan();
        let contact = self.world.contact();
        if contact.touch_front {
            flags |= FRAME_TOUCH_FRONT;
        }
        if contact.touch_rear {
            flags |= FRAME_TOUCH_REAR;
        }
        if contact.out_of_bounds {
            flags |= FRAME_OUT_OF_BOUNDS;
        }
        let pose = self.world.pose();
        RawFrame {
            seq: self.seq,
            stamp_ns: now_ns,
            light,
            pose: [pose.x, pose.y, pose.heading_deg],
            episode: self.episode,
            flags,
            run: self.run,
            reserved: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phototaxis_types::config::LampMove;

    fn verdict(seq: u64, verdict: Verdict, next_episode: u32) -> EpisodeEvent {
        EpisodeEvent {
            seq,
            stamp_ns: 0,
            episode: next_episode.saturating_sub(1).max(1),
            next_episode,
            verdict: verdict as u32,
            steps: 0,
            resets: 0,
            flags: 0,
            idle_steps: 0,
            safe_stops: 0,
            run: 0,
            reserved: 0,
        }
    }

    #[test]
    fn the_lamp_moves_from_its_episode_on_and_a_resumed_bridge_knows() {
        let config = WorldConfig {
            lamp_moves: Some(LampMove {
                from_episode: 3,
                position: [80.0, 30.0],
            }),
            ..WorldConfig::default()
        };
        let mut s = SimStepper::new(config.clone(), 1);
        let first = s.first_frame(0);
        assert_eq!(s.world().lamp(), [121.0, 0.0]);
        s.next_frame(&verdict(first.seq, Verdict::Goal, 2), None, 0);
        assert_eq!(s.world().lamp(), [121.0, 0.0], "episode 2");
        let frame = s.next_frame(&verdict(1, Verdict::Goal, 3), None, 0);
        assert_eq!(s.world().lamp(), [80.0, 30.0], "episode 3");
        let mut resumed = SimStepper::new(config, 2);
        resumed.resume(&frame);
        assert_eq!(resumed.world().lamp(), [80.0, 30.0]);
    }
}
