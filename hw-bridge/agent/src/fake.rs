//! A fake ev3dev for tests on the host: writes the sysfs layout into a folder and runs a
//! "kernel" thread that executes the motor commands written there (`run-timed` stops by
//! itself, like the real driver, so a dead agent leaves the motors stopped), moves a robot
//! in a small world and writes the light readings it would see. Faults: unplug and replug a
//! device, stall a motor, put another driver at a port.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Counts of a tacho motor per cm of wheel travel in the fake world.
pub const COUNTS_PER_CM: f64 = 20.0;
/// Distance between the wheels (cm).
const AXLE_CM: f64 = 12.0;
const LAMP: (f64, f64) = (120.0, 0.0);

/// One device of the fake tree.
#[derive(Debug, Clone)]
struct Device {
    class: &'static str,
    dir: PathBuf,
    address: String,
    driver: String,
}

#[derive(Debug, Default)]
struct MotorState {
    speed_sp: f64,
    until: Option<Instant>,
    stalled: bool,
    position: f64,
}

#[derive(Debug)]
struct KernelState {
    devices: Vec<Device>,
    motors: [MotorState; 2],
    /// x, y (cm), heading (rad).
    pose: (f64, f64, f64),
    /// Every motor command written, as `port command`.
    commands: Vec<String>,
}

/// The fake tree and its kernel thread; dropping it stops the thread.
#[derive(Debug)]
pub struct FakeEv3 {
    pub root: PathBuf,
    state: Arc<Mutex<KernelState>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// Replaces an attribute at once, as sysfs does: a reader never sees it half written.
fn write(path: &Path, value: &str) {
    let tmp = path.with_extension("tmp");
    if std::fs::write(&tmp, value).is_ok() {
        let _ = std::fs::rename(&tmp, path);
    }
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .trim()
        .to_string()
}

impl FakeEv3 {
    /// A brick with a light sensor (`light_driver`) at in1, touch sensors at in2 and in3 and
    /// large motors at outA (left) and outB (right). The sensors are numbered out of port
    /// order, as ev3dev does after a replug.
    pub fn create(root: &Path, light_driver: &str) -> std::io::Result<Self> {
        let sensors = [
            ("sensor3", "in1", light_driver),
            ("sensor0", "in2", "lego-ev3-touch"),
            ("sensor1", "in3", "lego-ev3-touch"),
        ];
        let motors = [("motor1", "outA"), ("motor0", "outB")];
        let mut devices = Vec::new();
        for (n, port, driver) in sensors {
            devices.push(Device {
                class: "lego-sensor",
                dir: root.join("lego-sensor").join(n),
                address: format!("ev3-ports:{port}"),
                driver: driver.to_string(),
            });
        }
        for (n, port) in motors {
            devices.push(Device {
                class: "tacho-motor",
                dir: root.join("tacho-motor").join(n),
                address: format!("ev3-ports:{port}"),
                driver: "lego-ev3-l-motor".to_string(),
            });
        }
        std::fs::create_dir_all(root.join("lego-sensor"))?;
        std::fs::create_dir_all(root.join("tacho-motor"))?;
        for device in &devices {
            Self::plug(device)?;
        }
        let state = Arc::new(Mutex::new(KernelState {
            devices,
            motors: Default::default(),
            pose: (0.0, 0.0, 0.0),
            commands: Vec::new(),
        }));
        // The readings are there before anyone can look.
        step(&state, 0.0);
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (state, stop) = (state.clone(), stop.clone());
            std::thread::spawn(move || kernel(&state, &stop))
        };
        Ok(Self {
            root: root.to_path_buf(),
            state,
            stop,
            thread: Some(thread),
        })
    }

    /// Makes the device appear at once, with all its attributes.
    fn plug(device: &Device) -> std::io::Result<()> {
        let name = device
            .dir
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        let d = &device.dir.with_file_name(format!(".{name}.plugging"));
        std::fs::create_dir_all(d)?;
        write(&d.join("address"), &device.address);
        write(&d.join("driver_name"), &device.driver);
        if device.class == "lego-sensor" {
            let (mode, decimals) = match device.driver.as_str() {
                "lego-nxt-light" => ("REFLECT", "1"),
                "lego-ev3-color" => ("COL-REFLECT", "0"),
                _ => ("TOUCH", "0"),
            };
            write(&d.join("mode"), mode);
            write(&d.join("decimals"), decimals);
            write(&d.join("value0"), "0");
        } else {
            for (name, value) in [
                ("command", ""),
                ("speed_sp", "0"),
                ("time_sp", "0"),
                ("position", "0"),
                ("state", ""),
                ("stop_action", "coast"),
            ] {
                write(&d.join(name), value);
            }
        }
        std::fs::rename(d, &device.dir)
    }

    fn with_device<T>(&self, port: &str, f: impl FnOnce(&mut Device) -> T) -> T {
        let mut state = self.state.lock().expect("fake kernel state");
        let device = state
            .devices
            .iter_mut()
            .find(|d| d.address.ends_with(&format!(":{port}")))
            .unwrap_or_else(|| panic!("no fake device at {port}"));
        f(device)
    }

