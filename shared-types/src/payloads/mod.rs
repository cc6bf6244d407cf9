//! Every payload that crosses a process boundary, one module per direction.
//!
//! Rules for all of them: `#[repr(C)]`, `Copy`, fields ordered so that there is no implicit
//! padding (explicit `reserved` fields where needed, so no uninitialised byte is ever sent),
//! a sequence number and a monotonic timestamp ([`crate::clock::monotonic_ns`]). An answer
//! carries the sequence number of the sample it answers, which is how lost or duplicated
//! steps are detected end to end. Change a layout, bump the `vN` of its type name.

pub mod actuator_to_bridge;
pub mod bridge_to_sensor;
pub mod launcher_to_all;
pub mod learner_to_actuator;
pub mod learner_to_all;
pub mod learner_to_fleet;
pub mod learner_to_learner;
pub mod sensor_to_services;
pub mod services_to_launcher;
pub mod tool_to_launcher;
pub mod watchdog_to_all;

pub use actuator_to_bridge::MotorCommand;
pub use bridge_to_sensor::RawFrame;
pub use launcher_to_all::{
    ControlCommand, ControlKind, ProcessState, ProcessStatus, SetStatus, MAX_RUN_DIR,
};
pub use learner_to_actuator::Action;
pub use learner_to_all::LearnerState;
pub use learner_to_fleet::FleetWeights;
pub use learner_to_learner::{Handover, HandoverKind};
pub use sensor_to_services::SensorSample;
pub use services_to_launcher::{Lifecycle, LifecycleState, StartMode, Wait, WAITING_EVERY};
pub use tool_to_launcher::{AdminKind, AdminReply, AdminRequest};
pub use watchdog_to_all::{EpisodeEvent, EpisodeSummary, SafetyReason, SafetyState, Verdict};

use crate::names::Stream;

/// Index of each light channel in every `[f64; 3]` of readings.
pub const LEFT: usize = 0;
pub const FORWARD: usize = 1;
pub const RIGHT: usize = 2;
pub const CHANNEL_NAMES: [&str; 3] = ["left", "forward", "right"];

/// A payload bound to the one stream that carries it.
pub trait Message: iceoryx2::prelude::ZeroCopySend + Copy + core::fmt::Debug + 'static {
    const STREAM: Stream;
}

macro_rules! bind_stream {
    ($($ty:ty => $stream:expr),* $(,)?) => {
        $(impl Message for $ty { const STREAM: Stream = $stream; })*
    };
}

bind_stream! {
    RawFrame => Stream::Frame,
    SensorSample => Stream::Sample,
    Action => Stream::Action,
    MotorCommand => Stream::Motor,
    SafetyState => Stream::Safety,
    EpisodeEvent => Stream::Episode,
    EpisodeSummary => Stream::Summary,
    LearnerState => Stream::LearnerState,
    ControlCommand => Stream::Control,
    Lifecycle => Stream::Lifecycle,
    SetStatus => Stream::Status,
    Handover => Stream::Handover,
    AdminRequest => Stream::AdminRequest,
    AdminReply => Stream::AdminReply,
    FleetWeights => Stream::FleetLearning,
}

#[cfg(test)]
mod layout_tests {
    //! Sizes and alignments are part of the wire contract: a change here must come with a new
    //! `vN` in the payload's type name.
    use super::*;
    use core::mem::{align_of, size_of};

    macro_rules! assert_layout {
        ($($ty:ty => $size:expr),* $(,)?) => {
            $(
                assert_eq!(size_of::<$ty>(), $size, "size of {}", stringify!($ty));
                assert_eq!(align_of::<$ty>(), 8, "alignment of {}", stringify!($ty));
            )*
        };
    }

    #[test]
    fn payload_layouts_are_stable() {
        assert_layout! {
            RawFrame => 80,
            SensorSample => 88,
            Action => 40,
            MotorCommand => 72,
            SafetyState => 48,
            EpisodeEvent => 56,
            EpisodeSummary => 64,
            LearnerState => 256,
            ControlCommand => 32,
            Lifecycle => 40,
            ProcessStatus => 32,
            SetStatus => 704,
            Handover => 408,
            AdminRequest => 800,
            AdminReply => 320,
            FleetWeights => 152,
        }
    }

    #[test]
    fn type_names_are_versioned() {
        use iceoryx2::prelude::ZeroCopySend;
        // SAFETY: type_name only returns the attribute's string.
        #[allow(unsafe_code)]
        let names = unsafe {
            [
                RawFrame::type_name(),
                SensorSample::type_name(),
                Action::type_name(),
                MotorCommand::type_name(),
                SafetyState::type_name(),
                EpisodeEvent::type_name(),
                EpisodeSummary::type_name(),
                LearnerState::type_name(),
                ControlCommand::type_name(),
                Lifecycle::type_name(),
                ProcessStatus::type_name(),
                SetStatus::type_name(),
                Handover::type_name(),
                AdminRequest::type_name(),
                AdminReply::type_name(),
                FleetWeights::type_name(),
            ]
        };
        for name in names {
            assert!(name.starts_with("phototaxis::"), "{name}");
            let version = name.rsplit("::").next().unwrap_or("");
            assert!(
                version.starts_with('v') && version[1..].parse::<u32>().is_ok(),
                "{name}"
            );
        }
    }
}
