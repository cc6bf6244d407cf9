//! A `phototaxis record` started by a test (attached to a running robot over shared memory,
//! or over Zenoh): killed if the test ends before it is stopped.

use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::Duration;

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

use crate::{bin, spawn_tied, wait_until};

const BOUND: Duration = Duration::from_secs(120);

#[derive(Debug)]
pub struct Recorder(Option<Child>);

impl Recorder {
    /// `phototaxis record --robot ROBOT --out FILE ARGS...`; waits until it has subscribed
    /// (its first line).
    pub fn start(robot: &str, file: &Path, args: &[&str]) -> (Self, BufReader<ChildStdout>) {
        Self::start_on(None, robot, file, args)
    }

    /// [`Recorder::start`] on `host` (a network namespace the test made), or here.
    pub fn start_on(
        host: Option<&crate::Host>,
        robot: &str,
        file: &Path,
        args: &[&str],
    ) -> (Self, BufReader<ChildStdout>) {
        let mut command = match host {
            Some(host) => host.command(&bin("phototaxis")),
            None => Command::new(bin("phototaxis")),
        };
        command
            .args(["record", "--robot", robot, "--out"])
            .arg(file)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = spawn_tied(command, Signal::SIGINT).expect("start phototaxis record");
        let mut stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        let recorder = Self(Some(child));
        let mut first = String::new();
        stdout
            .read_line(&mut first)
            .expect("the recorder's first line");
        assert!(first.starts_with("recording "), "{first:?}");
        (recorder, stdout)
    }

    /// Ctrl-C, as a user ends it: the file is finished. Returns its report.
    pub fn stop(mut self, mut stdout: BufReader<ChildStdout>) -> String {
        let mut child = self.0.take().expect("running");
        let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGINT);
        let ended = wait_until(BOUND, || matches!(child.try_wait(), Ok(Some(_))));
        if !ended {
            let _ = child.kill();
        }
        let status = child.wait().expect("wait for the recorder");
        let mut report = String::new();
        stdout.read_to_string(&mut report).expect("its report");
        let mut stderr = String::new();
        if let Some(mut pipe) = child.stderr.take() {
            let _ = pipe.read_to_string(&mut stderr);
        }
        assert!(ended && status.success(), "{status}: {report}\n{stderr}");
        report
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The number in `text` right before `what` (e.g. "812 samples").
pub fn count_before(text: &str, what: &str) -> u64 {
    let at = text
        .find(what)
        .unwrap_or_else(|| panic!("no {what:?} in {text}"));
    text[..at]
        .split_whitespace()
        .last()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count before {what:?} in {text}"))
}

/// Messages per topic of an MCAP file, as the Python `mcap` reader counts them (it checks
/// every message is JSON with a JSON Schema).
pub fn mcap_counts_by_python(path: &Path) -> std::collections::BTreeMap<String, u64> {
    use crate::TiedCommand;
    let script = "import sys, json\n\
        from mcap.reader import make_reader\n\
        counts = {}\n\
        with open(sys.argv[1], 'rb') as f:\n\
        \x20   reader = make_reader(f)\n\
        \x20   for schema, channel, message in reader.iter_messages():\n\
        \x20       assert schema.encoding == 'jsonschema' and channel.message_encoding == 'json'\n\
        \x20       json.loads(message.data)\n\
        \x20       counts[channel.topic] = counts.get(channel.topic, 0) + 1\n\
        print(json.dumps(counts))\n";
    let output = Command::new("python3")
        .args(["-c", script])
        .arg(path)
        .output_tied()
        .expect("run python3");
    assert!(
        output.status.success(),
        "the Python mcap reader failed (install it: python3 -m pip install mcap): {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("counts as JSON")
}

/// The messages per topic a recorder's report says it wrote (`/<robot>/<stream> N ...`).
pub fn reported_counts(report: &str, robot: &str) -> std::collections::BTreeMap<String, u64> {
    report
        .lines()
        .filter(|l| l.trim_start().starts_with(&format!("/{robot}/")))
        .map(|l| {
            let mut words = l.split_whitespace();
            let topic = words.next().expect("topic").to_string();
            let count = words.next().and_then(|n| n.parse().ok()).expect("count");
            (topic, count)
        })
        .collect()
}
