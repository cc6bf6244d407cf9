//! A `phototaxis run` started by a test: its output captured as it runs, ended on every exit
//! path of the test, and checked for processes that outlive it.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_runtime::ipc;
use phototaxis_types::names;

use crate::children::spawn_tied;
use crate::{assert_no_leftovers, bin, exe_name, wait_until};

/// A `phototaxis` launcher started by a test; dropping it interrupts it (then kills it) and
/// removes the robot's files, so a failing test leaves nothing behind.
#[derive(Debug)]
pub struct LauncherGuard {
    pub robot: String,
    pub out: tempfile::TempDir,
    child: Option<Child>,
    output: Option<CapturedOutput>,
}

/// A child's stdout and stderr, read as it runs (so a chatty launcher never blocks on a full
/// pipe) by one thread each, which hands over what it read at end of file.
#[derive(Debug)]
struct CapturedOutput {
    stdout: mpsc::Receiver<Vec<u8>>,
    stderr: mpsc::Receiver<Vec<u8>>,
}

impl CapturedOutput {
    fn of(child: &mut Child) -> Self {
        fn reader(mut pipe: impl Read + Send + 'static) -> mpsc::Receiver<Vec<u8>> {
            let (done, read) = mpsc::channel();
            std::thread::spawn(move || {
                let mut bytes = Vec::new();
                let _ = pipe.read_to_end(&mut bytes);
                let _ = done.send(bytes);
            });
            read
        }
        Self {
            stdout: reader(child.stdout.take().expect("stdout piped")),
            stderr: reader(child.stderr.take().expect("stderr piped")),
        }
    }

    /// Both outputs once their pipes close, or `Err` with what was read when a process still
    /// holds one open after `bound` (a child that outlived the launcher).
    fn collect(self, bound: Duration) -> Result<(String, String), String> {
        let deadline = Instant::now() + bound;
        let take = |read: mpsc::Receiver<Vec<u8>>| {
            read.recv_timeout(deadline.saturating_duration_since(Instant::now()))
                .map(|bytes| String::from_utf8_lossy(&bytes).into_owned())
        };
        match (take(self.stdout), take(self.stderr)) {
            (Ok(out), Ok(err)) => Ok((out, err)),
            (out, err) => Err(format!(
                "stdout:\n{}\nstderr:\n{}",
                out.unwrap_or_else(|_| "(still open)".into()),
                err.unwrap_or_else(|_| "(still open)".into())
            )),
        }
    }
}

/// How long a launcher's output pipes may stay open after it exited.
const OUTPUT_CLOSE_BOUND: Duration = Duration::from_secs(10);

/// The processes that run with a file of `out` in their arguments (the set's children get
/// `--config <out>/config.toml`): whoever may still hold the launcher's pipes.
fn processes_of_run(out: &Path) -> Vec<(u32, String)> {
    // With the separator, so a folder whose name starts with this one's does not match.
    let needle = format!("{}/", out.to_string_lossy());
    let me = std::process::id();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|&pid| pid != me)
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .is_ok_and(|c| String::from_utf8_lossy(&c).contains(&needle))
        })
        .map(|pid| (pid, exe_name(pid).unwrap_or_default()))
        .collect()
}

impl LauncherGuard {
    /// Starts `phototaxis run --robot ROBOT --out TMP ARGS...` with output captured.
    pub fn run(robot: &str, args: &[&str]) -> Self {
        Self::run_on(None, robot, args)
    }

    /// [`LauncherGuard::run`] with the repository's Python learner first on the PATH, as
    /// `pip install ./python` puts it there (and its package first on the PYTHONPATH).
    pub fn run_with_python(robot: &str, args: &[&str]) -> Self {
        let bin = crate::python_learner_exe()
            .parent()
            .expect("python/bin")
            .to_path_buf();
        let path = std::env::var_os("PATH").unwrap_or_default();
        let path =
            std::env::join_paths(std::iter::once(bin.clone()).chain(std::env::split_paths(&path)))
                .expect("a PATH");
        Self::start(
            None,
            robot,
            args,
            &[("PATH", path), ("PYTHONPATH", bin.join("..").into())],
        )
    }

    /// [`LauncherGuard::run`] with `env` set for the launcher and its set (e.g.
    /// `PHOTOTAXIS_LOG`, for the counts a process logs at info).
    pub fn run_with_env(robot: &str, args: &[&str], env: &[(&str, std::ffi::OsString)]) -> Self {
        Self::start(None, robot, args, env)
    }

    /// [`LauncherGuard::run`] on `host` (a network namespace the test made), or here.
    pub fn run_on(host: Option<&crate::Host>, robot: &str, args: &[&str]) -> Self {
        Self::start(host, robot, args, &[])
    }

