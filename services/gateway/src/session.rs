//! Opening a Zenoh session for the gateway or a remote verb: the Zenoh config file (TLS,
//! user/password, access control) with the endpoints added, multicast scouting off (a robot
//! is reached where it is told to be), and no endpoint off loopback without TLS or
//! user/password unless the user said `--insecure`.

use std::net::IpAddr;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use zenoh::config::WhatAmI;
use zenoh::Wait;

/// The log filter of a process with a Zenoh session: warnings, but Zenoh's own only from
/// errors up (it warns at every failed connection attempt and retry).
pub const LOG_FILTER: &str =
    "warn,zenoh=error,zenoh_link_tls=error,zenoh_link_tcp=error,zenoh_transport=error";

/// Where a session connects and listens, and how it proves who it is.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Endpoints {
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    /// A Zenoh config file (JSON5) the session starts from.
    pub config_file: Option<PathBuf>,
    pub insecure: bool,
}

impl Endpoints {
    pub fn from_config(z: &phototaxis_types::config::ZenohConfig) -> Self {
        Self {
            connect: z.connect.clone(),
            listen: z.listen.clone(),
            config_file: z.config_file.clone(),
            insecure: z.insecure,
        }
    }
}

/// `--zenoh ENDPOINT [--zenoh-config FILE] [--insecure]` of the remote verbs.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Reach the robot over Zenoh at this endpoint (e.g. `tls/10.0.0.2:7447`), not over
    /// shared memory on this machine.
    #[arg(long = "zenoh", value_name = "ENDPOINT")]
    pub endpoints: Vec<String>,
    /// A Zenoh config file (JSON5) with this client's TLS certificate or user and password.
    #[arg(long, value_name = "FILE", requires = "endpoints")]
    pub zenoh_config: Option<PathBuf>,
    /// Allow an endpoint off loopback without TLS or user/password (telemetry and commands
    /// in the clear).
    #[arg(long, requires = "endpoints")]
    pub insecure: bool,
}

impl ZenohArgs {
    /// The endpoints to use, or `None` for the local (shared-memory) verbs.
    pub fn remote(&self) -> Option<Endpoints> {
        (!self.endpoints.is_empty()).then(|| Endpoints {
            connect: self.endpoints.clone(),
            listen: Vec::new(),
            config_file: self.zenoh_config.clone(),
            insecure: self.insecure,
        })
    }
}

/// The Zenoh config of a session in `mode` (`peer` for a gateway, `client` for a verb).
pub fn zenoh_config(e: &Endpoints, mode: WhatAmI) -> Result<zenoh::Config> {
    let mut config = match &e.config_file {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|err| anyhow!("zenoh config file {}: {err}", path.display()))?,
        None => zenoh::Config::default(),
    };
    let set = |config: &mut zenoh::Config, key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|err| anyhow!("zenoh config {key} = {value}: {err}"))
    };
    set(&mut config, "mode", format!("{:?}", mode.to_str()))?;
    set(&mut config, "scouting/multicast/enabled", "false".into())?;
    if !e.connect.is_empty() {
        set(&mut config, "connect/endpoints", json_list(&e.connect))?;
    }
    if !e.listen.is_empty() {
        set(&mut config, "listen/endpoints", json_list(&e.listen))?;
    } else {
        // Zenoh's default has a peer listen on every interface (`tcp/[::]:0`): a session
        // listens only where it is told to.
        let default = zenoh::Config::default().get_json("listen/endpoints").ok();
        if config.get_json("listen/endpoints").ok() == default {
            set(&mut config, "listen/endpoints", "[]".into())?;
        }
    }
    check_secure(&config, e)?;
    Ok(config)
}

/// Checks a robot's `[zenoh]` section as its gateway will use it (the config file read,
/// endpoints parsed, no endpoint off loopback left open).
pub fn check_gateway(z: &phototaxis_types::config::ZenohConfig) -> Result<()> {
    zenoh_config(&Endpoints::from_config(z), WhatAmI::Peer).map(|_| ())
}

