//! The four services of a robot's set, as libraries, and the launcher's building blocks.
//!
//! Each service's logic is a plain struct that turns one received sample into what it sends
//! ([`learner::Learner`], [`sensor::SensorPipeline`], [`actuator::Actuator`],
//! [`watchdog::EpisodeJudge`]); the binaries in `src/bin/` wrap them in a process with its
//! iceoryx2 ports and WaitSet. Keeping the logic here lets unit tests check it exactly and
//! lets [`inprocess`] run the same code without IPC.

pub mod actuator;
pub mod bench;
pub mod chaos;
pub mod checkpoint;
pub mod experiment;
pub mod inprocess;
pub mod inspect;
pub mod launcher;
pub mod learner;
pub mod plots;
pub mod record;
pub mod recording;
pub mod replay;
pub mod sensor;
pub mod view;
pub mod watchdog;
