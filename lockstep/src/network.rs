//! Zenoh session settings for a run: peer mode with explicit endpoints, multicast scouting off
//! (a run only talks to the peers it is told about), gossip on so that peers which all connect to
//! one endpoint (the time-master's) find and connect to each other directly. Across hosts, each
//! process is instead a client of its site's router and the routers link to each other
//! ([`Mode`], docs/hosts.md).

use zenoh::Config;

use crate::access::Credentials;

/// How a process takes part in a run's Zenoh network.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// A peer: it listens, connects to the endpoints given, and gossip connects it directly to
    /// every other peer that connects to the same endpoint (a run on one host or one network).
    #[default]
    Peer,
    /// A client of the router it connects to: it listens nowhere, learns no other address, and
    /// everything it sends or receives goes through that router (a host behind a router). A
    /// peer behind a router is no substitute: Zenoh 1.10.2 routes nothing between two peers of
    /// one router that have no link of their own (docs/hosts.md).
    Client,
    /// A Zenoh router (`skidsim router`): it forwards between its clients and the routers it is
    /// linked to, and connects only to the endpoints given (no gossip).
    #[value(skip)]
    Router,
}

impl Mode {
    /// Zenoh's name of the mode.
    pub fn zenoh_name(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// How long a client waits for its router when its session opens; it then fails with Zenoh's
/// "Unable to connect" (a peer or a router keeps trying in the background instead).
const CLIENT_CONNECT_TIMEOUT_MS: u64 = 30_000;

/// Where a participant listens and whom it connects to.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct NetworkOptions {
    /// Zenoh endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to.
    pub connect: Vec<String>,
    /// Zenoh's low-latency transport; every peer of the run must agree on it.
    pub lowlatency: bool,
    /// A Zenoh JSON5 configuration file to start from.
    pub config_file: Option<std::path::PathBuf>,
    /// Run secured with the credentials in this folder ([`crate::access`]): mutual TLS on every
    /// endpoint and the run's access control.
    pub credentials: Option<std::path::PathBuf>,
    /// Peer (the default), client of a router, or router.
    pub mode: Mode,
}

/// A setting Zenoh refused.
#[derive(Debug, thiserror::Error)]
#[error("zenoh configuration `{key}` = {value}: {reason}")]
pub struct ConfigError {
    pub key: String,
    pub value: String,
    pub reason: String,
}

/// Zenoh reads each link into buffers of one batch (64 KiB) from a pool of `buffer_size / batch`
/// buffers, one by default. A received sample keeps its buffer until the participant has read it,
/// so with one buffer the next read found the pool empty and allocated and zeroed a fresh 64 KiB
/// (docs/speed.md). Four buffers per link leave one free.
const RX_BUFFER_BYTES: usize = 4 * 65_535;

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

impl NetworkOptions {
    /// Refuses to run as `name` with another identity's credentials.
    pub fn check_identity(&self, name: &str) -> Result<(), String> {
        match &self.credentials {
            Some(dir) => Credentials::open(dir)
                .map_err(|e| e.to_string())?
                .check_name(name),
            None => Ok(()),
        }
    }

