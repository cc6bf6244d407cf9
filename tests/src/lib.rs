//! Harness for system tests that start the real binaries as OS processes.
//!
//! The binaries are built by `cargo build --workspace --bins` (the README's test command does
//! it first) and found in the target folder. Every test gets its own robot name, so its own
//! iceoryx2 prefix; [`LauncherGuard`] ends what a test started on every exit path and removes
//! the robot's files, and [`assert_no_leftovers`] checks /dev/shm before that cleanup hides
//! a leak.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use phototaxis_runtime::ipc;
use phototaxis_tools::inspect::ToolSession;
use phototaxis_types::names;

/// Folder holding the workspace's binaries.
pub fn bin_dir() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../target"));
    let profile = if cfg!(debug_assertions) {
        "debug"
    } else {
        "release"
    };
    target.join(profile)
}

/// Path of a workspace binary; panics with the command that builds it.
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is missing: build the binaries first (cargo build --workspace --bins)",
        path.display()
    );
    path
}

/// A robot name no other test (or repetition of this one) uses at the same time.
pub fn unique_robot(tag: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = format!("t{}-{n}-{tag}", std::process::id());
    names::validate_robot_name(&name).expect("test robot names are valid");
    name
}

/// Polls `condition` every 10 ms until it holds or `timeout` passes.
pub fn wait_until(timeout: Duration, mut condition: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if condition() {
            return true;
        }
        if Instant::now() > deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Asserts that no iceoryx2 file of `robot` is left in /dev/shm or iceoryx2's folder.
pub fn assert_no_leftovers(robot: &str) {
    let left = ipc::leftover_files(&names::default_prefix(robot));
    assert!(
        left.is_empty(),
        "files of robot {robot} left behind: {left:?}"
    );
}

pub use phototaxis_runtime::liveness::{children_of, exe_name, is_alive};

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
        let out = tempfile::tempdir().expect("temp dir");
        let mut child = Command::new(bin("phototaxis"))
            .arg("run")
            .arg("--robot")
            .arg(robot)
            .arg("--out")
            .arg(out.path())
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start phototaxis");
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
            phototaxis_runtime::ipc::alive_nodes(&self.robot, &prefix).is_ok_and(|n| n.len() == 6)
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

pub use phototaxis_launcher::EpisodeRow;

/// Reads episodes.csv, checking its header; panics with the reason when it cannot.
pub fn read_episodes(path: &Path) -> Vec<EpisodeRow> {
    phototaxis_launcher::read_episodes(path).unwrap_or_else(|e| panic!("{e}"))
}

/// Watches a running robot from the test process, as `phototaxis status` does: taps on the
/// set's streams that never wake the test or slow the set.
pub struct Observer {
    pub status: phototaxis_runtime::tap::Tap<SetStatus>,
    pub samples: phototaxis_runtime::tap::Tap<SensorSample>,
    pub frames: phototaxis_runtime::tap::Tap<RawFrame>,
    pub learner_states: phototaxis_runtime::tap::Tap<LearnerState>,
    pub handovers: phototaxis_runtime::tap::Tap<Handover>,
    /// Every hand-over message seen.
    pub handover_log: Vec<Handover>,
    /// Every learner state and frame seen, in order of arrival.
    pub state_log: Vec<LearnerState>,
    pub frame_log: Vec<RawFrame>,
    _session: ToolSession,
}

impl std::fmt::Debug for Observer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Observer")
            .field("states", &self.state_log.len())
            .finish()
    }
}

impl Observer {
    pub fn new(robot: &str) -> Self {
        // A tool's session: dropped after the set ended (which then left what this node
        // held), it removes the robot's files as the launcher would have.
        let session = ToolSession::open(robot, "test").expect("observer node");
        let node = session.ipc();
        let (status, samples, frames, learner_states, handovers) = (
            node.tap().expect("status tap"),
            node.tap().expect("sample tap"),
            // Every frame and learner state is kept, also while a test is busy elsewhere.
            node.recording_tap().expect("frame tap"),
            node.recording_tap().expect("learner-state tap"),
            node.tap().expect("handover tap"),
        );
        Self {
            status,
            samples,
            frames,
            learner_states,
            handovers,
            handover_log: Vec::new(),
            state_log: Vec::new(),
            frame_log: Vec::new(),
            _session: session,
        }
    }

