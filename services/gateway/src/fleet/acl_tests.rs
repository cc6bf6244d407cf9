//! The policies `fleet init` writes, read as Zenoh reads them: a message is allowed when a
//! policy of a subject naming the sender's common name has a rule of its flow and kind whose
//! key expression includes the message's key (the default is deny).

use std::path::Path;
use std::str::FromStr;

use serde_json::Value;
use zenoh::key_expr::OwnedKeyExpr;

use super::tests::args;
use super::*;

struct Acl(Value);

impl Acl {
    fn of(config: Value) -> Self {
        assert_eq!(config["access_control"]["default_permission"], "deny");
        Self(config["access_control"].clone())
    }

    fn allows(&self, common_name: &str, flow: &str, message: &str, key: &str) -> bool {
        let key = OwnedKeyExpr::from_str(key).expect("key");
        let has = |v: &Value, field: &str, item: &str| {
            v[field]
                .as_array()
                .is_some_and(|a| a.iter().any(|x| x == item))
        };
        let subjects: Vec<&Value> = self.0["subjects"]
            .as_array()
            .expect("subjects")
            .iter()
            .filter(|s| has(s, "cert_common_names", common_name))
            .collect();
        let rule = |id: &Value| {
            self.0["rules"]
                .as_array()
                .expect("rules")
                .iter()
                .find(|r| r["id"] == *id)
                .expect("a rule of the policy")
        };
        self.0["policies"]
            .as_array()
            .expect("policies")
            .iter()
            .filter(|p| {
                subjects
                    .iter()
                    .any(|s| p["subjects"].as_array().unwrap().contains(&s["id"]))
            })
            .flat_map(|p| p["rules"].as_array().unwrap().iter().map(rule))
            .any(|r| {
                r["permission"] == "allow"
                    && has(r, "flows", flow)
                    && has(r, "messages", message)
                    && r["key_exprs"].as_array().unwrap().iter().any(|k| {
                        OwnedKeyExpr::from_str(k.as_str().unwrap())
                            .expect("rule key")
                            .includes(&key)
                    })
            })
    }
}

/// Every kind of message a subject could send.
const ALL: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
];

fn plan() -> Plan {
    Plan::of(&args(Path::new("/x"), &["r1", "r2"], &["gpu=r1", "cpu=r2"])).unwrap()
}

fn gateway(robot: &str) -> Acl {
    Acl::of(gateway_config(
        Path::new("/x"),
        Path::new("/x/ca.pem"),
        robot,
        &plan(),
    ))
}

fn router() -> Acl {
    Acl::of(router_config(
        Path::new("/x"),
        Path::new("/x/ca.pem"),
        &plan(),
    ))
}

fn client(name: &str) -> Acl {
    Acl::of(client_config(
        Path::new("/x"),
        Path::new("/x/ca.pem"),
        name,
        &plan(),
    ))
}

/// What `who` may send a server, as `(message, key)` pairs out of a fixed list.
fn sends(acl: &Acl, who: &str) -> Vec<(&'static str, &'static str)> {
    let keys = [
        "phototaxis/r1/safety",
        "phototaxis/r1/sample",
        "phototaxis/*/sample",
        "phototaxis/r1/status",
        "phototaxis/r1/config",
        "phototaxis/r1/alive",
        "phototaxis/*/alive",
        "phototaxis/ghost/alive",
        "phototaxis/r1/cmd/stop",
        "phototaxis/r1/learner/in",
        "phototaxis/r1/learner/out",
        "phototaxis/r1/learner/remote",
        "phototaxis/r2/safety",
        "phototaxis/r2/learner/in",
        "phototaxis/r2/cmd/stop",
        "phototaxis/**",
    ];
    let mut allowed = Vec::new();
    for message in ALL {
        for key in keys {
            if acl.allows(who, "ingress", message, key) {
                allowed.push((message, key));
            }
        }
    }
    allowed
}

const READ: [(&str, &str); 7] = [
    ("declare_subscriber", "phototaxis/r1/safety"),
    ("declare_subscriber", "phototaxis/r1/sample"),
    ("declare_subscriber", "phototaxis/*/sample"),
    ("declare_subscriber", "phototaxis/r2/safety"),
    ("query", "phototaxis/r1/status"),
    ("query", "phototaxis/r1/config"),
    ("liveliness_query", "phototaxis/r1/alive"),
];

fn reads(sent: &[(&str, &str)]) {
    for expected in READ {
        assert!(sent.contains(&expected), "{expected:?} not in {sent:?}");
    }
    for (message, _) in sent {
        assert!(
            [
                "declare_subscriber",
                "query",
                "liveliness_query",
                "declare_liveliness_subscriber"
            ]
            .contains(message),
            "{message} allowed: {sent:?}"
        );
    }
}

