//! Fleet learning across hosts (`[learner.share]`): the robot's gateway carries its own
//! learner's rounds from the fleet's stream on this host to Zenoh, under
//! `phototaxis/<robot>/fleet/<fleet>` (JSON of [`FleetWeights`]' fields), and the rounds
//! of every other robot of the fleet from Zenoh into this host's fleet stream, marked
//! [`FLEET_RELAYED`] so that no gateway sends them on again. Two gateways of one host bring
//! the same round twice; the learners keep it once.
//!
//! Nothing waits for the relay but a lockstep round of a peer on another host, and that
//! round waits at most `learner.share.wait_ms`: a dead gateway or a cut link leaves its
//! robot and its peers learning alone, never stopped.

use anyhow::{anyhow, Result};
use phototaxis_runtime::ipc::{Inbox, Outbox, RobotIpc};
use phototaxis_types::config::RobotConfig;
use phototaxis_types::payloads::learner_to_fleet::FLEET_RELAYED;
use phototaxis_types::payloads::FleetWeights;
use phototaxis_types::Role;
use zenoh::bytes::Encoding;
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
    publisher: Publisher<'static>,
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    /// Last: its node goes after its ports.
    _node: RobotIpc,
    prefix: String,
    sent: u64,
    brought: u64,
}

impl FleetRelay {
    /// The relay for `config`'s fleet, or `None` when its learner shares with none.
    pub fn open(session: &Session, config: &RobotConfig) -> Result<Option<Self>> {
        let share = &config.learner.share;
        if !share.enabled() {
            return Ok(None);
        }
        let prefix = share.fleet_prefix();
        let what = format!("gateway-{}", config.robot);
        let node = RobotIpc::open_helper(&share.fleet, &prefix, Role::Learner, &what)?;
        let own_key = key(&config.robot, &share.fleet);
        let publisher = session
            .declare_publisher(own_key.clone())
            .encoding(Encoding::APPLICATION_JSON)
            // A round is small and rare; a peer that keeps up gets every one.
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow!("zenoh publisher for {own_key}: {e}"))?;
        let pattern = key("*", &share.fleet);
        let subscriber = session
            .declare_subscriber(pattern.clone())
            .wait()
            .map_err(|e| anyhow!("zenoh subscriber for {pattern}: {e}"))?;
        tracing::info!(
            fleet = share.fleet,
            key = own_key,
            "carrying the fleet's rounds"
        );
        Ok(Some(Self {
            index: share.index,
            own_key,
            inbox: node.inbox()?,
            outbox: node.outbox()?,
            publisher,
            subscriber,
            _node: node,
            prefix,
            sent: 0,
            brought: 0,
        }))
    }

    /// Sends this robot's new rounds to Zenoh and brings the other robots' in.
    pub fn forward(&mut self) {
        let mut out = Vec::new();
        let drained = self.inbox.drain(|m| {
            if m.index == self.index && m.flags & FLEET_RELAYED == 0 {
                out.push(*m);
            }
        });
        if let Err(e) = drained {
            tracing::warn!("cannot read the fleet's stream: {e}");
        }
        for message in out {
            let json = serde_json::to_string(&message).expect("numbers always serialise");
            match self.publisher.put(json).wait() {
                Ok(()) => self.sent += 1,
                Err(e) => tracing::warn!("cannot send a round to zenoh: {e}"),
            }
        }
        while let Ok(Some(sample)) = self.subscriber.try_recv() {
            if sample.key_expr().as_str() == self.own_key {
                continue;
            }
            let bytes = sample.payload().to_bytes();
            let message = match serde_json::from_slice::<FleetWeights>(&bytes) {
                Ok(m) => m,
                Err(e) => {
                    tracing::warn!(key = %sample.key_expr(), "not a fleet round: {e}");
                    continue;
                }
            };
            if message.index == self.index {
                continue;
            }
            if let Some(why) = message.unusable() {
                tracing::warn!(key = %sample.key_expr(), "fleet round dropped: {why}");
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

    /// Leaves the fleet's stream (the last of the host's nodes to go removes its files).
    pub fn close(self) {
        tracing::info!(sent = self.sent, brought = self.brought, "fleet relay ends");
        let prefix = self.prefix.clone();
        drop(self);
        phototaxis_runtime::ipc::clean_up_after_dead(&prefix);
    }
}