    fn start(
        host: Option<&crate::Host>,
        robot: &str,
        args: &[&str],
        env: &[(&str, std::ffi::OsString)],
    ) -> Self {
        let out = tempfile::tempdir().expect("temp dir");
        let mut command = match host {
            Some(host) => host.command(&bin("phototaxis")),
            None => Command::new(bin("phototaxis")),
        };
        command
            .arg("run")
            .arg("--robot")
            .arg(robot)
            .arg("--out")
            .arg(out.path())
            .args(args)
            .envs(env.iter().map(|(k, v)| (k, v)))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        // SIGTERM: a launcher left by a dying test stops its set in order and removes the
        // robot's files.
        let mut child = spawn_tied(command, Signal::SIGTERM).expect("start phototaxis");
        let output = CapturedOutput::of(&mut child);
        Self {
            robot: robot.to_owned(),
            out,
            child: Some(child),
            output: Some(output),
        }
    }

    /// Starts a real-time set with a `period_ms` control period that runs until stopped.
    pub fn realtime(robot: &str, period_ms: u64) -> Self {
        Self::realtime_with(robot, period_ms, &[])
    }

    /// [`LauncherGuard::realtime`] with more arguments (e.g. [`FakeRobot::run_args`]).
    pub fn realtime_with(robot: &str, period_ms: u64, more: &[String]) -> Self {
        let period = period_ms.to_string();
        let mut args = vec!["--clock", "realtime", "--period-ms", &period];
        args.extend(["--episodes", "1000"]);
        args.extend(more.iter().map(String::as_str));
        Self::run(robot, &args)
    }

    /// Waits until the six processes of the set are alive over iceoryx2 (so an observer
    /// created afterwards is not mistaken for a crash's leftovers).
    pub fn wait_up(&self, timeout: Duration) {
        let prefix = names::default_prefix(&self.robot);
        let up = wait_until(timeout, || {
            // Six, or seven with the robot's zenoh gateway.
            ipc::alive_nodes(&self.robot, &prefix).is_ok_and(|n| n.len() >= 6)
        });
        assert!(
            up,
            "the set of {} did not come up within {timeout:?}",
            self.robot
        );
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("running").id()
    }

    pub fn signal(&self, signal: Signal) {
        let _ = kill(Pid::from_raw(self.pid() as i32), signal);
    }

    /// Waits for the launcher to exit within `timeout`; returns status, stdout, stderr. Fails
    /// (naming them) when processes of the run outlive the launcher and hold its output open.
    pub fn wait(&mut self, timeout: Duration) -> (ExitStatus, String, String) {
        let mut child = self.child.take().expect("running");
        let output = self.output.take().expect("output captured");
        let finished = wait_until(timeout, || matches!(child.try_wait(), Ok(Some(_))));
        if !finished {
            let _ = child.kill();
            let _ = child.wait();
        }
        let status = child.wait().expect("wait");
        let collected = output.collect(OUTPUT_CLOSE_BOUND);
        let survivors = if collected.is_err() {
            processes_of_run(self.out.path())
        } else {
            Vec::new()
        };
        for (pid, _) in &survivors {
            let _ = kill(Pid::from_raw(*pid as i32), Signal::SIGKILL);
        }
        match (finished, collected) {
            (true, Ok((stdout, stderr))) => (status, stdout, stderr),
            (false, collected) => panic!(
                "phototaxis for {} did not finish within {timeout:?}\n{}",
                self.robot,
                collected.map_or_else(|e| e, |(o, e)| format!("stdout:\n{o}\nstderr:\n{e}"))
            ),
            (true, Err(read)) => panic!(
                "phototaxis for {} exited ({status}) but its output stayed open for {:?}: \
                 processes of the run outlived it: {survivors:?} (killed now)\n{read}",
                self.robot, OUTPUT_CLOSE_BOUND
            ),
        }
    }

    /// Ctrl-C: the set must stop cleanly (exit status 130) and leave no file behind.
    pub fn interrupt(mut self, timeout: Duration) -> Self {
        self.signal(Signal::SIGINT);
        let (status, stdout, stderr) = self.wait(timeout);
        assert_eq!(
            status.code(),
            Some(130),
            "{}: stdout:\n{stdout}\nstderr:\n{stderr}",
            self.robot
        );
        assert_no_leftovers(&self.robot);
        self
    }

    pub fn episodes_csv(&self) -> PathBuf {
        phototaxis_launcher::episodes_path(self.out.path())
    }
}

impl Drop for LauncherGuard {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGINT);
            let exited = wait_until(Duration::from_secs(10), || {
                matches!(child.try_wait(), Ok(Some(_)))
            });
            if !exited {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        ipc::remove_leftover_files(&names::default_prefix(&self.robot));
    }
}