/// The Zenoh config of a router (`phototaxis fleet router`).
pub fn router_config(e: &Endpoints) -> Result<zenoh::Config> {
    zenoh_config(e, WhatAmI::Router)
}

/// Runs a session opened with `config` until SIGTERM or SIGINT (a router routes on its
/// own; nothing else is to be done).
pub fn serve_until_end(config: zenoh::Config) -> Result<()> {
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow!("cannot open the Zenoh router: {e}"))?;
    while phototaxis_runtime::wait::requested_end().is_none() {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("closing the router: {e}"))
}

/// Opens a session (`peer` for a gateway, `client` for a verb).
pub fn open(e: &Endpoints, mode: WhatAmI) -> Result<zenoh::Session> {
    let config = zenoh_config(e, mode)?;
    zenoh::open(config).wait().map_err(|err| {
        anyhow!(
            "cannot open a Zenoh session (connect {:?}, listen {:?}): {err}",
            e.connect,
            e.listen
        )
    })
}

/// Opens a client session, trying again every 200 ms while its endpoints do not answer
/// (a remote learner started before its robot, a proxy beside a gateway that is not
/// listening yet) until `give_up` says so. Once connected, Zenoh connects a client again by
/// itself after a loss, here within a second.
pub fn open_patient(e: &Endpoints, mut give_up: impl FnMut() -> bool) -> Result<zenoh::Session> {
    let config = patient_config(e)?;
    loop {
        match zenoh::open(config.clone()).wait() {
            Ok(session) => return Ok(session),
            Err(err) if give_up() => {
                bail!(
                    "cannot open a Zenoh session (connect {:?}): {err}",
                    e.connect
                )
            }
            Err(_) => std::thread::sleep(std::time::Duration::from_millis(200)),
        }
    }
}

/// A client's config that connects again every 100 ms after a loss, up to 1 s apart:
/// Zenoh's own retry (1 s, backing off to 4 s) would have a robot's set that starts meanwhile
/// wait for its remote learner that long.
fn patient_config(e: &Endpoints) -> Result<zenoh::Config> {
    let mut config = zenoh_config(e, WhatAmI::Client)?;
    let retry = "{ period_init_ms: 100, period_max_ms: 1000 }";
    config
        .insert_json5("connect/retry", retry)
        .map_err(|err| anyhow!("zenoh config connect/retry = {retry}: {err}"))?;
    Ok(config)
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).expect("strings serialise")
}

/// Refuses an endpoint off loopback that is neither TLS nor covered by user/password.
fn check_secure(config: &zenoh::Config, e: &Endpoints) -> Result<()> {
    if e.insecure {
        return Ok(());
    }
    let user = config
        .get_json("transport/auth/usrpwd/user")
        .unwrap_or_default();
    let authenticated = !(user.is_empty() || user == "null");
    let mut endpoints = Vec::new();
    for key in ["connect/endpoints", "listen/endpoints"] {
        let json = config.get_json(key).unwrap_or_default();
        // Either a list, or a map of lists per mode (`{ router: [...], peer: [...] }`).
        let value: serde_json::Value = serde_json::from_str(&json).unwrap_or_default();
        collect_strings(&value, &mut endpoints);
    }
    for endpoint in endpoints {
        let (protocol, host) = split_endpoint(&endpoint)?;
        let secure = matches!(protocol, "tls" | "quic") || authenticated;
        if !secure && !is_loopback(host) {
            bail!(
                "zenoh endpoint {endpoint:?} is off loopback without TLS or user/password \
                 authentication: anyone on that network could read the robot's telemetry and \
                 command it. Use a tls/ endpoint with the fleet's certificates or set \
                 transport.auth.usrpwd in the Zenoh config file (see docs/fleet.md), or pass \
                 --insecure (zenoh.insecure = true) to accept that"
            );
        }
    }
    Ok(())
}

