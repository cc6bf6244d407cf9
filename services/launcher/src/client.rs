//! The operator's stop and resume as a tool asks for them: one function per verb, which
//! finds the robot's launcher over iceoryx2, sends the request on
//! `phototaxis/<robot>/admin-request` and waits for its answer on `admin-reply`. The
//! `phototaxis stop` and `phototaxis resume` verbs call them, and so can any other process
//! on the robot's machine (a gateway answering remote queries): the same path, the same
//! answers.

use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use phototaxis_runtime::ipc::{alive_nodes, RobotIpc};
use phototaxis_types::clock::monotonic_ns;
use phototaxis_types::payloads::tool_to_launcher::{get_str, MAX_OPTIONS, MAX_PATH};
use phototaxis_types::payloads::{AdminKind, AdminReply, AdminRequest};

/// How long [`stop`] and [`resume`] wait for the launcher by default: longer than the
/// launcher waits for the watchdog ([`crate::operator::CONFIRM_WITHIN`]), so a watchdog that
/// does not answer is reported by the launcher, which knows more.
pub const REPLY_WITHIN: Duration = Duration::from_secs(5);

/// The launcher's answer to a stop or a resume.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OperatorOutcome {
    /// The request was carried out (or there was nothing to do).
    pub ok: bool,
    /// The request changed the operator's hold; false for "already stopped" and "not
    /// stopped".
    pub changed: bool,
    /// What the launcher said.
    pub message: String,
    /// The watchdog's safety state at which the request took effect (for one that changed
    /// nothing, the state that did it before; 0 when none is known).
    pub safety_seq: u64,
    /// Its monotonic stamp (`CLOCK_MONOTONIC` ns, comparable with the machine's other
    /// stamps and the motor log).
    pub safety_stamp_ns: u64,
}

/// Why a stop or resume got no answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OperatorError {
    /// No launcher of the robot is alive.
    NotRunning { robot: String },
    /// The launcher did not answer in time.
    Timeout { robot: String, after: Duration },
    /// iceoryx2 could not open the robot's services.
    Ipc(String),
}

impl std::fmt::Display for OperatorError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            OperatorError::NotRunning { robot } => write!(
                f,
                "robot {robot:?} is not running (no launcher found over iceoryx2)"
            ),
            OperatorError::Timeout { robot, after } => write!(
                f,
                "the launcher of {robot:?} did not answer within {} ms",
                after.as_millis()
            ),
            OperatorError::Ipc(detail) => f.write_str(detail),
        }
    }
}

impl std::error::Error for OperatorError {}

/// Stops `robot` (its iceoryx2 prefix `prefix`) and holds it stopped until [`resume`]. Returns
/// once the watchdog has published the held safe stop, or with the launcher's refusal
/// (`ok` false); an error when the robot does not run or no answer came within `timeout`.
pub fn stop(
    robot: &str,
    prefix: &str,
    timeout: Duration,
) -> Result<OperatorOutcome, OperatorError> {
    request(robot, prefix, AdminKind::Stop, timeout)
}

/// Lifts the operator's stop of `robot`, and nothing else: a safe stop of the set's own (a
/// dead process, stale samples) goes on until its cause is gone, which the message says.
/// Returns once the watchdog has published the state without the hold.
pub fn resume(
    robot: &str,
    prefix: &str,
    timeout: Duration,
) -> Result<OperatorOutcome, OperatorError> {
    request(robot, prefix, AdminKind::Resume, timeout)
}

fn request(
    robot: &str,
    prefix: &str,
    kind: AdminKind,
    timeout: Duration,
) -> Result<OperatorOutcome, OperatorError> {
    let ipc_error = |e: &dyn std::fmt::Display| OperatorError::Ipc(format!("robot {robot:?}: {e}"));
    let nodes = alive_nodes(robot, prefix).map_err(|e| ipc_error(&e))?;
    if !nodes.iter().any(|(name, _)| name.ends_with("/launcher")) {
        return Err(OperatorError::NotRunning {
            robot: robot.to_string(),
        });
    }
    let tool = match kind {
        AdminKind::Stop => "stop",
        _ => "resume",
    };
    let ipc = RobotIpc::open_tool(robot, prefix, tool).map_err(|e| ipc_error(&e))?;
    // The tap before the request, so the reply cannot come before it.
    let mut replies = ipc.tap::<AdminReply>().map_err(|e| ipc_error(&e))?;
    let requests = ipc.outbox::<AdminRequest>().map_err(|e| ipc_error(&e))?;
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let id = (std::process::id() as u64) << 32 | COUNTER.fetch_add(1, Ordering::Relaxed) as u64;
    let request = AdminRequest {
        id,
        stamp_ns: monotonic_ns(),
        kind: kind as u32,
        exe_len: 0,
        options_len: 0,
        reserved: 0,
        exe: [0; MAX_PATH],
        options: [0; MAX_OPTIONS],
    };
    requests.send(request).map_err(|e| ipc_error(&e))?;
    let deadline = Instant::now() + timeout;
    loop {
        let mut found = None;
        replies.poll_each(|r| {
            if r.id == id {
                found = Some(*r);
            }
        });
        if let Some(reply) = found {
            return Ok(OperatorOutcome {
                ok: reply.ok != 0,
                changed: reply.changed != 0,
                message: get_str(&reply.message, reply.message_len),
                safety_seq: reply.safety_seq,
                safety_stamp_ns: reply.safety_stamp_ns,
            });
        }
        if Instant::now() > deadline {
            return Err(OperatorError::Timeout {
                robot: robot.to_string(),
                after: timeout,
            });
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}
