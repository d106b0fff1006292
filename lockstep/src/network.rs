//! Zenoh session settings for a run: peer mode with explicit endpoints, multicast scouting off
//! (a run only talks to the peers it is told about), gossip on so that peers which all connect to
//! one endpoint (the time-master's) find and connect to each other directly.

use zenoh::Config;

use crate::access::Credentials;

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
}

/// A setting Zenoh refused.
#[derive(Debug, thiserror::Error)]
#[error("zenoh configuration `{key}` = {value}: {reason}")]
pub struct ConfigError {
    pub key: String,
    pub value: String,
    pub reason: String,
}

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
        let mut settings = vec![
            ("mode", "\"peer\"".to_string()),
            ("scouting/multicast/enabled", "false".to_string()),
            ("scouting/gossip/enabled", "true".to_string()),
            // One side of each pair connects: redundant links break the low-latency transport.
            (
                "scouting/gossip/autoconnect_strategy",
                "{peer: {to_router: \"always\", to_peer: \"greater-zid\"}}".to_string(),
            ),
            ("listen/endpoints", json_list(&endpoints(&self.listen))),
            ("connect/endpoints", json_list(&endpoints(&self.connect))),
            // Retry soon: services may start before the endpoint they connect to listens.
            (
                "connect/retry",
                "{period_init_ms: 20, period_max_ms: 500, period_increase_factor: 2}".to_string(),
            ),
        ];
        if self.lowlatency {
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
