//! The robot as a ROS 2 node, for `[zenoh.ros2]` (docs/ros2.md): beside the JSON keys,
//! each stream's topics of [`phototaxis_ros2::topics`] in rmw_zenoh's conventions, and the
//! operator's stop and resume as `std_srvs/srv/Trigger` services.
//!
//! - One node, `gateway` in the configured namespace (`/phototaxis/<robot>` by default),
//!   with its `NN` liveliness token, an `MP` token per publisher and an `SS` token per
//!   service, so that `ros2 node list`, `ros2 topic list` and `ros2 service list` show them.
//! - A publisher per topic on its data key `<domain>/<namespace>/<topic>/<dds type>/<hash>`;
//!   each sample is CDR with its encapsulation header and carries the 33-byte attachment
//!   (the publisher's sequence number from 1, the send time, the publisher's GID). Samples
//!   go out when the stream's JSON sample does, so at the JSON key's rate, and only while a
//!   subscriber matches the topic: each topic follows its publisher's matching status, so a
//!   robot that nobody watches over ROS 2 spends nothing encoding CDR it would throw away.
//!   A topic's sequence numbers count the samples it sent.
//! - `<namespace>/stop` and `<namespace>/resume`: queryables declared complete on the
//!   services' data keys (rmw_zenoh's clients ask complete queryables only). Each carries
//!   out the same stop or resume as `cmd/stop` and `cmd/resume`, and replies with
//!   `Trigger_Response { success, message }` and the request's sequence number and GID in
//!   the attachment. Who may call them is the access-control policy's business, as for
//!   `cmd/**` ([`crate::fleet`]: operators only).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use anyhow::{anyhow, Result};
use phototaxis_launcher::client;
use phototaxis_ros2::rmw_zenoh::{self, Attachment, EntityKind, NodeInfo, Sequencer};
use phototaxis_ros2::std_types::{Time, TriggerResponse, TRIGGER};
use phototaxis_ros2::{to_cdr, Context, RosPayload, Topic};
use phototaxis_types::config::{RobotConfig, Ros2Config};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::query::{Query, Queryable};
use zenoh::Wait;

/// The ROS 2 services, each `<namespace>/<verb>` of type `std_srvs/srv/Trigger`.
pub const SERVICES: [&str; 2] = ["stop", "resume"];

/// The node's name in its namespace.
pub const NODE_NAME: &str = "gateway";

/// The robot's ROS 2 node: what identifies it in the graph, and the tokens it holds.
#[derive(Debug)]
pub struct Node {
    info: NodeInfo,
    context: Context,
    next_entity: u32,
    tokens: Vec<LivelinessToken>,
}

fn z(e: zenoh::Error) -> anyhow::Error {
    anyhow!("zenoh: {e}")
}

impl Node {
    /// Declares the node (its `NN` token) when `[zenoh.ros2]` is enabled.
    pub fn open(session: &zenoh::Session, config: &RobotConfig) -> Result<Option<Self>> {
        let Some(ros2) = enabled(config) else {
            return Ok(None);
        };
        let info = NodeInfo {
            domain: ros2.domain_id,
            zid: session.zid().to_string(),
            node_id: 0,
            enclave: String::new(),
            namespace: ros2.namespace_for(&config.robot),
            name: NODE_NAME.into(),
        };
        let token = session
            .liveliness()
            .declare_token(rmw_zenoh::node_token(&info))
            .wait()
            .map_err(z)?;
        tracing::info!(namespace = info.namespace, domain = info.domain, "on ROS 2");
        Ok(Some(Self {
            context: Context {
                frame_id_base: phototaxis_types::config::ros_name(&config.robot),
                track_cm: config.world.motion.track_cm,
            },
            info,
            next_entity: 1,
            tokens: vec![token],
        }))
    }

    /// Declares an entity's token; its GID comes from the token.
    fn entity(
        &mut self,
        session: &zenoh::Session,
        kind: EntityKind,
        name: &str,
        dds_type: &str,
        type_hash: &str,
    ) -> Result<[u8; 16]> {
        let id = self.next_entity;
        self.next_entity += 1;
        let token = rmw_zenoh::entity_token(
            &self.info,
            id,
            kind,
            name,
            dds_type,
            type_hash,
            rmw_zenoh::DEFAULT_QOS,
        );
        let gid = rmw_zenoh::gid(&token);
        self.tokens.push(
            session
                .liveliness()
                .declare_token(token)
                .wait()
                .map_err(z)?,
        );
        Ok(gid)
    }

    /// The fully qualified name of a relative one.
    fn qualify(&self, relative: &str) -> String {
        rmw_zenoh::qualify(&self.info.namespace, relative)
    }

    /// The publishers of the topics of `T`'s stream.
    pub fn publishers<T: RosPayload>(&mut self, session: &zenoh::Session) -> Result<Publishers> {
        let congestion = if T::STREAM == phototaxis_types::names::Stream::Summary {
            CongestionControl::Block
        } else {
            CongestionControl::Drop
        };
        let mut topics = Vec::new();
        for topic in phototaxis_ros2::topics::topics_of(T::STREAM) {
            let name = self.qualify(topic.name);
            let (dds, hash) = (topic.ty.dds_name(), topic.ty.type_hash());
            let gid = self.entity(session, EntityKind::Publisher, &name, &dds, &hash)?;
            let publisher = session
                .declare_publisher(rmw_zenoh::data_key(self.info.domain, &name, &dds, &hash))
                .congestion_control(congestion)
                .wait()
                .map_err(|e| anyhow!("zenoh publisher for ROS topic {name}: {e}"))?;
            let matched = Arc::new(AtomicBool::new(false));
            let on_change = matched.clone();
            publisher
                .matching_listener()
                .callback(move |status| on_change.store(status.matching(), Ordering::Relaxed))
                .background()
                .wait()
                .map_err(|e| anyhow!("zenoh matching listener for ROS topic {name}: {e}"))?;
            // The listener reports changes; a subscriber that came before it is read here.
            if publisher
                .matching_status()
                .wait()
                .is_ok_and(|s| s.matching())
            {
                matched.store(true, Ordering::Relaxed);
            }
            topics.push(RosTopic {
                topic,
                publisher,
                sequencer: Sequencer::new(gid),
                matched,
            });
        }
        Ok(Publishers {
            topics,
            context: self.context.clone(),
        })
    }

