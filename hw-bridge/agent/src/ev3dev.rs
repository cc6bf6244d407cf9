//! ev3dev's sysfs devices: light and touch sensors under `<root>/lego-sensor/sensorN/`,
//! motors under `<root>/tacho-motor/motorN/`. A device is found by its `address` (the port
//! it is plugged into, e.g. `ev3-ports:in1`), never by N: ev3dev numbers devices in the order
//! they appeared, which changes when one is replugged.

use std::fmt;
use std::io::ErrorKind as IoKind;
use std::path::{Path, PathBuf};

use crate::protocol::ErrorKind;

/// A device failure, naming the port and file concerned.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceError {
    pub kind: ErrorKind,
    pub message: String,
}

impl fmt::Display for DeviceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for DeviceError {}

fn io_error(path: &Path, e: &std::io::Error, port: &str) -> DeviceError {
    match e.kind() {
        IoKind::NotFound => DeviceError {
            kind: ErrorKind::Unplugged,
            message: format!("{port}: {} is gone (device unplugged?)", path.display()),
        },
        IoKind::PermissionDenied => DeviceError {
            kind: ErrorKind::Permission,
            message: format!(
                "{port}: permission denied on {} (run the agent as a user in the ev3dev group, e.g. `robot`)",
                path.display()
            ),
        },
        _ => DeviceError {
            kind: ErrorKind::Io,
            message: format!("{port}: {}: {e}", path.display()),
        },
    }
}

/// The folder of the device of `class` (`lego-sensor`, `tacho-motor`) at `port` (`in1`,
/// `outA`, or a full address such as `ev3-ports:in1`).
pub fn find(root: &Path, class: &str, port: &str) -> Result<PathBuf, DeviceError> {
    let dir = root.join(class);
    let entries = std::fs::read_dir(&dir).map_err(|e| io_error(&dir, &e, port))?;
    let mut found = Vec::new();
    for entry in entries.flatten() {
        let address = std::fs::read_to_string(entry.path().join("address")).unwrap_or_default();
        let address = address.trim();
        found.push(address.to_string());
        if address == port || address.rsplit(':').next() == Some(port) {
            return Ok(entry.path());
        }
    }
    Err(DeviceError {
        kind: ErrorKind::Unplugged,
        message: format!(
            "{port}: no {class} device at this port (found at: {})",
            if found.is_empty() {
                "none".to_string()
            } else {
                found.join(", ")
            }
        ),
    })
}

/// One attribute file of a device.
fn read_attr(dir: &Path, name: &str, port: &str) -> Result<String, DeviceError> {
    let path = dir.join(name);
    std::fs::read_to_string(&path)
        .map(|s| s.trim().to_string())
        .map_err(|e| io_error(&path, &e, port))
}

fn write_attr(dir: &Path, name: &str, value: &str, port: &str) -> Result<(), DeviceError> {
    let path = dir.join(name);
    std::fs::write(&path, value).map_err(|e| io_error(&path, &e, port))
}

/// The light sensor drivers the agent supports, with the mode that reads ambient light.
const LIGHT_DRIVERS: [(&str, &str); 2] = [
    ("lego-ev3-color", "COL-AMBIENT"),
    ("lego-nxt-light", "AMBIENT"),
];
const TOUCH_DRIVERS: [&str; 2] = ["lego-ev3-touch", "lego-nxt-touch"];
const MOTOR_DRIVERS: [&str; 3] = ["lego-ev3-l-motor", "lego-ev3-m-motor", "lego-nxt-motor"];

fn check_driver(dir: &Path, port: &str, expected: &[&str]) -> Result<String, DeviceError> {
    let driver = read_attr(dir, "driver_name", port)?;
    if expected.contains(&driver.as_str()) {
        Ok(driver)
    } else {
        Err(DeviceError {
            kind: ErrorKind::WrongDevice,
            message: format!("{port}: expected {}, found {driver}", expected.join(" or ")),
        })
    }
}

/// A sensor at a port, reading `value0` scaled by `decimals`.
#[derive(Debug, Clone)]
pub struct Sensor {
    pub port: String,
    dir: PathBuf,
}

impl Sensor {
    /// The ambient-light sensor at `port`, switched to its ambient mode.
    pub fn light(root: &Path, port: &str) -> Result<Self, DeviceError> {
        let dir = find(root, "lego-sensor", port)?;
        let names: Vec<&str> = LIGHT_DRIVERS.iter().map(|(d, _)| *d).collect();
        let driver = check_driver(&dir, port, &names)?;
        let mode = LIGHT_DRIVERS
            .iter()
            .find(|(d, _)| *d == driver)
            .map(|(_, m)| *m)
            .unwrap_or("AMBIENT");
        if read_attr(&dir, "mode", port)? != mode {
            write_attr(&dir, "mode", mode, port)?;
        }
        Ok(Self {
            port: port.into(),
            dir,
        })
    }

    pub fn touch(root: &Path, port: &str) -> Result<Self, DeviceError> {
        let dir = find(root, "lego-sensor", port)?;
        check_driver(&dir, port, &TOUCH_DRIVERS)?;
        Ok(Self {
            port: port.into(),
            dir,
        })
    }

    /// The reading, `value0 / 10^decimals`.
    pub fn read(&self) -> Result<f64, DeviceError> {
        let raw = read_attr(&self.dir, "value0", &self.port)?;
        let decimals = read_attr(&self.dir, "decimals", &self.port)?;
        let (Ok(raw), Ok(decimals)) = (raw.parse::<f64>(), decimals.parse::<i32>()) else {
            return Err(DeviceError {
                kind: ErrorKind::OutOfRange,
                message: format!(
                    "{}: unreadable value {raw:?} / decimals {decimals:?}",
                    self.port
                ),
            });
        };
        Ok(raw / 10f64.powi(decimals))
    }

