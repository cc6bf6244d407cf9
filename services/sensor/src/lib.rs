//! sensor-service logic: validate raw frames, calibrate, inject configured faults.
//!
//! Hot path ([`SensorPipeline::process`]): no heap allocation. The process around it is
//! [`service`].

pub mod service;

use phototaxis_types::config::SensorConfig;
use phototaxis_types::payloads::sensor_to_services::{
    SAMPLE_FAULT_ACTIVE, SAMPLE_INVALID_ANY, SAMPLE_INVALID_LEFT, SAMPLE_STALE,
};
use phototaxis_types::payloads::{RawFrame, SensorSample};

#[derive(Debug)]
pub struct SensorPipeline {
    config: SensorConfig,
    /// Frames older than this on arrival are stale; 0 = no staleness check (lockstep).
    stale_ns: u64,
    last_raw: [f64; 3],
    repeats: [u32; 3],
    /// The run of the last frame: a new run starts the stuck detection afresh.
    run: u32,
    /// Counts of frames with an invalid channel and of stale frames.
    pub invalid_frames: u64,
    pub stale_frames: u64,
}

impl SensorPipeline {
    pub fn new(config: SensorConfig, stale_ms: u64) -> Self {
        Self {
            config,
            stale_ns: stale_ms * 1_000_000,
            last_raw: [f64::NAN; 3],
            repeats: [0; 3],
            run: 0,
            invalid_frames: 0,
            stale_frames: 0,
        }
    }

