//! Children of a test die with the test process, however it ends: a panic on a thread that
//! never unwinds, an abort, a kill. Each child gets a parent-death signal
//! (`PR_SET_PDEATHSIG`), as the set's processes get one from their launcher.
//!
//! The kernel sends that signal when the *thread* that started the child ends, and a test's
//! threads end with each test (or sooner: a helper thread that starts a set and hands it
//! over). So every child is started by one spawner thread that lives as long as the test
//! process.

use std::io;
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::sync::OnceLock;

use nix::sys::signal::Signal;

/// The environment variable that tells a child (and the processes it starts) which process
/// is the test: the fixtures under `tests/fixtures/` end when it has ended, also when they
/// ignore the signals meant to end them.
pub const TEST_PID_ENV: &str = "PHOTOTAXIS_TEST_PID";

struct Request {
    command: Command,
    signal: Signal,
    reply: mpsc::SyncSender<io::Result<Child>>,
}

/// The spawner thread's queue; the thread and this sender live until the process ends.
fn spawner() -> &'static mpsc::Sender<Request> {
    static SPAWNER: OnceLock<mpsc::Sender<Request>> = OnceLock::new();
    SPAWNER.get_or_init(|| {
        let (requests, queue) = mpsc::channel::<Request>();
        std::thread::Builder::new()
            .name("test-child-spawner".into())
            .spawn(move || {
                for mut request in queue {
                    let child = tie_to_this_process(&mut request.command, request.signal).spawn();
                    let _ = request.reply.send(child);
                }
            })
            .expect("start the spawner thread");
        requests
    })
}

fn tie_to_this_process(command: &mut Command, signal: Signal) -> &mut Command {
    let test = nix::unistd::getpid();
    command.env(TEST_PID_ENV, test.to_string());
    #[allow(unsafe_code)]
    // SAFETY: prctl and getppid are async-signal-safe and touch no memory of the parent.
    unsafe {
        command.pre_exec(move || {
            nix::sys::prctl::set_pdeathsig(signal).map_err(io::Error::from)?;
            // A test process that ended before the line above sends no signal: go now.
            if nix::unistd::getppid() != test {
                return Err(io::Error::other("the test process has ended"));
            }
            Ok(())
        });
    }
    command
}

/// Starts `command` from the spawner thread; the child gets `signal` when the test process
/// ends.
pub fn spawn_tied(command: Command, signal: Signal) -> io::Result<Child> {
    let (reply, answer) = mpsc::sync_channel(1);
    spawner()
        .send(Request {
            command,
            signal,
            reply,
        })
        .map_err(|_| io::Error::other("the spawner thread has ended"))?;
    answer
        .recv()
        .map_err(|_| io::Error::other("the spawner thread has ended"))?
}

/// [`Command::spawn`] and [`Command::output`] for a test: the child is killed (SIGKILL)
/// when the test process ends.
pub trait TiedCommand {
    /// Starts the command; it is used up (left as an empty command).
    fn spawn_tied(&mut self) -> io::Result<Child>;
    /// Runs the command to its end with stdout and stderr captured and no stdin, as
    /// [`Command::output`] does.
    fn output_tied(&mut self) -> io::Result<Output>;
}

impl TiedCommand for Command {
    fn spawn_tied(&mut self) -> io::Result<Child> {
        let command = std::mem::replace(self, Command::new(""));
        spawn_tied(command, Signal::SIGKILL)
    }

    fn output_tied(&mut self) -> io::Result<Output> {
        self.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        self.spawn_tied()?.wait_with_output()
    }
}