#[test]
fn a_viewer_only_reads_and_an_operator_also_commands_its_robot() {
    for acl in [gateway("r1"), router()] {
        let viewer = sends(&acl, VIEWER);
        reads(&viewer);
        assert!(
            !viewer.iter().any(|(_, k)| k.contains("/cmd/")),
            "{viewer:?}"
        );
        let operator = sends(&acl, OPERATOR);
        reads(&operator);
        assert!(operator.contains(&("query", "phototaxis/r1/cmd/stop")));
        assert!(!operator.iter().any(|(_, k)| k.contains("/learner/")));
    }
    assert!(!gateway("r1").allows(OPERATOR, "ingress", "query", "phototaxis/r2/cmd/stop"));
}

#[test]
fn a_robot_publishes_only_its_own_and_never_commands() {
    let at_router = sends(&router(), "r1");
    for expected in [
        ("put", "phototaxis/r1/safety"),
        ("liveliness_token", "phototaxis/r1/alive"),
        ("declare_queryable", "phototaxis/r1/cmd/stop"),
        ("reply", "phototaxis/r1/status"),
        ("query", "phototaxis/r1/learner/remote"),
    ] {
        assert!(at_router.contains(&expected), "{expected:?}: {at_router:?}");
    }
    for (message, key) in &at_router {
        let reads_liveliness = message.starts_with("liveliness_query")
            || message.starts_with("declare_liveliness_subscriber");
        assert!(
            key.starts_with("phototaxis/r1/") || reads_liveliness,
            "{message} {key}"
        );
        assert!(
            *message != "query" || key.ends_with("/learner/remote"),
            "{message} {key}"
        );
    }
    let at_gateway = sends(&gateway("r1"), "r1");
    assert!(
        at_gateway.iter().all(|(_, k)| k.contains("/r1/learner/")),
        "on its gateway a robot's certificate is its learner proxy: {at_gateway:?}"
    );
    assert!(sends(&gateway("r1"), "r2").is_empty());
}

#[test]
fn a_learner_host_serves_only_its_robots() {
    for acl in [gateway("r1"), router()] {
        let gpu = sends(&acl, "gpu");
        for expected in [
            ("declare_subscriber", "phototaxis/r1/learner/in"),
            ("put", "phototaxis/r1/learner/out"),
            ("declare_queryable", "phototaxis/r1/learner/remote"),
        ] {
            assert!(gpu.contains(&expected), "{expected:?}: {gpu:?}");
        }
        assert!(
            gpu.iter()
                .all(|(_, k)| k.starts_with("phototaxis/r1/learner/")),
            "{gpu:?}"
        );
    }
    assert!(sends(&gateway("r1"), "cpu").is_empty());
    assert!(!router().allows(
        "cpu",
        "ingress",
        "declare_subscriber",
        "phototaxis/r1/learner/in"
    ));
}

#[test]
fn a_client_believes_a_server_only_about_its_own_robot() {
    let viewer = client(VIEWER);
    assert!(viewer.allows("r1", "ingress", "put", "phototaxis/r1/safety"));
    assert!(!viewer.allows("r2", "ingress", "put", "phototaxis/r1/safety"));
    assert!(!viewer.allows("r2", "ingress", "liveliness_token", "phototaxis/r1/alive"));
    assert!(viewer.allows(ROUTER, "ingress", "put", "phototaxis/r1/safety"));
    for impostor in [VIEWER, OPERATOR, "gpu"] {
        for message in ALL {
            assert!(!viewer.allows(impostor, "ingress", message, "phototaxis/r1/safety"));
        }
    }
    let operator = client(OPERATOR);
    assert!(operator.allows("r1", "egress", "query", "phototaxis/r1/cmd/stop"));
    assert!(!operator.allows("r2", "egress", "query", "phototaxis/r1/cmd/stop"));
    assert!(!viewer.allows("r1", "egress", "query", "phototaxis/r1/cmd/stop"));
    let gpu = client("gpu");
    assert!(gpu.allows("r1", "egress", "put", "phototaxis/r1/learner/out"));
    assert!(!gpu.allows("r2", "egress", "put", "phototaxis/r2/learner/out"));
    assert!(!gpu.allows(ROUTER, "egress", "put", "phototaxis/r2/learner/out"));
}

/// A ROS 2 data key of robot `r` (`[zenoh.ros2]` in the default namespace).
fn ros_key(robot: &str, name: &str) -> String {
    let (ty, hash) = if name == "stop" || name == "resume" {
        (
            "std_srvs::srv::dds_::Trigger_",
            "RIHS01_eeff2cd6fa5ad9d27cdf4dec64818317839b62f212a91e6b5304b634b2062c5f",
        )
    } else {
        (
            "sensor_msgs::msg::dds_::Illuminance_",
            "RIHS01_b954b25f452fcf81a91c9c2a7e3b3fd85c4c873d452aecb3cfd8fd1da732a22d",
        )
    };
    format!("0/phototaxis/{robot}/{name}/{ty}/{hash}")
}