fn collect_strings(value: &serde_json::Value, out: &mut Vec<String>) {
    match value {
        serde_json::Value::String(s) => out.push(s.clone()),
        serde_json::Value::Array(items) => items.iter().for_each(|v| collect_strings(v, out)),
        serde_json::Value::Object(map) => map.values().for_each(|v| collect_strings(v, out)),
        _ => {}
    }
}

/// `tcp/10.0.0.1:7447#iface=...` → (`tcp`, `10.0.0.1`).
fn split_endpoint(endpoint: &str) -> Result<(&str, &str)> {
    let (protocol, rest) = endpoint
        .split_once('/')
        .with_context(|| format!("zenoh endpoint {endpoint:?} has no PROTOCOL/ part"))?;
    let address = rest.split(['#', '?']).next().unwrap_or_default();
    let host = match address.rsplit_once(':') {
        Some((host, _port)) => host,
        None => address,
    };
    Ok((protocol, host.trim_start_matches('[').trim_end_matches(']')))
}

fn is_loopback(host: &str) -> bool {
    host == "localhost" || host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

/// The file a relative `zenoh.config_file` means: beside the robot's config file.
pub fn resolve_beside(config_file: &Path, path: &Path) -> PathBuf {
    if path.is_absolute() {
        path.to_path_buf()
    } else {
        config_file
            .parent()
            .map_or_else(|| path.to_path_buf(), |dir| dir.join(path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn endpoints(connect: &[&str], listen: &[&str]) -> Endpoints {
        Endpoints {
            connect: connect.iter().map(|s| s.to_string()).collect(),
            listen: listen.iter().map(|s| s.to_string()).collect(),
            ..Endpoints::default()
        }
    }

    #[test]
    fn loopback_and_tls_are_accepted_plain_tcp_off_loopback_is_not() {
        let ok = |e: &Endpoints| zenoh_config(e, WhatAmI::Peer).map(|_| ());
        ok(&endpoints(&["tcp/127.0.0.1:7447"], &["tcp/[::1]:7448"])).unwrap();
        ok(&endpoints(&["tls/10.0.0.1:7447"], &[])).unwrap();
        let refused = ok(&endpoints(&[], &["tcp/0.0.0.0:7447"])).unwrap_err();
        let message = refused.to_string();
        assert!(message.contains("\"tcp/0.0.0.0:7447\""), "{message}");
        assert!(message.contains("--insecure"), "{message}");
        let mut insecure = endpoints(&["tcp/10.0.0.1:7447"], &[]);
        insecure.insecure = true;
        ok(&insecure).unwrap();
    }

    #[test]
    fn a_patient_client_tries_again_every_100_ms_up_to_a_second() {
        let config = patient_config(&endpoints(&["tcp/127.0.0.1:7447"], &[])).expect("config");
        let retry = config.get_json("connect/retry").expect("retry");
        let retry: serde_json::Value = serde_json::from_str(&retry).expect("json");
        assert_eq!(
            (&retry["period_init_ms"], &retry["period_max_ms"]),
            (&serde_json::json!(100), &serde_json::json!(1000)),
            "{retry}"
        );
    }

    #[test]
    fn user_and_password_count_as_authentication() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("z.json5");
        std::fs::write(
            &file,
            r#"{ transport: { auth: { usrpwd: { user: "op", password: "pw" } } } }"#,
        )
        .unwrap();
        let mut e = endpoints(&["tcp/10.0.0.1:7447"], &[]);
        e.config_file = Some(file);
        zenoh_config(&e, WhatAmI::Client).unwrap();
    }

    #[test]
    fn a_bad_config_file_is_named() {
        let mut e = endpoints(&["tcp/127.0.0.1:7447"], &[]);
        e.config_file = Some("/nonexistent/z.json5".into());
        let message = zenoh_config(&e, WhatAmI::Client).unwrap_err().to_string();
        assert!(message.contains("/nonexistent/z.json5"), "{message}");
    }
}
