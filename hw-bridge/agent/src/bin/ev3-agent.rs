//! ev3-agent: serves the robot link on a TCP port, one bridge at a time; the motors stop
//! whenever a link ends (and by themselves after each timed drive if the agent dies).

use std::net::TcpListener;
use std::path::PathBuf;
use std::time::Duration;

use ev3_agent::fake::{FakeBrick, FakeEv3, COUNTS_PER_CM};
use ev3_agent::robot::{serve, Robot, RobotConfig};

const USAGE: &str = "usage: ev3-agent [--listen ADDR:PORT] [--root DIR] [--light PORT[,PORT,PORT]]
                 [--touch-front PORT|none] [--touch-rear PORT|none] [--left PORT] [--right PORT]
                 [--counts-per-cm N] [--scan-turn-ms MS] [--place-timeout-s S] [--fake DIR]
defaults: --listen 0.0.0.0:7010 --root /sys/class --light in1 --touch-front in2
          --touch-rear in3 --left outA --right outB --counts-per-cm 20.5 --scan-turn-ms 300
          --place-timeout-s 600
--fake DIR: no robot: a fake ev3dev brick in DIR (with a simulated operator who places the
            robot when asked), for trying the hardware path on a PC. With three --light
            ports the fake brick has three light sensors (in1,in2,in3) and a front touch
            sensor at in4.";

/// What the command line asks for.
struct Options {
    listen: String,
    config: RobotConfig,
    fake: Option<PathBuf>,
}

fn number<T: std::str::FromStr>(
    flag: &str,
    v: &str,
    valid: impl Fn(&T) -> bool,
) -> Result<T, String> {
    v.parse()
        .ok()
        .filter(valid)
        .ok_or_else(|| format!("{flag} {v:?}: not a valid value"))
}

fn parse(args: &[String]) -> Result<Options, String> {
    let mut listen = "0.0.0.0:7010".to_string();
    let mut config = RobotConfig::default();
    let mut fake = None;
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
                config.counts_per_cm =
                    number(flag, &value()?, |c: &f64| c.is_finite() && *c > 0.0)?;
            }
            "--scan-turn-ms" => config.scan_turn_ms = number(flag, &value()?, |ms: &u32| *ms > 0)?,
            "--place-timeout-s" => {
                config.place_timeout =
                    Duration::from_secs(number(flag, &value()?, |s: &u64| *s > 0)?);
            }
            "--fake" => fake = Some(PathBuf::from(value()?)),
            "--help" | "-h" => return Err(USAGE.to_string()),
            other => return Err(format!("unknown option {other:?}\n{USAGE}")),
        }
    }
    Ok(Options {
        listen,
        config,
        fake,
    })
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Options {
        listen,
        mut config,
        fake,
    } = match parse(&args) {
        Ok(parsed) => parsed,
        Err(message) => {
            eprintln!("ev3-agent: {message}");
            std::process::exit(2);
        }
    };
    // Kept alive while the agent serves: dropping it stops the fake kernel.
    let _fake_brick = fake.map(|root| {
        let three_lights = config.light.len() == 3;
        let brick = FakeBrick {
            three_lights,
            operator_seed: Some(1),
            ..FakeBrick::new("lego-ev3-color")
        };
        if three_lights {
            config.touch_front = Some("in4".into());
            config.touch_rear = None;
        }
        config.root = root.clone();
        config.counts_per_cm = COUNTS_PER_CM;
        FakeEv3::with(&root, &brick).unwrap_or_else(|e| {
            eprintln!(
                "ev3-agent: cannot create the fake brick in {}: {e}",
                root.display()
            );
            std::process::exit(3);
        })
    });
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
    // The bound address, so `--listen 127.0.0.1:0` tells which port it got.
    let bound = listener
        .local_addr()
        .map_or(listen.clone(), |a| a.to_string());
    eprintln!("ev3-agent: listening on {bound}");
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
