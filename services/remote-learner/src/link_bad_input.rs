//! Generated link messages from the network: bytes that come in on the link's keys are
//! decoded (each way) and what the remote learner makes of a decoded message, a start with
//! any config and state among them, is answered or refused by name, never a panic.

use std::cell::RefCell;
use std::collections::HashMap;

use phototaxis_bad_input::{bad_bytes, check_all, names, CASES};
use phototaxis_types::config::RobotConfig;
use phototaxis_types::payloads::{Action, LearnerState, SensorSample};

use crate::link::{decode, encode, FromRemote, ToRemote};
use crate::serve::handle;

/// The remote's id in the test.
const ID: u64 = 7;

fn state() -> LearnerState {
    LearnerState::mid_run()
}

/// The messages of a remote's life with a robot `r1`, in their wire form.
fn valid_to_remote() -> Vec<Vec<u8>> {
    let config = "robot = \"r1\"\n".to_string();
    let long = RobotConfig {
        robot: "r1".into(),
        ..RobotConfig::default()
    }
    .to_toml();
    [
        ToRemote::Start {
            remote: 0,
            generation: 2,
            config: config.clone(),
            state: None,
        },
        ToRemote::Start {
            remote: ID,
            generation: 3,
            config,
            state: Some(state()),
        },
        ToRemote::Start {
            remote: 0,
            generation: 4,
            config: long,
            state: None,
        },
        ToRemote::Sample {
            remote: ID,
            generation: 2,
            sample: SensorSample::healthy(10, [50.0, 61.0, 40.0]),
        },
        ToRemote::Sample {
            remote: ID,
            generation: 3,
            sample: SensorSample::healthy(10, [50.0, 61.0, 40.0]),
        },
        ToRemote::HandOver {
            remote: ID,
            generation: 3,
        },
        ToRemote::End {
            remote: ID,
            generation: 2,
        },
    ]
    .iter()
    .map(encode)
    .collect()
}

fn valid_from_remote() -> Vec<Vec<u8>> {
    let action = Action {
        seq: 10,
        stamp_ns: 1,
        sample_stamp_ns: 2,
        generation: 2,
        action: 4,
        flags: 1,
    };
    [
        FromRemote::Started {
            remote: ID,
            generation: 2,
            state: state(),
        },
        FromRemote::Answer {
            remote: ID,
            generation: 2,
            action,
            state: state(),
            publish: true,
            checkpoint: false,
        },
        FromRemote::Refused {
            remote: ID,
            generation: 2,
            reason: "the config is robot \"r2\"'s".into(),
        },
    ]
    .iter()
    .map(encode)
    .collect()
}

#[test]
fn every_generated_message_to_a_remote_learner_is_answered_or_refused_by_name() {
    // One remote's state across all inputs, so samples reach a learner that was started.
    let served = RefCell::new(HashMap::new());
    let inputs = bad_bytes(valid_to_remote(), &[], 96);
    let n = check_all("messages to a remote", 91, CASES, inputs, |bytes| {
        let message: ToRemote = match decode(&bytes) {
            Ok(m) => m,
            Err(e) => return names(&e, &["no link message"]),
        };
        match handle(ID, "r1", message, &mut served.borrow_mut()) {
            Some(FromRemote::Refused { reason, .. }) if reason.is_empty() => {
                Err("refused without a reason".into())
            }
            _ => Ok(()),
        }
    });
    assert!(n >= u64::from(CASES));
}

#[test]
fn every_generated_message_from_a_remote_learner_is_decoded_or_refused_by_name() {
    let inputs = bad_bytes(valid_from_remote(), &[], 96);
    let n = check_all("messages from a remote", 92, CASES, inputs, |bytes| {
        match decode::<FromRemote>(&bytes) {
            // What the proxy keeps of it (see `proxy::relay`): a state a learner can
            // continue from, or nothing.
            Ok(message) => match message.state().and_then(LearnerState::unusable) {
                Some(problem) => names(&problem, &["weights[", "pending_action"]),
                None => Ok(()),
            },
            Err(e) => names(&e, &["no link message"]),
        }
    });
    assert!(n >= u64::from(CASES));
}
