//! The machine-wide registry of running robots: each launcher keeps a node under one
//! iceoryx2 prefix of its own while its set runs, so `phototaxis list` finds every robot on
//! the machine and the prefix its streams live under.

use iceoryx2::prelude::*;

use crate::ipc::{iceoryx_config, ipc_error, IpcError};

/// The machine-wide registry of running robots: every launcher keeps a node under this
/// prefix while its set runs, so `phototaxis list` finds every robot over iceoryx2 (robot
/// names have no `_`, so no robot's own prefix can be this one).
pub const REGISTRY_PREFIX: &str = "px__robots_";
const REGISTRY_NODE: &str = "phototaxis-robot/";

/// A launcher's entry in the registry; dropping it takes the entry away.
#[derive(Debug)]
pub struct Registration {
    _node: Node<ipc::Service>,
}

/// Registers `robot`, whose services live under `prefix`, for as long as the result lives.
pub fn register_robot(robot: &str, prefix: &str) -> Result<Registration, IpcError> {
    let config = iceoryx_config(REGISTRY_PREFIX)?;
    let node_name = format!("{REGISTRY_NODE}{robot}@{prefix}");
    let name = NodeName::new(&node_name)
        .map_err(|e| ipc_error(format!("invalid node name {node_name:?}"), e))?;
    let node = NodeBuilder::new()
        .name(&name)
        .config(&config)
        .create::<ipc::Service>()
        .map_err(|e| ipc_error("cannot register the robot", e))?;
    Ok(Registration { _node: node })
}

/// A robot found in the registry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RegisteredRobot {
    pub robot: String,
    pub prefix: String,
    pub launcher_pid: u32,
    /// False when its launcher died without taking the entry away.
    pub alive: bool,
}

/// Every robot in the registry, sorted by name.
pub fn registered_robots() -> Result<Vec<RegisteredRobot>, IpcError> {
    use iceoryx2::node::NodeView;
    let config = iceoryx_config(REGISTRY_PREFIX)?;
    let mut robots = Vec::new();
    Node::<ipc::Service>::list(&config, |state| {
        let (details, alive) = match &state {
            NodeState::Alive(view) => (view.details().clone(), true),
            NodeState::Dead(view) => (view.details().clone(), false),
            _ => (None, false),
        };
        let entry = details.and_then(|d| {
            let name = d.name().as_str().to_string();
            let (robot, prefix) = name.strip_prefix(REGISTRY_NODE)?.split_once('@')?;
            Some(RegisteredRobot {
                robot: robot.to_string(),
                prefix: prefix.to_string(),
                launcher_pid: d.process_id().value() as u32,
                alive,
            })
        });
        robots.extend(entry);
        CallbackProgression::Continue
    })
    .map_err(|e| ipc_error("cannot list the robot registry", e))?;
    robots.sort_by(|a, b| a.robot.cmp(&b.robot));
    Ok(robots)
}
