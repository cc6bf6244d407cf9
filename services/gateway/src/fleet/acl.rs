//! The access-control policies `fleet init` writes, one per Zenoh config. Zenoh checks each
//! message on each transport against the subject the other end's certificate names (its
//! common name): `ingress` is what that end sends, `egress` what is sent to it. The default
//! is deny, so a role holds exactly the rules below.
//!
//! Every config is read by both ends of a link it may be used on: the proxy of a robot
//! opens its session with its gateway's file, and a client checks its servers with its own
//! (a gateway's data is taken only from the certificate of the robot it names, so a server
//! holding another certificate of the fleet is not believed about the robot it claims).

use serde_json::{json, Value};

use crate::keys::PUBLISHED;

const IN: &[&str] = &["ingress"];
const OUT: &[&str] = &["egress"];
const BOTH: &[&str] = &["ingress", "egress"];

/// Rules, subjects and policies, built one grant at a time.
#[derive(Debug, Default)]
pub(super) struct Policy {
    rules: Vec<Value>,
    subjects: Vec<Value>,
    policies: Vec<Value>,
}

impl Policy {
    /// The holders of a certificate whose common name is `common_name`.
    pub(super) fn subject(&mut self, id: &str, common_name: &str) {
        self.subjects
            .push(json!({ "id": id, "cert_common_names": [common_name] }));
    }

    /// Whoever reaches the server over `protocol` (a link with no certificate).
    pub(super) fn link_subject(&mut self, id: &str, protocol: &str) {
        self.subjects
            .push(json!({ "id": id, "link_protocols": [protocol] }));
    }

    /// Lets `subject` exchange `messages` on `keys` in `flows`.
    fn allow(&mut self, subject: &str, flows: &[&str], messages: &[&str], keys: Vec<String>) {
        let id = format!("{subject}-{}", self.rules.len());
        self.rules.push(json!({
            "id": id, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": keys,
        }));
        self.policies
            .push(json!({ "rules": [id], "subjects": [subject] }));
    }

