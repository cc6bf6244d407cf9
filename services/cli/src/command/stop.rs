//! `phototaxis stop` and `phototaxis resume`: the operator's stop of a running robot, held
//! by its watchdog until the operator's resume. Both go through
//! [`phototaxis_launcher::client`], the path any other process (a gateway) takes too.

use phototaxis_launcher::client::{self, OperatorOutcome, REPLY_WITHIN};

use crate::args::RobotArgs;
use crate::error::Failure;

/// `phototaxis stop`: returns once the watchdog holds the safe stop.
pub fn execute_stop(args: RobotArgs) -> Result<(), Failure> {
    let prefix = args.prefix().map_err(Failure::bad_input)?;
    let outcome = client::stop(&args.robot, &prefix, REPLY_WITHIN).map_err(Failure::runtime)?;
    report(&args, "stop", &outcome)
}

/// `phototaxis resume`: lifts the operator's stop, never another stop reason.
pub fn execute_resume(args: RobotArgs) -> Result<(), Failure> {
    let prefix = args.prefix().map_err(Failure::bad_input)?;
    let outcome = client::resume(&args.robot, &prefix, REPLY_WITHIN).map_err(Failure::runtime)?;
    report(&args, "resume", &outcome)
}

fn report(args: &RobotArgs, verb: &str, outcome: &OperatorOutcome) -> Result<(), Failure> {
    if !outcome.ok {
        return Err(Failure::runtime(format!(
            "{verb} of robot {:?} refused: {}",
            args.robot, outcome.message
        )));
    }
    if args.json {
        let doc = serde_json::json!({
            "robot": args.robot,
            "ok": outcome.ok,
            "changed": outcome.changed,
            "message": outcome.message,
            "safety_seq": outcome.safety_seq,
            "safety_stamp_ns": outcome.safety_stamp_ns,
        });
        println!("{doc}");
    } else {
        println!(
            "robot {}: {} (safety state {}, stamp {} ns)",
            args.robot, outcome.message, outcome.safety_seq, outcome.safety_stamp_ns
        );
    }
    Ok(())
}