    /// An ambient light reading, checked to lie in 0..=100.
    pub fn read_light(&self) -> Result<f64, DeviceError> {
        let value = self.read()?;
        if (0.0..=100.0).contains(&value) {
            Ok(value)
        } else {
            Err(DeviceError {
                kind: ErrorKind::OutOfRange,
                message: format!("{}: light reading {value} outside 0..100", self.port),
            })
        }
    }
}

/// A tacho motor at a port.
#[derive(Debug, Clone)]
pub struct Motor {
    pub port: String,
    dir: PathBuf,
}

impl Motor {
    pub fn open(root: &Path, port: &str) -> Result<Self, DeviceError> {
        let dir = find(root, "tacho-motor", port)?;
        check_driver(&dir, port, &MOTOR_DRIVERS)?;
        write_attr(&dir, "stop_action", "brake", port)?;
        Ok(Self {
            port: port.into(),
            dir,
        })
    }

    /// Runs at `speed_sp` (tacho counts/s) for `ms`; the kernel stops the motor afterwards
    /// even if the agent is gone.
    pub fn run_timed(&self, speed_sp: i32, ms: u32) -> Result<(), DeviceError> {
        write_attr(&self.dir, "speed_sp", &speed_sp.to_string(), &self.port)?;
        write_attr(&self.dir, "time_sp", &ms.to_string(), &self.port)?;
        write_attr(&self.dir, "command", "run-timed", &self.port)
    }

    pub fn stop(&self) -> Result<(), DeviceError> {
        write_attr(&self.dir, "command", "stop", &self.port)
    }

    /// The `state` flags (`running`, `stalled`, `overloaded`, ...).
    pub fn state(&self) -> Result<Vec<String>, DeviceError> {
        Ok(read_attr(&self.dir, "state", &self.port)?
            .split_whitespace()
            .map(String::from)
            .collect())
    }

    /// The tacho count.
    pub fn position(&self) -> Result<i64, DeviceError> {
        let value = read_attr(&self.dir, "position", &self.port)?;
        value.parse().map_err(|_| DeviceError {
            kind: ErrorKind::OutOfRange,
            message: format!("{}: unreadable position {value:?}", self.port),
        })
    }

    pub fn is_running(&self) -> Result<bool, DeviceError> {
        Ok(self.state()?.iter().any(|s| s == "running"))
    }

    /// A stalled or overloaded motor, as an error naming the port.
    pub fn check_not_stalled(&self) -> Result<(), DeviceError> {
        let state = self.state()?;
        match state.iter().find(|s| *s == "stalled" || *s == "overloaded") {
            Some(s) => Err(DeviceError {
                kind: ErrorKind::Stalled,
                message: format!("{}: motor {s}", self.port),
            }),
            None => Ok(()),
        }
    }
}

/// The brick's status LEDs (`<root>/leds/led0:red:brick-status` etc.), used to signal the
/// operator. A brick without them (or a tree without the class) just gives no signal.
#[derive(Debug, Clone, Default)]
pub struct Leds {
    brightness_files: Vec<PathBuf>,
}

impl Leds {
    pub fn find(root: &Path) -> Self {
        let entries = std::fs::read_dir(root.join("leds")).into_iter().flatten();
        let brightness_files = entries
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(":brick-status"))
            .map(|e| e.path().join("brightness"))
            .collect();
        Self { brightness_files }
    }

    pub fn is_empty(&self) -> bool {
        self.brightness_files.is_empty()
    }

    /// Amber (red and green on): "place me". Off: back to normal.
    pub fn set_amber(&self, on: bool) {
        for path in &self.brightness_files {
            let max = std::fs::read_to_string(path.with_file_name("max_brightness"))
                .map_or_else(|_| "255".to_string(), |m| m.trim().to_string());
            let _ = std::fs::write(path, if on { max.as_str() } else { "0" });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn io_failures_name_the_port_and_file_and_hint_at_permissions() {
        let path = Path::new("/sys/class/lego-sensor/sensor0/value0");
        let denied = io_error(path, &std::io::Error::from(IoKind::PermissionDenied), "in1");
        assert_eq!(denied.kind, ErrorKind::Permission);
        assert!(denied.message.contains("in1") && denied.message.contains("value0"));
        assert!(denied.message.contains("ev3dev group"), "{denied}");
        let gone = io_error(path, &std::io::Error::from(IoKind::NotFound), "in1");
        assert_eq!(gone.kind, ErrorKind::Unplugged);
    }

    #[test]
    fn a_port_with_nothing_at_it_lists_what_is_there() {
        let dir = std::env::temp_dir().join(format!("px-ev3dev-{}", std::process::id()));
        let sensor = dir.join("lego-sensor").join("sensor4");
        std::fs::create_dir_all(&sensor).unwrap();
        std::fs::write(sensor.join("address"), "ev3-ports:in4").unwrap();
        let e = find(&dir, "lego-sensor", "in1").unwrap_err();
        assert_eq!(e.kind, ErrorKind::Unplugged);
        assert!(
            e.message.contains("in1") && e.message.contains("ev3-ports:in4"),
            "{e}"
        );
        assert_eq!(find(&dir, "lego-sensor", "in4").unwrap(), sensor);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
