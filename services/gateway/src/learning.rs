//! Fleet learning across hosts (`[learner.share]`): the robot's gateway carries its own
//! learner's rounds from the fleet's stream on this host to Zenoh, under
//! `phototaxis/<robot>/fleet/<fleet>` (JSON of [`FleetWeights`]' fields), and the rounds
//! of every other robot of the fleet from Zenoh into this host's fleet stream, marked
//! [`FLEET_RELAYED`] so that no gateway sends them on again. Two gateways of one host bring
//! the same round twice; the learners keep it once.
//!
//! A round is bound to the robot whose key carried it: it is brought in only when that
//! robot is `learner.share.members[index]` for the index it claims. The fleet's access
//! control lets a robot publish under its own prefix only, so a robot cannot speak for
//! another's index, and a key of another fleet or none cannot either; such a round is
//! dropped and counted (the first of each robot logged), never merged.
//!
//! Nothing waits for the relay but a lockstep round of a peer on another host, and that
//! round waits at most `learner.share.wait_ms`: a dead gateway or a cut link leaves its
//! robot and its peers learning alone, never stopped.

use anyhow::{anyhow, Result};
use phototaxis_runtime::ipc::{Inbox, Outbox, RobotIpc};
use phototaxis_types::config::{RobotConfig, ZenohConfig};
use phototaxis_types::payloads::learner_to_fleet::FLEET_RELAYED;
use phototaxis_types::payloads::FleetWeights;
use phototaxis_types::Role;
use zenoh::bytes::Encoding;
use zenoh::config::WhatAmI;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

/// The key of `robot`'s rounds in `fleet`.
pub fn key(robot: &str, fleet: &str) -> String {
    format!("phototaxis/{robot}/fleet/{fleet}")
}

/// The gateway's relay of the fleet's rounds.
#[derive(Debug)]
pub struct FleetRelay {
    index: u32,
    own_key: String,
    inbox: Inbox<FleetWeights>,
    outbox: Outbox<FleetWeights>,
    fleet: String,
    /// The Zenoh ends; `None` while the client session is still connecting.
    link: Option<Link>,
    /// The client session being opened in the background, when the gateway connects out.
    connecting: Option<Connecting>,
    /// Last: its node goes after its ports.
    _node: RobotIpc,
    prefix: String,
    /// `learner.share.members`: whose rounds may come in, by index.
    members: Vec<String>,
    /// The robots whose refused rounds were logged (the rest only counted).
    told: Vec<String>,
    sent: u64,
    brought: u64,
    refused: u64,
}

/// Robots whose refused rounds are logged one by one; past them a refusal is only counted.
const TOLD_AT_MOST: usize = 64;

/// How often the relay's client session tries to connect while its router is away.
const CONNECT_RETRY: std::time::Duration = std::time::Duration::from_secs(1);

/// The rounds' publisher and subscriber, and the client session they are declared on when
/// the gateway connects out (after them, so it closes last).
#[derive(Debug)]
struct Link {
    publisher: Publisher<'static>,
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    _client: Option<Session>,
}

impl Link {
    fn declare(session: &Session, own_key: &str, fleet: &str) -> Result<Self> {
        let publisher = session
            .declare_publisher(own_key.to_owned())
            .encoding(Encoding::APPLICATION_JSON)
            // A round is small and rare; a peer that keeps up gets every one.
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow!("zenoh publisher for {own_key}: {e}"))?;
        let pattern = key("*", fleet);
        let subscriber = session
            .declare_subscriber(pattern.clone())
            .wait()
            .map_err(|e| anyhow!("zenoh subscriber for {pattern}: {e}"))?;
        Ok(Self {
            publisher,
            subscriber,
            _client: None,
        })
    }
}