    pub(super) fn into_config(self) -> Value {
        json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": self.rules,
            "subjects": self.subjects,
            "policies": self.policies,
        })
    }

    /// A viewer, seen by a server: it subscribes to the streams, asks `status` and `config`
    /// and reads liveliness; it never publishes, answers, declares a queryable or holds a
    /// token. `*` keys let it ask the whole fleet at once (`phototaxis/*/sample`, `list`).
    pub(super) fn reader(&mut self, subject: &str) {
        self.allow(
            subject,
            IN,
            &["declare_subscriber"],
            with_ros_topics(streams("*"), "*"),
        );
        self.allow(subject, IN, &["query"], answers("*"));
        self.allow(
            subject,
            IN,
            LIVELINESS_READ,
            vec![alive("*"), ros_graph_all()],
        );
        self.allow(subject, OUT, &["put"], with_ros_topics(streams("*"), "*"));
        self.allow(subject, OUT, &["reply"], answers("*"));
        self.allow(
            subject,
            OUT,
            &["liveliness_token"],
            vec![alive("*"), ros_graph_all()],
        );
    }

    /// An operator, seen by a server: a reader that may also send `robot`'s commands, and
    /// call its ROS 2 services.
    pub(super) fn commander(&mut self, subject: &str, robot: &str) {
        self.allow(
            subject,
            IN,
            &["query"],
            with_ros_services(cmd(robot), robot),
        );
        self.allow(
            subject,
            OUT,
            &["reply"],
            with_ros_services(cmd(robot), robot),
        );
    }

    /// A learner host serving `robot`, seen by a server: it takes the robot's samples,
    /// answers its proxy's probe and sends the answers, on `robot`'s learner keys only.
    pub(super) fn learner_of(&mut self, subject: &str, robot: &str) {
        self.allow(
            subject,
            IN,
            &["declare_subscriber"],
            vec![learner_in(robot)],
        );
        self.allow(
            subject,
            IN,
            &["declare_queryable", "reply"],
            vec![learner_probe(robot)],
        );
        self.allow(subject, IN, &["put"], vec![learner_out(robot)]);
        self.allow(subject, OUT, &["put"], vec![learner_in(robot)]);
        self.allow(subject, OUT, &["query"], vec![learner_probe(robot)]);
        self.allow(
            subject,
            OUT,
            &["declare_subscriber"],
            vec![learner_out(robot)],
        );
    }

    /// A robot's own certificate on its gateway, both ways: the gateway sees its learner
    /// proxy, and the proxy, whose session reads the same file, sees the gateway. The
    /// learner keys and nothing else: no stream, no token, no command.
    pub(super) fn own_proxy(&mut self, subject: &str, robot: &str) {
        self.allow(subject, BOTH, LEARN_MESSAGES, vec![learner_all(robot)]);
    }

    /// The fleet's router, seen by `robot`'s gateway (or by its proxy connected there):
    /// the router applies the fleet's policy to its own clients, so it may ask what any
    /// client may, and is sent everything the robot publishes and answers.
    pub(super) fn router_at_gateway(&mut self, subject: &str, robot: &str) {
        let mut subscribed = with_ros_topics(streams("*"), "*");
        subscribed.extend([learner_in(robot), learner_out(robot), rounds()]);
        self.allow(subject, IN, &["declare_subscriber"], subscribed);
        let mut asked = answers("*");
        asked.extend([cmd(robot), learner_probe(robot)]);
        asked.extend(ros_services(robot));
        self.allow(subject, IN, &["query"], asked);
        self.allow(
            subject,
            IN,
            LIVELINESS_READ,
            vec![alive("*"), ros_graph_all()],
        );
        self.allow(
            subject,
            IN,
            &["liveliness_token"],
            vec![alive("*"), ros_graph_all()],
        );
        // The other robots' fleet-learning rounds, which the gateway brings to its host
        // only from the robot whose index they claim (`learning::FleetRelay`).
        self.allow(
            subject,
            IN,
            &["put"],
            vec![learner_in(robot), learner_out(robot), rounds()],
        );
        self.allow(
            subject,
            IN,
            &["reply", "declare_queryable"],
            vec![learner_probe(robot)],
        );
        self.allow(
            subject,
            OUT,
            &["put", "reply", "declare_queryable"],
            vec![own(robot), ros_own(robot)],
        );
        self.allow(
            subject,
            OUT,
            &["liveliness_token"],
            vec![alive(robot), ros_graph(robot)],
        );
        self.allow(
            subject,
            OUT,
            &["declare_subscriber"],
            vec![learner_all(robot), rounds()],
        );
        self.allow(subject, OUT, &["query"], vec![learner_probe(robot)]);
        // A peer asks its router too for the tokens its clients ask about, and waits for the
        // router's answer before it answers them.
        self.allow(
            subject,
            OUT,
            LIVELINESS_READ,
            vec![alive("*"), ros_graph_all()],
        );
    }

    /// A robot's gateway (and its proxy), seen by the router: it publishes, answers,
    /// declares queryables and holds tokens under its own prefix only, and asks nothing but
    /// its remote learner's probe: it never commands itself or another robot. Of the other
    /// robots it reads only their fleet-learning rounds (its own, under its prefix, are
    /// the only ones it may send).
    pub(super) fn robot_at_router(&mut self, subject: &str, robot: &str) {
        self.allow(
            subject,
            IN,
            &["put", "reply", "declare_queryable", "liveliness_token"],
            vec![own(robot), ros_own(robot), ros_graph(robot)],
        );
        self.allow(
            subject,
            IN,
            &["declare_subscriber"],
            vec![learner_all(robot), rounds()],
        );
        self.allow(subject, IN, &["query"], vec![learner_probe(robot)]);
        self.allow(
            subject,
            IN,
            LIVELINESS_READ,
            vec![alive("*"), ros_graph_all()],
        );
        self.allow(subject, OUT, &["query"], vec![own(robot), ros_own(robot)]);
        self.allow(subject, OUT, &["put"], vec![learner_all(robot), rounds()]);
        self.allow(
            subject,
            OUT,
            &["reply", "declare_queryable"],
            vec![learner_probe(robot)],
        );
        let mut subscribed = with_ros_topics(streams("*"), "*");
        subscribed.extend([learner_all(robot), rounds()]);
        self.allow(subject, OUT, &["declare_subscriber"], subscribed);
        self.allow(
            subject,
            OUT,
            LIVELINESS_READ,
            vec![alive("*"), ros_graph_all()],
        );
        // A peer below a router leaves the fleet's liveliness to it: the tokens its clients
        // ask for come back from the router, its own among them.
        self.allow(
            subject,
            OUT,
            &["liveliness_token"],
            vec![alive("*"), ros_graph_all()],
        );
    }

    /// A reader's view of a server that speaks for `robot` (`*`: the router, which speaks
    /// for the fleet): it asks, and takes data, answers and tokens only of that robot.
    pub(super) fn reading_from(&mut self, subject: &str, robot: &str) {
        self.allow(
            subject,
            OUT,
            &["declare_subscriber"],
            with_ros_topics(streams("*"), "*"),
        );
        self.allow(subject, OUT, &["query"], answers(robot));
        self.allow(
            subject,
            OUT,
            LIVELINESS_READ,
            vec![alive("*"), ros_graph_all()],
        );
        self.allow(
            subject,
            IN,
            &["put"],
            with_ros_topics(streams(robot), robot),
        );
        self.allow(subject, IN, &["reply"], answers(robot));
        self.allow(
            subject,
            IN,
            &["liveliness_token"],
            vec![alive(robot), ros_graph(robot)],
        );
    }

    /// An operator's view of a server that speaks for `robot`: commands (and ROS 2
    /// service calls) go only there.
    pub(super) fn commanding(&mut self, subject: &str, robot: &str) {
        self.allow(
            subject,
            OUT,
            &["query"],
            with_ros_services(cmd(robot), robot),
        );
        self.allow(
            subject,
            IN,
            &["reply"],
            with_ros_services(cmd(robot), robot),
        );
    }

    /// A learner host's view of a server that speaks for `robot`, which it serves.
    pub(super) fn serving(&mut self, subject: &str, robot: &str) {
        self.allow(
            subject,
            OUT,
            &["declare_subscriber"],
            vec![learner_in(robot)],
        );
        self.allow(
            subject,
            OUT,
            &["declare_queryable", "reply"],
            vec![learner_probe(robot)],
        );
        self.allow(subject, OUT, &["put"], vec![learner_out(robot)]);
        self.allow(subject, IN, &["put"], vec![learner_in(robot)]);
        self.allow(subject, IN, &["query"], vec![learner_probe(robot)]);
        self.allow(
            subject,
            IN,
            &["declare_subscriber"],
            vec![learner_out(robot)],
        );
    }
}