    /// Declares `<namespace>/stop` and `<namespace>/resume` and answers them on a thread,
    /// which sleeps until a call comes (a stop or resume takes up to
    /// [`client::REPLY_WITHIN`], too long for zenoh's own callback thread).
    pub fn serve(
        &mut self,
        session: &zenoh::Session,
        robot: &str,
        prefix: &str,
    ) -> Result<Services> {
        let (dds, hash) = (TRIGGER.dds_name(), TRIGGER.type_hash());
        let (calls, incoming) = std::sync::mpsc::channel::<(&'static str, String, Query)>();
        let mut queryables = Vec::new();
        for verb in SERVICES {
            let name = self.qualify(verb);
            self.entity(session, EntityKind::ServiceServer, &name, &dds, &hash)?;
            let key = rmw_zenoh::data_key(self.info.domain, &name, &dds, &hash);
            let (calls, reply_key) = (calls.clone(), key.clone());
            let queryable = session
                .declare_queryable(key)
                .complete(true)
                .callback(move |query| {
                    let _ = calls.send((verb, reply_key.clone(), query));
                })
                .wait()
                .map_err(|e| anyhow!("zenoh queryable for ROS service {name}: {e}"))?;
            queryables.push(queryable);
        }
        // The queryables' callbacks hold the only senders: undeclared, they end the thread.
        drop(calls);
        let (robot, prefix) = (robot.to_string(), prefix.to_string());
        let thread = std::thread::spawn(move || {
            for (verb, key, query) in incoming {
                answer(&query, verb, &key, &robot, &prefix);
            }
        });
        Ok(Services {
            queryables,
            thread: Some(thread),
        })
    }
}

/// The `[zenoh.ros2]` section when it is enabled.
pub fn enabled(config: &RobotConfig) -> Option<&Ros2Config> {
    config
        .zenoh
        .as_ref()
        .and_then(|z| z.ros2.as_ref())
        .filter(|r| r.enabled)
}

/// One Trigger call: the stop or resume, then its outcome with the request's sequence
/// number and GID.
fn answer(query: &Query, verb: &str, key: &str, robot: &str, prefix: &str) {
    let request = query
        .attachment()
        .and_then(|a| Attachment::parse(&a.to_bytes()));
    tracing::info!(robot, verb, "ROS 2 service call");
    let outcome = match verb {
        "stop" => client::stop(robot, prefix, client::REPLY_WITHIN),
        _ => client::resume(robot, prefix, client::REPLY_WITHIN),
    };
    let response = match outcome {
        Ok(outcome) => TriggerResponse {
            success: outcome.ok,
            message: outcome.message,
        },
        Err(e) => TriggerResponse {
            success: false,
            message: e.to_string(),
        },
    };
    let reply = Attachment {
        sequence_number: request.map_or(0, |r| r.sequence_number),
        source_timestamp: rmw_zenoh::unix_now_ns(),
        gid: request.map_or([0; 16], |r| r.gid),
    };
    if let Err(e) = query
        .reply(key, to_cdr(&response))
        .attachment(reply.to_bytes().to_vec())
        .wait()
    {
        tracing::warn!(verb, "cannot answer a ROS 2 service call: {e}");
    }
}

/// One ROS topic of a stream: its publisher, its sequence numbers, and whether any
/// subscriber matches it now (kept by the publisher's matching listener).
#[derive(Debug)]
struct RosTopic {
    topic: &'static Topic,
    publisher: Publisher<'static>,
    sequencer: Sequencer,
    matched: Arc<AtomicBool>,
}

/// The ROS topics of one stream.
#[derive(Debug)]
pub struct Publishers {
    topics: Vec<RosTopic>,
    context: Context,
}

impl Publishers {
    /// Sends `sample` on each of its topics that a subscriber matches.
    pub fn send<T: RosPayload>(&mut self, sample: &T) {
        let topics = &mut self.topics;
        if !topics.iter().any(|t| t.matched.load(Ordering::Relaxed)) {
            return;
        }
        sample.to_ros(&self.context, Time::now(), &mut |topic, bytes| {
            let Some(out) = topics
                .iter_mut()
                .find(|t| t.topic.name == topic.name && t.matched.load(Ordering::Relaxed))
            else {
                return;
            };
            let attachment = out.sequencer.next_attachment().to_bytes().to_vec();
            if let Err(e) = out.publisher.put(bytes).attachment(attachment).wait() {
                tracing::debug!(topic = topic.name, "not sent: {e}");
            }
        });
    }
}

/// The ROS 2 services' queryables and the thread that answers them.
#[derive(Debug)]
pub struct Services {
    queryables: Vec<Queryable<()>>,
    thread: Option<JoinHandle<()>>,
}

impl Services {
    /// Undeclares the services and waits for a call being answered.
    pub fn stop(mut self) {
        self.queryables.clear();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}