/// A client session opened by a thread of its own: a Zenoh client does not open until it
/// has connected, and the gateway's loop must not wait for the router.
#[derive(Debug)]
struct Connecting {
    session: std::sync::mpsc::Receiver<Session>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Connecting {
    fn start(config: zenoh::Config) -> Self {
        let (tx, session) = std::sync::mpsc::channel();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stopped = stop.clone();
        std::thread::spawn(move || {
            while !stopped.load(std::sync::atomic::Ordering::Relaxed) {
                match zenoh::open(config.clone()).wait() {
                    Ok(opened) => {
                        let _ = tx.send(opened);
                        return;
                    }
                    Err(_) => std::thread::sleep(CONNECT_RETRY),
                }
            }
        });
        Self { session, stop }
    }
}

impl Drop for Connecting {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

impl FleetRelay {
    /// The relay for `config`'s fleet, or `None` when its learner shares with none:
    /// on `session` (the gateway's), or, when the gateway connects to others (`zenoh`'s
    /// `connect`), on a client session of its own to them. A Zenoh router relays nothing
    /// between two peers below it (it takes peers to reach each other, and gateways that
    /// only connect never do), so two robots' gateways on the fleet's router would never
    /// hear each other's rounds; a client is served by whatever it connects to.
    pub fn open(
        session: &Session,
        config: &RobotConfig,
        zenoh: &ZenohConfig,
    ) -> Result<Option<Self>> {
        let share = &config.learner.share;
        if !share.enabled() {
            return Ok(None);
        }
        let prefix = share.fleet_prefix();
        let what = format!("gateway-{}", config.robot);
        let node = RobotIpc::open_helper(&share.fleet, &prefix, Role::Learner, &what)?;
        let own_key = key(&config.robot, &share.fleet);
        let (link, connecting) = if zenoh.connect.is_empty() {
            (Some(Link::declare(session, &own_key, &share.fleet)?), None)
        } else {
            let endpoints = crate::session::Endpoints {
                listen: Vec::new(),
                ..crate::session::Endpoints::from_config(zenoh)
            };
            let client = crate::session::zenoh_config(&endpoints, WhatAmI::Client)?;
            (None, Some(Connecting::start(client)))
        };
        tracing::info!(
            fleet = share.fleet,
            key = own_key,
            through = if connecting.is_some() {
                "a client session of its own"
            } else {
                "the gateway's session"
            },
            "carrying the fleet's rounds"
        );
        let mut members = share.members.clone();
        if let Some(why) = share.members_refusal(&config.robot) {
            tracing::error!(
                fleet = share.fleet,
                "{why}: no round of another host is brought in; this robot's own are sent"
            );
            members.clear();
        } else if members.is_empty() {
            tracing::warn!(
                fleet = share.fleet,
                "learner.share.members is empty: no round of another host is brought in \
                 (nothing binds a robot to its index); this robot's own rounds are sent"
            );
        }
        Ok(Some(Self {
            index: share.index,
            own_key,
            inbox: node.inbox()?,
            outbox: node.outbox()?,
            fleet: share.fleet.clone(),
            link,
            connecting,
            _node: node,
            prefix,
            members,
            told: Vec::new(),
            sent: 0,
            brought: 0,
            refused: 0,
        }))
    }

    /// Sends this robot's new rounds to Zenoh and brings the other robots' in.
    pub fn forward(&mut self) {
        if let Some(connecting) = &self.connecting {
            if let Ok(client) = connecting.session.try_recv() {
                self.connecting = None;
                match Link::declare(&client, &self.own_key, &self.fleet) {
                    Ok(link) => {
                        tracing::info!(key = self.own_key, "the fleet's rounds are connected");
                        self.link = Some(Link {
                            _client: Some(client),
                            ..link
                        });
                    }
                    Err(e) => tracing::warn!("the fleet's rounds stay on this host: {e}"),
                }
            }
        }
        let mut out = Vec::new();
        let drained = self.inbox.drain(|m| {
            if m.index == self.index && m.flags & FLEET_RELAYED == 0 {
                out.push(*m);
            }
        });
        if let Err(e) = drained {
            tracing::warn!("cannot read the fleet's stream: {e}");
        }
        // Before the link is up there is no one to send to: the rounds are dropped, as a
        // peer session with no one connected would.
        let Some(link) = &self.link else {
            return;
        };
        for message in out {
            let json = serde_json::to_string(&message).expect("numbers always serialise");
            match link.publisher.put(json).wait() {
                Ok(()) => self.sent += 1,
                Err(e) => tracing::warn!("cannot send a round to zenoh: {e}"),
            }
        }
        let mut samples = Vec::new();
        while let Ok(Some(sample)) = link.subscriber.try_recv() {
            samples.push(sample);
        }
        for sample in samples {
            if sample.key_expr().as_str() == self.own_key {
                continue;
            }
            let carried_by = sample.key_expr().as_str();
            let bytes = sample.payload().to_bytes();
            let message = match serde_json::from_slice::<FleetWeights>(&bytes) {
                Ok(m) => m,
                Err(e) => {
                    self.refuse(carried_by, &format!("not a fleet round: {e}"));
                    continue;
                }
            };
            let why = not_from(&self.members, self.index, carried_by, message.index)
                .or_else(|| message.unusable());
            if let Some(why) = why {
                self.refuse(carried_by, &why);
                continue;
            }
            let relayed = FleetWeights {
                flags: message.flags | FLEET_RELAYED,
                ..message
            };
            match self.outbox.send(relayed) {
                Ok(()) => self.brought += 1,
                Err(e) => tracing::warn!("cannot bring a round to the fleet's stream: {e}"),
            }
        }
    }

