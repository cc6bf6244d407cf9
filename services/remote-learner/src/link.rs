//! What the robot's learner proxy and a remote learner say to each other, and where.
//!
//! Keys, per robot `R`: the proxy publishes [`ToRemote`] on `phototaxis/R/learner/in`, the
//! remote publishes [`FromRemote`] on `phototaxis/R/learner/out`, and a remote that serves
//! `R` answers queries on `phototaxis/R/learner/remote` (the proxy asks it before it takes the
//! learner over). One publisher each way: Zenoh keeps a publisher's messages in order, so a
//! hand-over request comes after every sample sent before it, and the final state after
//! every answer. Messages are serde's postcard form; a message that does not decode is
//! dropped with a warning that names the key, never acted on.
//!
//! Every message names the generation it belongs to, and every one after the start the
//! remote it is for (each remote draws a random id): a remote answers only the generation
//! it was started as, and the proxy takes answers only from the remote it started, for the
//! generation it is. A remote left behind by a fallback or a swap is thereby fenced twice:
//! by the proxy, and by the actuator, which obeys only the newest generation.

use phototaxis_types::payloads::{Action, LearnerState, SensorSample};
use serde::{Deserialize, Serialize};

/// The proxy → remote key of `robot` (a name, or a pattern such as `paper$*` or `*`).
pub fn to_remote(robot: &str) -> String {
    format!("phototaxis/{robot}/learner/in")
}

/// The remote → proxy key of `robot`.
pub fn from_remote(robot: &str) -> String {
    format!("phototaxis/{robot}/learner/out")
}

/// Where a remote serving `robot` answers (its id and host).
pub fn remote_probe(robot: &str) -> String {
    format!("phototaxis/{robot}/learner/remote")
}

/// The robot a key of this module is about.
pub fn robot_of(key: &str) -> Option<&str> {
    let rest = key.strip_prefix("phototaxis/")?;
    let (robot, tail) = rest.split_once('/')?;
    tail.starts_with("learner/").then_some(robot)
}

/// A `--robot` name of `phototaxis learner serve` as a key chunk: `*` inside a name stands
/// for any characters (`paper*` serves every robot whose name starts with `paper`).
pub fn robot_pattern(name: &str) -> String {
    if name == "*" {
        return name.to_string();
    }
    name.replace('*', "$*")
}

/// The proxy to the remote learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ToRemote {
    /// Become generation `generation` of the robot's learner for the run `config` (the
    /// robot's resolved config, TOML), from `state` (none: fresh, as the config says).
    /// `remote` 0 asks any remote serving the robot; the proxy keeps the first that starts.
    Start {
        remote: u64,
        generation: u64,
        config: String,
        state: Option<LearnerState>,
    },
    /// Answer this sample.
    Sample {
        remote: u64,
        generation: u64,
        sample: SensorSample,
    },
    /// Everything sent before is answered: send the final state and stop.
    HandOver { remote: u64, generation: u64 },
    /// Stop answering (the set ends, or the proxy went on without this remote).
    End { remote: u64, generation: u64 },
}

/// The remote learner to the proxy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum FromRemote {
    /// It is generation `generation` now, from `state`.
    Started {
        remote: u64,
        generation: u64,
        state: LearnerState,
    },
    /// The answer to a sample: the action, the state it was chosen in (`publish`: the
    /// config's `state_every_steps` has it published; `checkpoint`: written to the robot's
    /// checkpoint).
    Answer {
        remote: u64,
        generation: u64,
        action: Action,
        state: LearnerState,
        publish: bool,
        checkpoint: bool,
    },
    /// Its final state, after answering every sample it was sent; it has stopped.
    Final {
        remote: u64,
        generation: u64,
        state: LearnerState,
    },
    /// It will not start: the reason.
    Refused {
        remote: u64,
        generation: u64,
        reason: String,
    },
}

impl FromRemote {
    /// The learner state it carries, if any.
    pub fn state(&self) -> Option<&LearnerState> {
        match self {
            FromRemote::Started { state, .. }
            | FromRemote::Answer { state, .. }
            | FromRemote::Final { state, .. } => Some(state),
            FromRemote::Refused { .. } => None,
        }
    }

    /// The remote that sent it and the generation it is about.
    pub fn origin(&self) -> (u64, u64) {
        match self {
            FromRemote::Started {
                remote, generation, ..
            }
            | FromRemote::Answer {
                remote, generation, ..
            }
            | FromRemote::Final {
                remote, generation, ..
            }
            | FromRemote::Refused {
                remote, generation, ..
            } => (*remote, *generation),
        }
    }
}

/// A message in its wire form.
pub fn encode<T: Serialize>(message: &T) -> Vec<u8> {
    postcard::to_allocvec(message).expect("link messages always serialise")
}

/// A message from its wire form; the error says what did not fit.
pub fn decode<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Result<T, String> {
    postcard::from_bytes(bytes)
        .map_err(|e| format!("{} bytes that are no link message: {e}", bytes.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> LearnerState {
        LearnerState {
            generation: 3,
            stamp_ns: 9,
            last_answered_seq: 41,
            updates: 40,
            decisions: 41,
            explorations: 7,
            weights: std::array::from_fn(|i| (i as f64 + 0.1).sqrt() / 3.0),
            pending_inputs: [51.0, 62.5, 1e-300],
            rng_seed: [1, 2, 3, 4, 5, 6, 7, u32::MAX],
            rng_word_pos: [9, 0, 0, 1],
            pending_action: 2,
            flags: 0,
            run: 1,
            reserved: 0,
        }
    }

    #[test]
    fn messages_cross_the_link_bit_for_bit() {
        let answer = FromRemote::Answer {
            remote: 77,
            generation: 3,
            action: Action {
                seq: 42,
                stamp_ns: 1,
                sample_stamp_ns: 2,
                generation: 3,
                action: 4,
                flags: 1,
            },
            state: state(),
            publish: true,
            checkpoint: false,
        };
        let back: FromRemote = decode(&encode(&answer)).expect("decodes");
        assert_eq!(back, answer);
        let FromRemote::Answer { state: s, .. } = back else {
            unreachable!()
        };
        let bits = |w: &[f64]| w.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&s.weights), bits(&state().weights));
        let start = ToRemote::Start {
            remote: 0,
            generation: 3,
            config: "robot = \"r\"\n".into(),
            state: Some(state()),
        };
        assert_eq!(decode::<ToRemote>(&encode(&start)).expect("decodes"), start);
    }

    #[test]
    fn garbage_is_refused_with_its_size() {
        let e = decode::<ToRemote>(&[0xff, 0xff, 0xff]).expect_err("no message");
        assert!(e.starts_with("3 bytes"), "{e}");
        assert!(decode::<FromRemote>(&[]).is_err());
    }

    #[test]
    fn keys_name_their_robot_and_patterns_become_key_chunks() {
        assert_eq!(robot_of(&to_remote("r1")), Some("r1"));
        assert_eq!(robot_of(&from_remote("paper12-0-0")), Some("paper12-0-0"));
        assert_eq!(robot_of("phototaxis/r1/sample"), None);
        assert_eq!(robot_pattern("paper*"), "paper$*");
        assert_eq!(robot_pattern("*"), "*");
        assert_eq!(robot_pattern("r1"), "r1");
    }
}