    /// Turns one raw frame into a sample; `now_ns` is the arrival time.
    pub fn process(&mut self, frame: &RawFrame, now_ns: u64) -> SensorSample {
        if frame.run != self.run {
            self.run = frame.run;
            (self.last_raw, self.repeats) = ([f64::NAN; 3], [0; 3]);
        }
        let c = &self.config;
        let mut flags = frame.flags & 0xFFFF;
        let mut readings = [f64::NAN; 3];
        for (i, reading) in readings.iter_mut().enumerate() {
            let raw = frame.light[i];
            // Exact repetition of a noisy reading is what a stuck channel looks like.
            if raw == self.last_raw[i] {
                self.repeats[i] = self.repeats[i].saturating_add(1);
            } else {
                self.repeats[i] = 1;
                self.last_raw[i] = raw;
            }
            let calibrated = raw * c.gain[i] + c.offset[i];
            let valid = raw.is_finite()
                && calibrated.is_finite()
                && (c.valid_min..=c.valid_max).contains(&calibrated)
                && self.repeats[i] < c.stuck_limit;
            if valid {
                *reading = calibrated;
            } else {
                flags |= SAMPLE_INVALID_LEFT << i;
            }
        }
        if flags & SAMPLE_INVALID_ANY != 0 {
            self.invalid_frames += 1;
        }
        if self.stale_ns > 0 && now_ns.saturating_sub(frame.stamp_ns) > self.stale_ns {
            flags |= SAMPLE_STALE;
            self.stale_frames += 1;
        }
        let mut inputs = readings;
        for fault in &c.faults {
            if frame.episode >= fault.from_episode {
                inputs[fault.channel.index()] *= fault.gain;
                flags |= SAMPLE_FAULT_ACTIVE;
            }
        }
        SensorSample {
            seq: frame.seq,
            stamp_ns: now_ns,
            frame_stamp_ns: frame.stamp_ns,
            readings,
            inputs,
            episode: frame.episode,
            flags,
            run: frame.run,
            reserved: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phototaxis_types::config::{Channel, FaultConfig};
    use phototaxis_types::payloads::sensor_to_services::{
        SAMPLE_INVALID_FORWARD, SAMPLE_INVALID_RIGHT,
    };

    fn frame(seq: u64, light: [f64; 3], episode: u32) -> RawFrame {
        RawFrame {
            seq,
            stamp_ns: 1_000,
            light,
            pose: [0.0; 3],
            episode,
            flags: 0,
            run: 0,
            reserved: 0,
        }
    }

    fn pipeline() -> SensorPipeline {
        SensorPipeline::new(SensorConfig::default(), 0)
    }

    #[test]
    fn healthy_frame_passes_unchanged() {
        let s = pipeline().process(&frame(5, [58.0, 60.0, 61.0], 1), 2_000);
        assert!(s.is_valid());
        assert_eq!(s.seq, 5);
        assert_eq!(s.readings, [58.0, 60.0, 61.0]);
        assert_eq!(s.inputs, s.readings);
    }

    #[test]
    fn nan_is_flagged_and_never_valid() {
        let s = pipeline().process(&frame(0, [f64::NAN, 60.0, 60.0], 1), 0);
        assert!(!s.is_valid());
        assert_ne!(s.flags & SAMPLE_INVALID_LEFT, 0);
        assert!(s.readings[0].is_nan());
    }

    #[test]
    fn infinity_is_flagged() {
        let s = pipeline().process(&frame(0, [60.0, f64::INFINITY, 60.0], 1), 0);
        assert!(!s.is_valid());
        assert_ne!(s.flags & SAMPLE_INVALID_FORWARD, 0);
    }

    #[test]
    fn out_of_range_is_flagged() {
        let mut p = pipeline();
        let high = p.process(&frame(0, [60.0, 60.0, 100.5], 1), 0);
        assert_ne!(high.flags & SAMPLE_INVALID_RIGHT, 0);
        let low = p.process(&frame(1, [-1.0, 60.0, 60.0], 1), 0);
        assert_ne!(low.flags & SAMPLE_INVALID_LEFT, 0);
        assert_eq!(p.invalid_frames, 2);
    }

    #[test]
    fn stuck_channel_is_flagged_after_the_limit() {
        let mut p = SensorPipeline::new(
            SensorConfig {
                stuck_limit: 4,
                ..SensorConfig::default()
            },
            0,
        );
        let mut flags = Vec::new();
        for seq in 0..6 {
            let s = p.process(
                &frame(seq, [60.0, 50.0 + seq as f64, 60.0 - seq as f64], 1),
                0,
            );
            flags.push(s.flags & SAMPLE_INVALID_LEFT != 0);
        }
        assert_eq!(flags, vec![false, false, false, true, true, true]);
        // A changing value clears it.
        let s = p.process(&frame(7, [61.0, 40.0, 41.0], 1), 0);
        assert!(s.is_valid());
    }

    #[test]
    fn calibration_applies_gain_and_offset() {
        let config = SensorConfig {
            gain: [2.0, 1.0, 1.0],
            offset: [-10.0, 0.0, 1.0],
            ..SensorConfig::default()
        };
        let s = SensorPipeline::new(config, 0).process(&frame(0, [30.0, 60.0, 60.0], 1), 0);
        assert_eq!(s.readings, [50.0, 60.0, 61.0]);
    }

    #[test]
    fn fault_applies_from_its_episode_to_inputs_only() {
        let config = SensorConfig {
            faults: vec![FaultConfig {
                channel: Channel::Left,
                gain: 0.1,
                from_episode: 4,
            }],
            ..SensorConfig::default()
        };
        let mut p = SensorPipeline::new(config, 0);
        let before = p.process(&frame(0, [60.0, 61.0, 62.0], 3), 0);
        assert_eq!(before.inputs, [60.0, 61.0, 62.0]);
        assert_eq!(before.flags & SAMPLE_FAULT_ACTIVE, 0);
        let after = p.process(&frame(1, [60.0, 63.0, 62.0], 4), 0);
        assert!((after.inputs[0] - 6.0).abs() < 1e-12);
        assert_eq!(after.readings[0], 60.0, "the reading itself stays healthy");
        assert_ne!(after.flags & SAMPLE_FAULT_ACTIVE, 0);
    }

    #[test]
    fn stale_frame_is_flagged_when_checked() {
        let mut p = SensorPipeline::new(SensorConfig::default(), 10);
        let s = p.process(&frame(0, [60.0, 61.0, 62.0], 1), 1_000 + 11_000_000);
        assert_ne!(s.flags & SAMPLE_STALE, 0);
        assert!(!s.is_valid());
    }
}
