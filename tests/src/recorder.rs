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
        let mut command = Command::new(bin("phototaxis"));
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
