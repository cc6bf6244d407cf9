//! The bridge's motor log: every interval in which the motors were driven, with the command
//! that drove them, and every stop. Written line by line (unbuffered, so a killed bridge loses
//! nothing it logged), appended to by a respawned bridge, read by the invariant checks.
//!
//! CSV columns: `event,time_ns,seq,command_stamp_ns,deadline_ns,duration_ms,left_cm_s,
//! right_cm_s,flags`; events are `drive` (an interval of `duration_ms` starts at `time_ns`),
//! `stop` (the motors were stopped: a stop command, a safe stop, or the bridge ending) and
//! `start` (a bridge process began driving, fresh or resumed).

use std::io::Write;
use std::path::{Path, PathBuf};

use phototaxis_types::payloads::MotorCommand;

pub const FILE_NAME: &str = "motor-log.csv";
const HEADER: &str =
    "event,time_ns,seq,command_stamp_ns,deadline_ns,duration_ms,left_cm_s,right_cm_s,flags";

pub fn path(run_dir: &Path) -> PathBuf {
    run_dir.join(FILE_NAME)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotorEvent {
    Start,
    Drive,
    Stop,
}

impl MotorEvent {
    fn as_str(self) -> &'static str {
        match self {
            MotorEvent::Start => "start",
            MotorEvent::Drive => "drive",
            MotorEvent::Stop => "stop",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorLogEntry {
    pub event: MotorEvent,
    pub time_ns: u64,
    pub seq: u64,
    pub command_stamp_ns: u64,
    pub deadline_ns: u64,
    pub duration_ms: u32,
    pub wheel_speed: [f64; 2],
    pub flags: u32,
}

impl MotorLogEntry {
    /// Age of the driving command when the interval started.
    pub fn command_age_ms(&self) -> f64 {
        self.time_ns.saturating_sub(self.command_stamp_ns) as f64 / 1e6
    }

    /// True when a drive interval started on a command past its deadline.
    pub fn drove_on_expired_command(&self) -> bool {
        self.event == MotorEvent::Drive && self.time_ns > self.deadline_ns
    }
}

#[derive(Debug)]
pub struct MotorLog {
    file: std::fs::File,
}

impl MotorLog {
    /// Opens the log for appending, writing the header if the file is new.
    pub fn open(run_dir: &Path) -> std::io::Result<Self> {
        let path = path(run_dir);
        let new = !path.exists();
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)?;
        if new {
            writeln!(file, "{HEADER}")?;
        }
        Ok(Self { file })
    }

    /// One line, written with a single `write` so a kill never leaves half a line.
    pub fn record(
        &mut self,
        event: MotorEvent,
        time_ns: u64,
        seq: u64,
        command: Option<&MotorCommand>,
    ) {
        let (stamp, deadline, duration, speed, flags) =
            command.map_or((0, 0, 0, [0.0; 2], 0), |c| {
                (
                    c.stamp_ns,
                    c.deadline_ns,
                    c.duration_ms,
                    c.wheel_speed,
                    c.flags,
                )
            });
        // A fixed-size stack buffer keeps the per-step path free of allocation.
        let mut line = [0u8; 256];
        let mut cursor = std::io::Cursor::new(&mut line[..]);
        let _ = writeln!(
            cursor,
            "{},{time_ns},{seq},{stamp},{deadline},{duration},{},{},{flags}",
            event.as_str(),
            FourDecimals(speed[0]),
            FourDecimals(speed[1])
        );
        let len = cursor.position() as usize;
        if let Err(e) = self.file.write_all(&line[..len]) {
            tracing::warn!("cannot write the motor log: {e}");
        }
    }
}

/// A number with four decimals, as `{:.4}` writes it, from integers: `{:.4}` takes the float
/// formatter's exact big-number path for most speeds (`core::fmt::write` was 10.3 % of the
/// bridge's samples under `perf record` in block mode, 5.0 % with this); a halfway case may
/// round the other way, which no reader minds.
struct FourDecimals(f64);

impl std::fmt::Display for FourDecimals {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let x = self.0;
        // Up to here x * 10^4 is an exact integer count; anything larger is no wheel speed.
        if !x.is_finite() || x.abs() >= 1e11 {
            return write!(f, "{x:.4}");
        }
        let scaled = (x.abs() * 1e4).round() as u64;
        let sign = if x < 0.0 && scaled != 0 { "-" } else { "" };
        write!(f, "{sign}{}.{:04}", scaled / 10_000, scaled % 10_000)
    }
}

/// Reads a motor log; the error names the file and line.
pub fn read(run_dir: &Path) -> Result<Vec<MotorLogEntry>, String> {
    let path = path(run_dir);
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut entries = Vec::new();
    for (n, line) in text.lines().enumerate().skip(1) {
        let bad = |what: &str| format!("{} line {}: {what}: {line:?}", path.display(), n + 1);
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 9 {
            // A line cut by a kill is not an interval that ran.
            if n + 1 == text.lines().count() {
                continue;
            }
            return Err(bad("expected 9 columns"));
        }
        let event = match f[0] {
            "start" => MotorEvent::Start,
            "drive" => MotorEvent::Drive,
            "stop" => MotorEvent::Stop,
            _ => return Err(bad("unknown event")),
        };
        let int = |i: usize| f[i].parse::<u64>().map_err(|_| bad("not an integer"));
        let float = |i: usize| f[i].parse::<f64>().map_err(|_| bad("not a number"));
        entries.push(MotorLogEntry {
            event,
            time_ns: int(1)?,
            seq: int(2)?,
            command_stamp_ns: int(3)?,
            deadline_ns: int(4)?,
            duration_ms: int(5)? as u32,
            wheel_speed: [float(6)?, float(7)?],
            flags: int(8)? as u32,
        });
    }
    Ok(entries)
}

#[cfg(test)]
mod tests {
    use super::FourDecimals;

    #[test]
    fn four_decimals_are_what_the_float_formatter_writes() {
        for x in [
            0.0,
            12.5,
            -12.5,
            400.0,
            -400.0,
            0.00004,
            1.0 / 3.0,
            -2.0 / 3.0,
            99.99994,
        ] {
            assert_eq!(FourDecimals(x).to_string(), format!("{x:.4}"), "{x}");
        }
        // Anything else: the same number to within half the last decimal.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..10_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let x = (state >> 11) as f64 / (1u64 << 53) as f64 * 2000.0 - 1000.0;
            let written: f64 = FourDecimals(x).to_string().parse().unwrap();
            assert!(
                (written - x).abs() <= 0.5e-4 + 1e-9,
                "{x} written {written}"
            );
        }
        assert_eq!(FourDecimals(f64::NAN).to_string(), "NaN");
    }
}