    pub fn poll(&mut self) {
        self.status.poll();
        self.samples.poll();
        let states = &mut self.state_log;
        self.learner_states.poll_each(|s| states.push(*s));
        let frames = &mut self.frame_log;
        self.frames.poll_each(|f| frames.push(*f));
        let handovers = &mut self.handover_log;
        self.handovers.poll_each(|h| handovers.push(*h));
    }

    /// Polls until `condition` holds or `timeout` passes.
    pub fn wait_for(
        &mut self,
        timeout: Duration,
        mut condition: impl FnMut(&Observer) -> bool,
    ) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            self.poll();
            if condition(self) {
                return true;
            }
            if Instant::now() > deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// The launcher's view of `role`.
    pub fn process(&self, role: Role) -> Option<ProcessStatus> {
        let index = Role::SERVICE_SET.iter().position(|r| *r == role)?;
        self.status.latest().map(|s| s.processes[index])
    }

    pub fn all_running(&self) -> bool {
        self.status.latest().is_some_and(|s| {
            s.processes
                .iter()
                .all(|p| p.state == ProcessState::Running as u32)
        })
    }
}

pub use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::payloads::{
    Handover, LearnerState, ProcessState, ProcessStatus, RawFrame, SensorSample, SetStatus,
};
use phototaxis_types::Role;

fn phototaxis_output(args: &[&str]) -> std::process::Output {
    Command::new(bin("phototaxis"))
        .args(args)
        .output()
        .expect("run phototaxis")
}

/// Runs a `phototaxis` subcommand to its end; panics with its output when it fails.
pub fn phototaxis_ok(args: &[&str]) -> String {
    let output = phototaxis_output(args);
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "phototaxis {args:?} failed: {}\n{stdout}{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

/// Runs a `phototaxis` subcommand that must refuse to start (exit 2, a bad config or
/// argument); returns its stderr.
pub fn phototaxis_refused(args: &[&str]) -> String {
    let output = phototaxis_output(args);
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    stderr
}

/// `phototaxis kill --robot ROBOT ROLE`; returns the pid it killed.
pub fn kill_via_cli(robot: &str, role: Role) -> u32 {
    let output = std::process::Command::new(bin("phototaxis"))
        .args(["kill", "--robot", robot, role.as_str()])
        .output()
        .expect("run phototaxis kill");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "phototaxis kill {role} failed: {}\n{stdout}{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    let pid = stdout
        .split("(pid ")
        .nth(1)
        .and_then(|rest| rest.split(')').next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no pid in {stdout:?}"));
    pid
}

/// Collects every message of one stream of `robot` in a thread of its own that polls every
/// half millisecond, so that messages of short-lived publishers are not missed.
pub struct StreamRecorder<T: phototaxis_types::payloads::Message + Send> {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<Vec<T>>>,
}

impl<T: phototaxis_types::payloads::Message + Send> StreamRecorder<T> {
    pub fn start(robot: &str) -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (flag, robot) = (stop.clone(), robot.to_owned());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let session = ToolSession::open(&robot, "recorder").expect("recorder node");
            let mut tap = session.ipc().recording_tap::<T>().expect("recorder tap");
            let _ = ready_tx.send(());
            let mut seen = Vec::new();
            loop {
                let done = flag.load(Ordering::Relaxed);
                tap.poll_each(|m| seen.push(*m));
                if done {
                    return seen;
                }
                std::thread::sleep(Duration::from_micros(500));
            }
        });
        let _ = ready_rx.recv_timeout(Duration::from_secs(10));
        Self {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops recording and returns everything seen, in order.
    pub fn finish(mut self) -> Vec<T> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .map(|t| t.join().expect("recorder thread"))
            .unwrap_or_default()
    }
}

impl<T: phototaxis_types::payloads::Message + Send> Drop for StreamRecorder<T> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl<T: phototaxis_types::payloads::Message + Send> std::fmt::Debug for StreamRecorder<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("StreamRecorder")
    }
}

