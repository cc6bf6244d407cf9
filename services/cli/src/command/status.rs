//! `phototaxis status`: the processes of a running set, as its launcher last published them
//! (with `--zenoh`, as the robot's gateway on another host answers).

use phototaxis_gateway::remote::Remote;
use phototaxis_recording::status::{status_json, status_text};

use crate::args::RobotArgs;
use crate::error::Failure;

pub fn execute(args: RobotArgs) -> Result<(), Failure> {
    let doc = match args.zenoh.remote() {
        Some(endpoints) => Remote::open(&endpoints)
            .and_then(|remote| remote.status(&args.robot))
            .map_err(|e| Failure::runtime(format!("{e:#}")))?,
        None => status_json(&args.robot, &args.status().map_err(Failure::runtime)?),
    };
    if args.json {
        println!("{doc}");
    } else {
        println!("{}", status_text(&doc));
    }
    Ok(())
}
