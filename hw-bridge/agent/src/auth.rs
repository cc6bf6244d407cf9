//! The robot link's authentication, for an agent reachable from a network: a pre-shared key
//! (a file only its owner may read, on the brick and beside the bridge), a challenge-response
//! when the bridge connects, and a MAC on every line after it.
//!
//! At connect the agent sends `HELLO phototaxis-link/1 <nonce>` (32 fresh random bytes); the
//! bridge answers `AUTH <proof>` and the agent `OK <proof>`: HMAC-SHA256 of the nonce under
//! the key, one per direction, so each side shows the other that it holds the key without
//! sending it, and an answer recorded on one connection is worth nothing on the next. Every
//! line after that ends with ` <mac>`: HMAC-SHA256 over the nonce, the direction, the line's
//! number on this connection and the line itself, truncated to 128 bits. A line replayed,
//! reordered, altered, or sent without a MAC does not verify and ends the connection.

use std::io::Read;
use std::path::Path;

use hmac::{Hmac, Mac};
use sha2::Sha256;

type HmacSha256 = Hmac<Sha256>;

/// What the agent says first on an authenticated link.
pub const HELLO: &str = "HELLO phototaxis-link/1";
/// The shortest key accepted, in bytes.
pub const MIN_KEY: usize = 32;
/// Bytes of a line's MAC (hex: twice as many characters).
const MAC_BYTES: usize = 16;

/// Which way a line goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    ToAgent,
    ToBridge,
}

impl Direction {
    fn tag(self) -> &'static [u8] {
        match self {
            Direction::ToAgent => b"to-agent",
            Direction::ToBridge => b"to-bridge",
        }
    }
}

/// The pre-shared key.
#[derive(Clone)]
pub struct Key(Vec<u8>);

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Key(..)")
    }
}

impl Key {
    /// The key in `path`: its bytes, surrounding white space taken off. Refused when others
    /// may read the file or it holds fewer than [`MIN_KEY`] bytes; the error names the file.
    pub fn load(path: &Path) -> Result<Self, String> {
        use std::os::unix::fs::PermissionsExt;
        let meta =
            std::fs::metadata(path).map_err(|e| format!("key file {}: {e}", path.display()))?;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(format!(
                "key file {} may be read by others (mode {mode:o}): `chmod 600 {}`",
                path.display(),
                path.display()
            ));
        }
        let bytes = std::fs::read(path).map_err(|e| format!("key file {}: {e}", path.display()))?;
        let key = bytes.trim_ascii().to_vec();
        if key.len() < MIN_KEY {
            return Err(format!(
                "key file {} holds {} bytes, fewer than {MIN_KEY} (make one with \
                 `openssl rand -hex 32 > FILE; chmod 600 FILE`)",
                path.display(),
                key.len()
            ));
        }
        Ok(Self(key))
    }

    /// A key of these bytes (tests).
    pub fn from_bytes(bytes: &[u8]) -> Self {
        Self(bytes.to_vec())
    }

    fn mac(&self) -> HmacSha256 {
        HmacSha256::new_from_slice(&self.0).expect("HMAC takes a key of any length")
    }
}

/// Why a line did not pass.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AuthError(pub String);

impl std::fmt::Display for AuthError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Option<Vec<u8>> {
    if !text.len().is_multiple_of(2) || !text.is_ascii() {
        return None;
    }
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).ok())
        .collect()
}

/// 32 bytes from the kernel's random source.
fn fresh_nonce() -> std::io::Result<[u8; 32]> {
    let mut nonce = [0u8; 32];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut nonce)?;
    Ok(nonce)
}

/// One authenticated connection: its nonce and the lines counted each way.
#[derive(Debug)]
pub struct Session {
    key: Key,
    nonce: Vec<u8>,
    sent: u64,
    received: u64,
    /// The direction this side sends in.
    sends: Direction,
}

impl Session {
    fn proof(&self, who: &[u8]) -> HmacSha256 {
        let mut mac = self.key.mac();
        mac.update(b"phototaxis-link/1 ");
        mac.update(who);
        mac.update(&self.nonce);
        mac
    }

    /// The agent's side: a fresh nonce and the HELLO line to send.
    pub fn agent(key: &Key) -> std::io::Result<(Self, String)> {
        let nonce = fresh_nonce()?.to_vec();
        let hello = format!("{HELLO} {}", hex(&nonce));
        Ok((
            Self {
                key: key.clone(),
                nonce,
                sent: 0,
                received: 0,
                sends: Direction::ToBridge,
            },
            hello,
        ))
    }

    /// The agent checks the bridge's `AUTH` line; the `OK` line to answer with.
    pub fn check_auth(&self, line: &str) -> Result<String, AuthError> {
        let proof = line
            .trim_end()
            .strip_prefix("AUTH ")
            .and_then(unhex)
            .ok_or_else(|| AuthError(format!("no AUTH line: {:?}", truncated(line))))?;
        self.proof(b"bridge")
            .verify_slice(&proof)
            .map_err(|_| AuthError("wrong key (the AUTH proof does not verify)".into()))?;
        Ok(format!(
            "OK {}",
            hex(&self.proof(b"agent").finalize().into_bytes())
        ))
    }