    /// Removes the device at `port` from the tree (its files vanish).
    pub fn unplug(&self, port: &str) {
        self.with_device(port, |d| {
            let _ = std::fs::remove_dir_all(&d.dir);
        });
    }

    /// Puts the device at `port` back, under another number (as ev3dev does).
    pub fn replug(&self, port: &str) {
        self.with_device(port, |d| {
            let n = d
                .dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            d.dir = d.dir.with_file_name(format!("{n}9"));
            let _ = Self::plug(d);
        });
    }

    /// Makes the device at `port` report another driver.
    pub fn set_driver(&self, port: &str, driver: &str) {
        self.with_device(port, |d| {
            d.driver = driver.to_string();
            write(&d.dir.join("driver_name"), driver);
        });
    }

    /// Stalls (or frees) the motor at `port`: it reports `stalled` while asked to run.
    pub fn set_stalled(&self, port: &str, stalled: bool) {
        let index = usize::from(port == "outB");
        self.state.lock().expect("fake kernel state").motors[index].stalled = stalled;
    }

    /// Every motor command written so far, as `outA run-timed` etc.
    pub fn commands(&self) -> Vec<String> {
        self.state
            .lock()
            .expect("fake kernel state")
            .commands
            .clone()
    }

    /// True while a motor runs.
    pub fn any_motor_running(&self) -> bool {
        let state = self.state.lock().expect("fake kernel state");
        let now = Instant::now();
        state
            .motors
            .iter()
            .any(|m| m.until.is_some_and(|t| t > now))
    }

    /// The robot's pose: x, y (cm), heading (degrees).
    pub fn pose(&self) -> (f64, f64, f64) {
        let (x, y, h) = self.state.lock().expect("fake kernel state").pose;
        (x, y, h.to_degrees())
    }
}

impl Drop for FakeEv3 {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// What the light sensor sees from `pose`: brighter near the lamp and facing it.
fn light_at(pose: (f64, f64, f64)) -> f64 {
    let (dx, dy) = (LAMP.0 - pose.0, LAMP.1 - pose.1);
    let distance = (dx * dx + dy * dy).sqrt();
    let off_axis = (dy.atan2(dx) - pose.2).cos().max(0.0);
    (100.0 * 40.0 / (40.0 + distance) * (0.3 + 0.7 * off_axis)).clamp(0.0, 100.0)
}

fn kernel(state: &Mutex<KernelState>, stop: &AtomicBool) {
    let tick = Duration::from_millis(1);
    let mut last = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(tick);
        let now = Instant::now();
        step(state, (now - last).as_secs_f64());
        last = now;
    }
}

/// One tick of the fake kernel, `dt` seconds after the last.
fn step(state: &Mutex<KernelState>, dt: f64) {
    let now = Instant::now();
    {
        let mut s = state.lock().expect("fake kernel state");
        let devices = s.devices.clone();
        let motor_devices: Vec<&Device> = devices
            .iter()
            .filter(|d| d.class == "tacho-motor")
            .collect();
        let mut travel = [0.0; 2];
        for (i, device) in motor_devices.iter().enumerate().take(2) {
            let dir = &device.dir;
            if !dir.exists() {
                s.motors[i].until = None;
                continue;
            }
            let command = read(&dir.join("command"));
            if !command.is_empty() {
                write(&dir.join("command"), "");
                let port = device
                    .address
                    .rsplit(':')
                    .next()
                    .unwrap_or_default()
                    .to_string();
                s.commands.push(format!("{port} {command}"));
                let motor = &mut s.motors[i];
                match command.as_str() {
                    "run-timed" => {
                        motor.speed_sp = read(&dir.join("speed_sp")).parse().unwrap_or(0.0);
                        let ms: u64 = read(&dir.join("time_sp")).parse().unwrap_or(0);
                        motor.until = Some(now + Duration::from_millis(ms));
                    }
                    _ => motor.until = None,
                }
            }
            let motor = &mut s.motors[i];
            let running = motor.until.is_some_and(|t| t > now);
            if !running {
                motor.until = None;
            }
            if running && !motor.stalled {
                let counts = motor.speed_sp * dt;
                motor.position += counts;
                travel[i] = counts / COUNTS_PER_CM;
            }
            let flags = match (running, motor.stalled) {
                (true, true) => "running stalled",
                (true, false) => "running",
                _ => "",
            };
            write(&dir.join("state"), flags);
            write(
                &dir.join("position"),
                &format!("{}", motor.position.round() as i64),
            );
        }
        // Differential drive: outA is the left wheel, outB the right.
        let (x, y, h) = s.pose;
        let forward = (travel[0] + travel[1]) / 2.0;
        let turn = (travel[1] - travel[0]) / AXLE_CM;
        s.pose = (x + forward * h.cos(), y + forward * h.sin(), h + turn);
        let light = light_at(s.pose);
        for device in devices
            .iter()
            .filter(|d| d.class == "lego-sensor" && d.dir.exists())
        {
            let value = match device.driver.as_str() {
                "lego-nxt-light" => format!("{}", (light * 10.0).round() as i64),
                "lego-ev3-color" => format!("{}", light.round() as i64),
                _ => "0".to_string(),
            };
            write(&device.dir.join("value0"), &value);
        }
    }
}