    fn refuse(&mut self, key: &str, why: &str) {
        self.refused += 1;
        let robot = robot_of(key).unwrap_or_default();
        if self.told.len() < TOLD_AT_MOST && !self.told.iter().any(|r| r == robot) {
            self.told.push(robot.to_owned());
            tracing::warn!(
                key,
                "fleet round refused: {why} (further ones only counted)"
            );
        }
    }

    /// Leaves the fleet's stream (the last of the host's nodes to go removes its files).
    pub fn close(self) {
        tracing::info!(
            sent = self.sent,
            brought = self.brought,
            refused = self.refused,
            "fleet relay ends"
        );
        let prefix = self.prefix.clone();
        drop(self);
        phototaxis_runtime::ipc::clean_up_after_dead(&prefix);
    }
}

/// Why a round claiming `index`, carried on `key`, is not one to bring in: `key` names no
/// robot, the robot it names is not `members[index]`, or `index` is this robot's own
/// (`own_index`: only this robot speaks for it). `None`: it is that robot's round.
fn not_from(members: &[String], own_index: u32, key: &str, index: u32) -> Option<String> {
    let Some(robot) = robot_of(key) else {
        return Some(format!("{key:?} is not a key of a robot's rounds"));
    };
    if index == own_index {
        return Some(format!(
            "robot {robot:?} sent a round of index {index}, this robot's own"
        ));
    }
    match members.get(index as usize) {
        Some(member) if member == robot => None,
        Some(member) => Some(format!(
            "robot {robot:?} sent a round of index {index}, which is robot {member:?}'s"
        )),
        None if members.is_empty() => {
            Some("learner.share.members is empty: no robot is bound to an index".into())
        }
        None => Some(format!(
            "robot {robot:?} sent a round of index {index}, past the fleet's {} members",
            members.len()
        )),
    }
}

/// The robot a fleet key names: `phototaxis/<robot>/fleet/<fleet>`.
fn robot_of(key: &str) -> Option<&str> {
    let mut chunks = key.split('/');
    match (chunks.next(), chunks.next(), chunks.next()) {
        (Some("phototaxis"), Some(robot), Some("fleet")) => Some(robot),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_round_is_taken_only_from_the_member_of_its_index() {
        let members: Vec<String> = ["r0", "r1", "r2"].map(String::from).into();
        let from = |key: &str, index| not_from(&members, 0, key, index);
        assert_eq!(from("phototaxis/r1/fleet/lab", 1), None);
        assert_eq!(from("phototaxis/r2/fleet/lab", 2), None);
        let refusals = [
            (
                from("phototaxis/r2/fleet/lab", 1),
                "which is robot \"r1\"'s",
            ),
            (from("phototaxis/r1/fleet/lab", 0), "this robot's own"),
            (
                from("phototaxis/r1/fleet/lab", 3),
                "past the fleet's 3 members",
            ),
            (from("phototaxis/ghost/fleet/lab", 1), "robot \"ghost\""),
            (
                from("phototaxis/r1/safety", 1),
                "not a key of a robot's rounds",
            ),
            (
                not_from(&[], 0, "phototaxis/r1/fleet/lab", 1),
                "members is empty",
            ),
        ];
        for (refusal, why) in refusals {
            let refusal = refusal.expect("refused");
            assert!(refusal.contains(why), "{refusal}: not {why:?}");
        }
    }
}
