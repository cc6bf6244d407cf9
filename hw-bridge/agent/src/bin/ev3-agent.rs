//! ev3-agent: serves the robot link on a TCP port, one bridge at a time; the motors stop
//! whenever a link ends (and by themselves after each timed drive if the agent dies).

use std::net::TcpListener;
use std::path::PathBuf;

use ev3_agent::robot::{serve, Robot, RobotConfig};

const USAGE: &str = "usage: ev3-agent [--listen ADDR:PORT] [--root DIR] [--light PORT[,PORT,PORT]]
                 [--touch-front PORT|none] [--touch-rear PORT|none] [--left PORT] [--right PORT]
                 [--counts-per-cm N]
defaults: --listen 0.0.0.0:7010 --root /sys/class --light in1 --touch-front in2
          --touch-rear in3 --left outA --right outB --counts-per-cm 20.5";

fn parse(args: &[String]) -> Result<(String, RobotConfig), String> {
    let mut listen = "0.0.0.0:7010".to_string();
    let mut config = RobotConfig::default();
    let mut it = args.iter();
    while let Some(flag) = it.next() {
        let mut value = || {
            it.next()
                .cloned()
                .ok_or_else(|| format!("{flag} needs a value"))
        };
        let optional = |v: String| (v != "none").then_some(v);
        match flag.as_str() {
            "--listen" => listen = value()?,
            "--root" => config.root = PathBuf::from(value()?),
            "--light" => {
                config.light = value()?.split(',').map(String::from).collect();
                if ![1, 3].contains(&config.light.len()) {
                    return Err(format!(
                        "--light takes one port or three, got {:?}",
                        config.light
                    ));
                }
            }
            "--touch-front" => config.touch_front = optional(value()?),
            "--touch-rear" => config.touch_rear = optional(value()?),
            "--left" => config.left_motor = value()?,
            "--right" => config.right_motor = value()?,
            "--counts-per-cm" => {
                let v = value()?;
                config.counts_per_cm =
                    v.parse()
                        .ok()
                        .filter(|c: &f64| c.is_finite() && *c > 0.0)
                        .ok_or_else(|| format!("--counts-per-cm {v:?}: not a positive number"))?;
            }
            "--help" | "-h" => return Err(USAGE.to_string()),
            other => return Err(format!("unknown option {other:?}\n{USAGE}")),
        }
    }
    Ok((listen, config))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (listen, config) = match parse(&args) {
        Ok(parsed) => parsed,
        Err(message) => {
            eprintln!("ev3-agent: {message}");
            std::process::exit(2);
        }
    };
    let listener = match TcpListener::bind(&listen) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("ev3-agent: cannot listen on {listen}: {e}");
            std::process::exit(3);
        }
    };
    let mut robot = Robot::new(config);
    if let Some(problem) = robot.problem() {
        eprintln!("ev3-agent: warning: {problem} (looked for again on each request)");
    }
    eprintln!("ev3-agent: listening on {listen}");
    for link in listener.incoming() {
        match link {
            Ok(stream) => {
                let peer = stream
                    .peer_addr()
                    .map(|a| a.to_string())
                    .unwrap_or_default();
                eprintln!("ev3-agent: bridge {peer} connected");
                let _ = stream.set_nodelay(true);
                if let Err(e) = serve(&mut robot, stream) {
                    eprintln!("ev3-agent: link to {peer} lost: {e}; motors stopped");
                } else {
                    eprintln!("ev3-agent: bridge {peer} left; motors stopped");
                }
            }
            Err(e) => eprintln!("ev3-agent: accept failed: {e}"),
        }
    }
}