    /// The Zenoh configuration for these options.
    pub fn zenoh_config(&self) -> Result<Config, ConfigError> {
        let mut config = match &self.config_file {
            Some(path) => Config::from_file(path).map_err(|e| ConfigError {
                key: "config file".into(),
                value: path.display().to_string(),
                reason: e.to_string(),
            })?,
            None => Config::default(),
        };
        let credentials = self
            .credentials
            .as_deref()
            .map(Credentials::open)
            .transpose()?;
        let endpoints = |list: &[String]| -> Vec<String> {
            match credentials {
                Some(_) => list.iter().map(|e| Credentials::endpoint(e)).collect(),
                None => list.to_vec(),
            }
        };
        let peer = self.mode == Mode::Peer;
        // A client listens nowhere: its router is its only link.
        let listen = match self.mode {
            Mode::Client => vec![],
            Mode::Peer | Mode::Router => endpoints(&self.listen),
        };
        let mut settings = vec![
            ("mode", format!("{:?}", self.mode.zenoh_name())),
            ("transport/link/rx/buffer_size", RX_BUFFER_BYTES.to_string()),
            ("scouting/multicast/enabled", "false".to_string()),
            // Routers and their clients use the links they are given, nothing else.
            ("scouting/gossip/enabled", peer.to_string()),
            ("listen/endpoints", json_list(&listen)),
            ("connect/endpoints", json_list(&endpoints(&self.connect))),
            // Retry soon: services may start before the endpoint they connect to listens, and a
            // router comes back soon after a restart.
            (
                "connect/retry",
                "{period_init_ms: 20, period_max_ms: 500, period_increase_factor: 2}".to_string(),
            ),
        ];
        match self.mode {
            // One side of each pair connects: redundant links break the low-latency transport.
            Mode::Peer => settings.push((
                "scouting/gossip/autoconnect_strategy",
                "{peer: {to_router: \"always\", to_peer: \"greater-zid\"}}".to_string(),
            )),
            // Zenoh's client tries its router once at open by default: wait for it instead.
            Mode::Client => {
                settings.push(("connect/timeout_ms", CLIENT_CONNECT_TIMEOUT_MS.to_string()))
            }
            // A router stamps every sample with its clock by default; nothing here reads stamps.
            Mode::Router => settings.push(("timestamping/enabled", "false".to_string())),
        }
        if std::env::var("ZENOH_RUNTIME").is_ok_and(|r| r.contains("tx:(handover")) {
            tracing::warn!(
                "ZENOH_RUNTIME hands tx over to rx: a put inside a callback can then wait for \
                 its link's tx task until Zenoh closes the link (docs/speed.md, Zenoh's \
                 runtime); give tx a thread of its own"
            );
        }
        if self.lowlatency {
            if std::env::var("ZENOH_RUNTIME").is_ok_and(|r| r.contains("handover")) {
                tracing::warn!(
                    "ZENOH_RUNTIME hands a pool over with the low-latency transport: Zenoh 1.10.2 \
                     stalled with that now and then (docs/speed.md); give each pool a thread"
                );
            }
            settings.push(("transport/unicast/lowlatency", "true".to_string()));
            settings.push(("transport/unicast/qos/enabled", "false".to_string()));
        }
        for (key, value) in settings {
            config.insert_json5(key, &value).map_err(|e| ConfigError {
                key: key.into(),
                value,
                reason: e.to_string(),
            })?;
        }
        if let Some(credentials) = &credentials {
            credentials.apply(&mut config)?;
        }
        Ok(config)
    }
}

/// Where ports are picked when the system's ephemeral range cannot be read.
const EPHEMERAL_START: u16 = 32768;
/// The lowest port [`free_loopback_port`] picks: clear of the well-known and most registered ones.
const PICKED_FROM: u16 = 16384;

/// The first port of the system's ephemeral range (Linux: `ip_local_port_range`).
fn ephemeral_start() -> u16 {
    std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|text| text.split_whitespace().next()?.parse().ok())
        .unwrap_or(EPHEMERAL_START)
}

/// A loopback TCP port free now, for a listener started a moment later. It is picked below the
/// ephemeral range: ports of that range are also handed to every `:0` listener and outgoing
/// connection on the machine, so one found free there can be taken before its listener binds it
/// (seen with runs started in parallel: "Address already in use" at the time-master's start).
/// Falls back to a port of the system's choosing when that range holds no free port.
pub fn free_loopback_port() -> std::io::Result<u16> {
    use std::hash::{BuildHasher, Hasher};
    use std::net::TcpListener;
    let top = ephemeral_start();
    if top > PICKED_FROM {
        let span = u64::from(top - PICKED_FROM);
        let seed = std::collections::hash_map::RandomState::new();
        for attempt in 0..64u32 {
            let mut h = seed.build_hasher();
            h.write_u32(attempt);
            h.write_u32(std::process::id());
            let port = PICKED_FROM + (h.finish() % span) as u16;
            if TcpListener::bind(("127.0.0.1", port)).is_ok() {
                return Ok(port);
            }
        }
    }
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_free_port_is_below_the_ephemeral_range_and_can_be_bound() {
        let port = free_loopback_port().unwrap();
        if ephemeral_start() > PICKED_FROM {
            assert!((PICKED_FROM..ephemeral_start()).contains(&port), "{port}");
        }
        std::net::TcpListener::bind(("127.0.0.1", port)).unwrap();
    }

    #[test]
    fn ports_picked_in_a_row_differ() {
        let ports: std::collections::BTreeSet<u16> =
            (0..8).map(|_| free_loopback_port().unwrap()).collect();
        assert!(ports.len() > 1, "{ports:?}");
    }
}
