//! Resume files: the state a respawned process continues from.
//!
//! When a process of the set dies, the launcher still holds the newest samples that process
//! published (it taps their streams without waking on them). Before the respawn it writes the
//! newest one — the bridge's last frame, the learner's last state, the watchdog's last
//! verdict — as TOML to `<run folder>/resume/<role>.toml` and passes it with `--resume`.

use serde::de::DeserializeOwned;
use serde::Serialize;
use std::path::{Path, PathBuf};

use phototaxis_types::names::Role;

/// Where the resume file of `role` lives in a run folder.
pub fn path(run_dir: &Path, role: Role) -> PathBuf {
    run_dir
        .join("resume")
        .join(format!("{}.toml", role.as_str()))
}

/// Writes `state` atomically (temporary file, fsync, rename), so a reader never sees half.
pub fn write<T: Serialize>(path: &Path, state: &T) -> std::io::Result<()> {
    use std::io::Write;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let text = toml::to_string(state).map_err(std::io::Error::other)?;
    let tmp = path.with_extension("toml.tmp");
    let mut file = std::fs::File::create(&tmp)?;
    file.write_all(text.as_bytes())?;
    file.sync_all()?;
    std::fs::rename(&tmp, path)
}

/// Reads a resume file; the error names the file and what is wrong.
pub fn read<T: DeserializeOwned>(path: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("resume file {}: cannot read it: {e}", path.display()))?;
    toml::from_str(&text).map_err(|e| format!("resume file {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use phototaxis_types::payloads::RawFrame;

    #[test]
    fn frames_round_trip_including_nan() {
        let dir = tempfile_dir();
        let frame = RawFrame {
            seq: 42,
            stamp_ns: 7,
            light: [60.0, 61.0, f64::NAN],
            pose: [1.5, -2.0, 30.0],
            episode: 3,
            flags: 1,
            run: 2,
            reserved: 0,
        };
        let path = path(&dir, Role::Bridge);
        write(&path, &frame).unwrap();
        let back: RawFrame = read(&path).unwrap();
        assert_eq!(
            (back.seq, back.pose, back.episode, back.run),
            (42, [1.5, -2.0, 30.0], 3, 2)
        );
        assert!(back.light[2].is_nan());
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn garbage_names_the_file() {
        let dir = tempfile_dir();
        let path = dir.join("bad.toml");
        std::fs::write(&path, "seq = \"x\"").unwrap();
        let err = read::<RawFrame>(&path).unwrap_err();
        assert!(err.contains("bad.toml"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }

    fn tempfile_dir() -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "px-resume-{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }
}