    /// The bridge's side: from the agent's HELLO line, the session and the AUTH line.
    pub fn bridge(key: &Key, hello: &str) -> Result<(Self, String), AuthError> {
        let nonce = hello
            .trim_end()
            .strip_prefix(HELLO)
            .and_then(|rest| rest.strip_prefix(' '))
            .and_then(unhex)
            .filter(|n| n.len() == 32)
            .ok_or_else(|| {
                AuthError(format!(
                    "the agent did not greet with {HELLO:?} and a nonce (it said {:?}; does it \
                     run without --key?)",
                    truncated(hello)
                ))
            })?;
        let session = Self {
            key: key.clone(),
            nonce,
            sent: 0,
            received: 0,
            sends: Direction::ToAgent,
        };
        let auth = format!(
            "AUTH {}",
            hex(&session.proof(b"bridge").finalize().into_bytes())
        );
        Ok((session, auth))
    }

    /// The bridge checks the agent's `OK` line (the agent holds the key too).
    pub fn check_ok(&self, line: &str) -> Result<(), AuthError> {
        let proof = line
            .trim_end()
            .strip_prefix("OK ")
            .and_then(unhex)
            .ok_or_else(|| AuthError(format!("the agent refused: {}", truncated(line))))?;
        self.proof(b"agent")
            .verify_slice(&proof)
            .map_err(|_| AuthError("the agent's proof does not verify: another key".into()))
    }

    fn line_mac(&self, direction: Direction, number: u64, payload: &str) -> HmacSha256 {
        let mut mac = self.key.mac();
        mac.update(&self.nonce);
        mac.update(direction.tag());
        mac.update(&number.to_be_bytes());
        mac.update(payload.as_bytes());
        mac
    }

    /// `payload` with its MAC, as this side sends it.
    pub fn seal(&mut self, payload: &str) -> String {
        let mac = self.line_mac(self.sends, self.sent, payload).finalize();
        self.sent += 1;
        format!("{payload} {}", hex(&mac.into_bytes()[..MAC_BYTES]))
    }

    /// The payload of a line the other side sent, if its MAC verifies as the next line.
    pub fn open<'a>(&mut self, line: &'a str) -> Result<&'a str, AuthError> {
        let line = line.trim_end_matches(['\r', '\n']);
        let (payload, mac) = line
            .rsplit_once(' ')
            .ok_or_else(|| AuthError(format!("a line without a MAC: {:?}", truncated(line))))?;
        let mac = unhex(mac)
            .filter(|m| m.len() == MAC_BYTES)
            .ok_or_else(|| AuthError(format!("a line without a MAC: {:?}", truncated(line))))?;
        let from = match self.sends {
            Direction::ToAgent => Direction::ToBridge,
            Direction::ToBridge => Direction::ToAgent,
        };
        self.line_mac(from, self.received, payload)
            .verify_truncated_left(&mac)
            .map_err(|_| {
                AuthError(format!(
                    "line {} does not verify (replayed, reordered or altered): {:?}",
                    self.received,
                    truncated(payload)
                ))
            })?;
        self.received += 1;
        Ok(payload)
    }
}

/// At most 80 characters of `line`, for messages.
fn truncated(line: &str) -> String {
    line.trim_end().chars().take(80).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(agent_key: &Key, bridge_key: &Key) -> Result<(Session, Session), AuthError> {
        let (agent, hello) = Session::agent(agent_key).expect("nonce");
        let (bridge, auth) = Session::bridge(bridge_key, &hello)?;
        let ok = agent.check_auth(&auth)?;
        bridge.check_ok(&ok)?;
        Ok((agent, bridge))
    }

    #[test]
    fn both_sides_prove_the_key_and_every_line_verifies_once_in_order() {
        let key = Key::from_bytes(&[7; 32]);
        let (mut agent, mut bridge) = pair(&key, &key).expect("authenticated");
        let drive = bridge.seal("DRIVE 1 10.0000 10.0000 450");
        assert_eq!(agent.open(&drive), Ok("DRIVE 1 10.0000 10.0000 450"));
        assert!(agent.open(&drive).is_err(), "a replayed line");
        let reply = agent.seal("DONE 1");
        assert_eq!(bridge.open(&reply), Ok("DONE 1"));
        let (one, two) = (bridge.seal("PING 2"), bridge.seal("PING 3"));
        assert!(agent.open(&two).is_err(), "a line out of order");
        let _ = one;
        let mut altered = bridge.seal("DRIVE 4 10.0000 10.0000 450");
        altered = altered.replacen("10.0000", "25.0000", 1);
        assert!(agent.open(&altered).is_err(), "an altered line");
        assert!(agent.open("PING 5").is_err(), "a line without a MAC");
    }

    #[test]
    fn a_wrong_key_fails_either_way_and_an_old_answer_fails_on_a_new_nonce() {
        let (right, wrong) = (Key::from_bytes(&[1; 32]), Key::from_bytes(&[2; 32]));
        let e = pair(&right, &wrong).expect_err("wrong key");
        assert!(e.0.contains("wrong key"), "{e}");
        let (agent, hello) = Session::agent(&right).expect("nonce");
        let (_, auth) = Session::bridge(&right, &hello).expect("hello");
        let (next, _) = Session::agent(&right).expect("nonce");
        assert!(
            next.check_auth(&auth).is_err(),
            "an AUTH line replayed on a new connection"
        );
        assert!(agent.check_auth(&auth).is_ok());
        assert!(Session::bridge(&right, "PONG 1").is_err());
    }

    #[test]
    fn a_key_file_others_may_read_or_too_short_is_refused_by_name() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("robot.key");
        std::fs::write(&path, "ab".repeat(32) + "\n").expect("write");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).expect("chmod");
        let e = Key::load(&path).expect_err("readable by others");
        assert!(e.contains("robot.key") && e.contains("644"), "{e}");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).expect("chmod");
        assert!(Key::load(&path).is_ok());
        std::fs::write(&path, "short").expect("write");
        let e = Key::load(&path).expect_err("short");
        assert!(e.contains("5 bytes"), "{e}");
    }
}
