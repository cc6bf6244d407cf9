//! The Foxglove clients the tests run under Node (tests/foxglove-client, packages of
//! Foxglove's own): a WebSocket client of `phototaxis view`, and the ROS 2 bag readers.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::TiedCommand;

/// The clients' folder, once Node and the clients' packages are there.
pub fn client_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("foxglove-client");
    let node = Command::new("node").arg("--version").output_tied();
    assert!(
        node.as_ref().is_ok_and(|o| o.status.success()),
        "Node.js is needed for the Foxglove clients (apt-get install nodejs npm): {node:?}"
    );
    assert!(
        dir.join("node_modules/@foxglove/ws-protocol").exists(),
        "the Foxglove clients' packages are missing: run `npm ci --prefix tests/foxglove-client` \
         (the README's test command does)"
    );
    dir
}

/// What the WebSocket client saw of the view at `url` in `seconds`, subscribed to
/// `topics`: one JSON event a line (`advertise`, `message` with its `topic` and `text`).
pub fn view_events(url: &str, seconds: u32, topics: &[&str]) -> Vec<serde_json::Value> {
    let dir = client_dir();
    let client = Command::new("node")
        .arg(dir.join("client.mjs"))
        .arg(url)
        .arg(seconds.to_string())
        .args(topics)
        .current_dir(&dir)
        .output_tied()
        .expect("run the Foxglove client");
    let stdout = String::from_utf8_lossy(&client.stdout);
    assert!(
        client.status.success(),
        "the Foxglove client failed ({}): {}\n{stdout}",
        client.status,
        String::from_utf8_lossy(&client.stderr)
    );
    stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}