#[test]
fn ros_2_service_calls_are_the_operators_and_ros_2_topics_everyones() {
    let (light, stop) = (ros_key("r1", "light/left"), ros_key("r1", "resume"));
    let node = "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%phototaxis%r1/gateway";
    for acl in [gateway("r1"), router()] {
        for who in [VIEWER, OPERATOR] {
            assert!(
                acl.allows(who, "ingress", "declare_subscriber", &light),
                "{who}"
            );
            assert!(acl.allows(who, "egress", "put", &light), "{who}");
            assert!(acl.allows(who, "ingress", "liveliness_query", "@ros2_lv/0/**"));
            assert!(acl.allows(who, "egress", "liveliness_token", node), "{who}");
            assert!(
                !acl.allows(who, "ingress", "put", &light),
                "{who} publishes"
            );
            assert!(
                !acl.allows(who, "ingress", "liveliness_token", node),
                "{who}"
            );
        }
        assert!(!acl.allows(VIEWER, "ingress", "query", &stop));
        assert!(!acl.allows(VIEWER, "egress", "reply", &stop));
        assert!(acl.allows(OPERATOR, "ingress", "query", &stop));
        assert!(acl.allows(OPERATOR, "egress", "reply", &stop));
        assert!(acl.allows(OPERATOR, "ingress", "query", &ros_key("r1", "stop")));
    }
    assert!(!gateway("r1").allows(OPERATOR, "ingress", "query", &ros_key("r2", "stop")));
    let at_router = router();
    assert!(at_router.allows("r1", "ingress", "put", &light));
    assert!(at_router.allows("r1", "ingress", "declare_queryable", &stop));
    assert!(at_router.allows("r1", "ingress", "liveliness_token", node));
    assert!(!at_router.allows("r2", "ingress", "put", &light));
    assert!(!at_router.allows("r2", "ingress", "liveliness_token", node));
    assert!(!at_router.allows("r1", "ingress", "query", &ros_key("r2", "stop")));

    let viewer = client(VIEWER);
    assert!(viewer.allows("r1", "ingress", "put", &light));
    assert!(!viewer.allows("r2", "ingress", "put", &light));
    assert!(viewer.allows("r1", "ingress", "liveliness_token", node));
    assert!(!viewer.allows("r2", "ingress", "liveliness_token", node));
    assert!(!viewer.allows("r1", "egress", "query", &stop));
    let operator = client(OPERATOR);
    assert!(operator.allows("r1", "egress", "query", &stop));
    assert!(operator.allows("r1", "ingress", "reply", &stop));
    assert!(!operator.allows("r2", "egress", "query", &stop));
}

#[test]
fn a_robot_reads_the_fleets_rounds_and_sends_only_its_own() {
    let (at_router, at_gateway) = (router(), gateway("r1"));
    let ingress =
        |acl: &Acl, who: &str, message: &str, key: &str| acl.allows(who, "ingress", message, key);
    for key in ["phototaxis/*/fleet/lab", "phototaxis/r2/fleet/lab"] {
        assert!(
            ingress(&at_router, "r1", "declare_subscriber", key),
            "{key}"
        );
        assert!(at_router.allows("r1", "egress", "put", key), "{key}");
        assert!(ingress(&at_gateway, ROUTER, "put", key), "{key}");
        assert!(at_gateway.allows(ROUTER, "egress", "declare_subscriber", key));
    }
    assert!(ingress(&at_router, "r1", "put", "phototaxis/r1/fleet/lab"));
    assert!(at_gateway.allows(ROUTER, "egress", "put", "phototaxis/r1/fleet/lab"));
    // Nobody but the robot itself sends its rounds, and the rule opens nothing else.
    for who in ["r2", VIEWER, OPERATOR, "gpu", "cpu"] {
        for message in ["put", "delete"] {
            assert!(
                !ingress(&at_router, who, message, "phototaxis/r1/fleet/lab"),
                "{who} {message}"
            );
        }
    }
    for key in [
        "phototaxis/**",
        "phototaxis/*/fleet/**",
        "phototaxis/r2/fleet/lab/more",
        "phototaxis/r2/safety",
        "phototaxis/r2/cmd/stop",
    ] {
        assert!(
            !ingress(&at_router, "r1", "declare_subscriber", key),
            "{key}"
        );
    }
    // A viewer reads each robot's weights on `learner-state` already; nothing reads rounds
    // but the gateways.
    for who in [VIEWER, OPERATOR] {
        assert!(!ingress(
            &at_router,
            who,
            "declare_subscriber",
            "phototaxis/*/fleet/lab"
        ));
        assert!(!ingress(
            &at_gateway,
            who,
            "declare_subscriber",
            "phototaxis/*/fleet/lab"
        ));
    }
    assert!(!ingress(
        &at_gateway,
        "r2",
        "put",
        "phototaxis/r2/fleet/lab"
    ));
}