/// Which bridge a system test drives its set with: the same test code runs against both.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bridge {
    Sim,
    /// `hw-bridge` and a real `ev3-agent` process on a [`FakeRobot`].
    Hw,
}

/// A fake EV3 brick, its kernel and operator in this process (so they outlive the agent),
/// and a real `ev3-agent` process serving it on a loopback port; dropping it kills the
/// agent. By default the brick has three light sensors, so a scan is a read, not a
/// manoeuvre.
pub struct FakeRobot {
    pub brick: ev3_agent::fake::FakeEv3,
    /// The agent's `host:port`.
    pub address: String,
    three_lights: bool,
    agent: Option<Child>,
    config_file: PathBuf,
    _dir: tempfile::TempDir,
}

impl FakeRobot {
    /// Drives of 20 ms, so an episode takes about a second.
    pub fn start() -> Self {
        Self::with_action_ms(20)
    }

    /// Each action a drive of `action_ms` (5 cm forward at most).
    pub fn with_action_ms(action_ms: u64) -> Self {
        Self::with(action_ms, true)
    }

    /// With one light sensor (a scan is the paper's manoeuvre) or three.
    pub fn with(action_ms: u64, three_lights: bool) -> Self {
        let dir = tempfile::tempdir().expect("temp dir");
        let root = dir.path().join("sys-class");
        let brick = ev3_agent::fake::FakeBrick {
            three_lights,
            operator_seed: Some(1),
            ..ev3_agent::fake::FakeBrick::new("lego-ev3-color")
        };
        let brick = ev3_agent::fake::FakeEv3::with(&root, &brick).expect("fake brick");
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let address = format!("127.0.0.1:{port}");
        // Short drives and fast wheels, so an episode takes seconds on the fake brick.
        let config_file = dir.path().join("hw.toml");
        std::fs::write(
            &config_file,
            format!(
                "[run]\nmax_steps_per_episode = 300\n\
                 [bridge]\nkind = \"hw\"\nlink = \"{address}\"\nreply_timeout_ms = 3000\n\
                 [actuator]\naction_ms = {action_ms}\nmax_wheel_speed_cm_s = 400.0\n"
            ),
        )
        .expect("write the hw config");
        let mut robot = Self {
            brick,
            address,
            three_lights,
            agent: None,
            config_file,
            _dir: dir,
        };
        robot.start_agent();
        robot
    }

    /// The `phototaxis run` arguments that drive this robot.
    pub fn run_args(&self) -> Vec<String> {
        vec!["--config".into(), self.config_file.display().to_string()]
    }

    /// Starts the agent (again); it serves at [`FakeRobot::address`].
    pub fn start_agent(&mut self) {
        let root = self.brick.root.display().to_string();
        let counts = ev3_agent::fake::COUNTS_PER_CM.to_string();
        let ports: &[&str] = if self.three_lights {
            &[
                "--light",
                "in1,in2,in3",
                "--touch-front",
                "in4",
                "--touch-rear",
                "none",
            ]
        } else {
            &["--scan-turn-ms", "20"]
        };
        let child = Command::new(bin("ev3-agent"))
            .args(["--listen", &self.address, "--root", &root])
            .args(ports)
            .args(["--counts-per-cm", &counts])
            // A placement the agent missed is asked for again after this, not after 10 min.
            .args(["--place-timeout-s", "5"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start ev3-agent");
        self.agent = Some(child);
        let address = self.address.clone();
        assert!(
            wait_until(Duration::from_secs(20), || {
                std::net::TcpStream::connect(&address).is_ok()
            }),
            "ev3-agent did not listen on {address}"
        );
    }

    /// SIGKILLs the agent; returns its pid.
    pub fn kill_agent(&mut self) -> u32 {
        let mut child = self.agent.take().expect("the agent runs");
        let pid = child.id();
        let _ = child.kill();
        let _ = child.wait();
        pid
    }
}

impl Drop for FakeRobot {
    fn drop(&mut self) {
        if self.agent.is_some() {
            self.kill_agent();
        }
    }
}

impl std::fmt::Debug for FakeRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FakeRobot")
            .field("address", &self.address)
            .finish()
    }
}