const LIVELINESS_READ: &[&str] = &["declare_liveliness_subscriber", "liveliness_query"];

/// What a remote learner and a proxy exchange: samples and answers, and the probe.
const LEARN_MESSAGES: &[&str] = &[
    "put",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
];

fn streams(robot: &str) -> Vec<String> {
    PUBLISHED
        .iter()
        .map(|s| format!("phototaxis/{robot}/{}", s.as_str()))
        .collect()
}

fn answers(robot: &str) -> Vec<String> {
    vec![
        format!("phototaxis/{robot}/status"),
        format!("phototaxis/{robot}/config"),
    ]
}

fn alive(robot: &str) -> String {
    crate::keys::alive(robot)
}

fn cmd(robot: &str) -> String {
    format!("phototaxis/{robot}/cmd/**")
}

fn own(robot: &str) -> String {
    format!("phototaxis/{robot}/**")
}

/// The ROS 2 view of a robot (`[zenoh.ros2]`) in the default namespace
/// `/phototaxis/<robot as a ROS name>`, on any domain: a robot with another namespace needs
/// its rules edited by hand (docs/ros2.md). `*` stands for every robot.
fn ros_namespace(robot: &str) -> String {
    format!("phototaxis/{}", phototaxis_types::config::ros_name(robot))
}

/// The data keys of a robot's ROS 2 topics: `<domain>/<namespace>/<topic>/<type>/<hash>`.
fn with_ros_topics(mut keys: Vec<String>, robot: &str) -> Vec<String> {
    let namespace = ros_namespace(robot);
    keys.extend(
        phototaxis_ros2::TOPICS
            .iter()
            .map(|t| format!("*/{namespace}/{}/**", t.name)),
    );
    keys
}

/// The data keys of a robot's ROS 2 services (stop, resume): the operator's, as `cmd/**`.
fn ros_services(robot: &str) -> Vec<String> {
    let namespace = ros_namespace(robot);
    crate::ros2::SERVICES
        .iter()
        .map(|verb| format!("*/{namespace}/{verb}/**"))
        .collect()
}

fn with_ros_services(cmd: String, robot: &str) -> Vec<String> {
    let mut keys = vec![cmd];
    keys.extend(ros_services(robot));
    keys
}

/// Every ROS 2 data key of a robot, topics and services.
fn ros_own(robot: &str) -> String {
    format!("*/{}/**", ros_namespace(robot))
}

/// The ROS 2 graph's tokens of a robot's node and its entities:
/// `@ros2_lv/<domain>/<zid>/<nid>/<id>/<kind>/<enclave>/%phototaxis%<robot>/...`.
fn ros_graph(robot: &str) -> String {
    if robot == "*" {
        return ros_graph_all();
    }
    format!(
        "@ros2_lv/*/*/*/*/*/*/{}/**",
        phototaxis_ros2::rmw_zenoh::mangle(&format!("/{}", ros_namespace(robot)))
    )
}

/// The whole ROS 2 graph (to read it).
fn ros_graph_all() -> String {
    "@ros2_lv/**".into()
}

/// Every robot's fleet-learning rounds, `phototaxis/<robot>/fleet/<fleet>`
/// (`learning::key`): what a robot's gateway reads of the other robots, and nothing else of
/// theirs. A fleet's name is one chunk, so `*` is exactly the rounds.
fn rounds() -> String {
    "phototaxis/*/fleet/*".into()
}

fn learner_all(robot: &str) -> String {
    format!("phototaxis/{robot}/learner/**")
}

fn learner_in(robot: &str) -> String {
    format!("phototaxis/{robot}/learner/in")
}

fn learner_out(robot: &str) -> String {
    format!("phototaxis/{robot}/learner/out")
}

fn learner_probe(robot: &str) -> String {
    format!("phototaxis/{robot}/learner/remote")
}
