//! `phototaxis swap-learner`: ask a running set's launcher to replace its learner by a new
//! process that takes over the old one's complete state.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use phototaxis_runtime::ipc::RobotIpc;
use phototaxis_types::payloads::tool_to_launcher::{get_str, put_str, MAX_OPTIONS, MAX_PATH};
use phototaxis_types::payloads::{AdminKind, AdminReply, AdminRequest, StartMode};

use crate::args::{LearnerArgs, RobotArgs};
use crate::error::Failure;

/// How long the launcher has to answer one swap request.
const REPLY_WITHIN: Duration = Duration::from_secs(30);

#[derive(Debug, Args)]
pub struct SwapArgs {
    #[command(flatten)]
    pub robot: RobotArgs,
    /// Executable of the new learner (default: the installed learner-service).
    #[arg(long, value_name = "PATH")]
    pub exe: Option<PathBuf>,
    #[command(flatten)]
    pub learner: LearnerArgs,
    /// How long the new learner waits for the hand-over before it starts from the last
    /// checkpoint (default: the config's `learner.handover_timeout_ms`, 1000).
    #[arg(long, value_name = "MS")]
    pub handover_timeout_ms: Option<u64>,
    /// Swap this many times in a row and print the hand-over times (median, max).
    #[arg(long, default_value_t = 1)]
    pub repeat: u32,
}

pub fn execute(args: SwapArgs) -> Result<(), Failure> {
    let mut changes = args.learner.to_table();
    if let Some(ms) = args.handover_timeout_ms {
        changes.insert("handover_timeout_ms".into(), (ms as i64).into());
    }
    let learner_toml = changes.to_string();
    let robot = &args.robot;
    let prefix = robot.prefix().map_err(Failure::runtime)?;
    robot.status().map_err(Failure::runtime)?;
    let exe = match &args.exe {
        Some(path) => std::fs::canonicalize(path)
            .map_err(|e| Failure::runtime(format!("learner executable {}: {e}", path.display())))?
            .to_string_lossy()
            .into_owned(),
        None => String::new(),
    };
    if exe.len() > MAX_PATH || learner_toml.len() > MAX_OPTIONS {
        return Err(Failure::runtime(
            "executable path or learner options too long",
        ));
    }
    let ipc = RobotIpc::open_tool(&robot.robot, &prefix, "swap").map_err(Failure::runtime)?;
    let (requests, mut replies) = match (ipc.outbox::<AdminRequest>(), ipc.tap::<AdminReply>()) {
        (Ok(r), Ok(t)) => (r, t),
        (Err(e), _) | (_, Err(e)) => return Err(Failure::runtime(e)),
    };
    let mut handover_ms = Vec::new();
    for i in 0..args.repeat {
        let id = (std::process::id() as u64) << 32 | i as u64;
        let mut request = AdminRequest {
            id,
            stamp_ns: phototaxis_types::clock::monotonic_ns(),
            kind: AdminKind::SwapLearner as u32,
            exe_len: 0,
            options_len: 0,
            reserved: 0,
            exe: [0; MAX_PATH],
            options: [0; MAX_OPTIONS],
        };
        request.exe_len = put_str(&mut request.exe, &exe);
        request.options_len = put_str(&mut request.options, &learner_toml);
        requests.send(request).map_err(Failure::runtime)?;
        let deadline = Instant::now() + REPLY_WITHIN;
        let reply = loop {
            let mut found = None;
            replies.poll_each(|r| {
                if r.id == id {
                    found = Some(*r);
                }
            });
            if let Some(r) = found {
                break r;
            }
            if Instant::now() > deadline {
                return Err(Failure::runtime(format!(
                    "the launcher did not answer within {} s",
                    REPLY_WITHIN.as_secs()
                )));
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        let message = get_str(&reply.message, reply.message_len);
        if reply.ok == 0 {
            return Err(Failure::runtime(format!("swap refused: {message}")));
        }
        let ms = reply.handover_ns as f64 / 1e6;
        handover_ms.push(ms);
        let how = StartMode::from_u32(reply.mode);
        println!(
            "learner generation {} active ({}): hand-over {ms:.3} ms; {message}",
            reply.generation,
            how.as_str()
        );
    }
    if args.repeat > 1 {
        handover_ms.sort_by(f64::total_cmp);
        let median = handover_ms[handover_ms.len() / 2];
        let max = handover_ms[handover_ms.len() - 1];
        println!("{} swaps: hand-over median {median:.3} ms, max {max:.3} ms (request -> final state of the old learner)", args.repeat);
    }
    Ok(())
}
