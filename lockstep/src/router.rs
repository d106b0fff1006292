//! A Zenoh router for a run whose hosts are apart (docs/hosts.md): the services of a site are its
//! clients ([`Mode::Client`]), and it links to the routers of the other sites. Secured, it
//! presents its own certificate and enforces the run's access control on what it receives, as
//! every peer does ([`crate::access`]), so a router is a link like any other.

use std::path::PathBuf;

use zenoh::{Session, Wait};

use crate::access::Credentials;
use crate::network::{Mode, NetworkOptions};

/// Where a router listens, which routers it links to, and its credentials.
#[derive(Clone, Debug, Default)]
pub struct RouterOptions {
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub credentials: Option<PathBuf>,
}

/// Why a router did not start.
#[derive(Debug, thiserror::Error)]
pub enum RouterError {
    /// Its options or credentials are wrong.
    #[error("{0}")]
    Config(String),
    /// Zenoh could not open it (e.g. an endpoint already taken).
    #[error("the router did not start: {0}")]
    Open(String),
}

/// A running router; it stops when closed or dropped.
pub struct Router {
    session: Session,
}

impl Router {
    /// Starts a router: it listens on every endpoint before this returns, and links to the
    /// routers of `connect` in the background, trying again until they answer.
    pub fn open(options: &RouterOptions) -> Result<Router, RouterError> {
        if options.listen.is_empty() {
            return Err(RouterError::Config(
                "a router needs an endpoint to listen on".into(),
            ));
        }
        if let Some(dir) = &options.credentials {
            Credentials::open(dir)
                .map_err(|e| RouterError::Config(e.to_string()))?
                .check_router()
                .map_err(RouterError::Config)?;
        }
        let network = NetworkOptions {
            listen: options.listen.clone(),
            connect: options.connect.clone(),
            credentials: options.credentials.clone(),
            mode: Mode::Router,
            ..NetworkOptions::default()
        };
        let config = network
            .zenoh_config()
            .map_err(|e| RouterError::Config(e.to_string()))?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| RouterError::Open(e.to_string()))?;
        Ok(Router { session })
    }

    /// The router's Zenoh id.
    pub fn zid(&self) -> String {
        self.session.info().zid().wait().to_string()
    }

    /// The Zenoh ids of the routers it is linked to now.
    pub fn linked_routers(&self) -> Vec<String> {
        self.session
            .info()
            .routers_zid()
            .wait()
            .map(|z| z.to_string())
            .collect()
    }

    pub fn close(self) {
        let _ = self.session.close().wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::free_loopback_port;

    /// Two clients of two linked routers hear each other, and so do two clients of one router.
    #[test]
    fn clients_of_linked_routers_hear_each_other() {
        let endpoint = |port: u16| format!("tcp/127.0.0.1:{port}");
        let (a, b) = (free_loopback_port().unwrap(), free_loopback_port().unwrap());
        let router_a = Router::open(&RouterOptions {
            listen: vec![endpoint(a)],
            ..RouterOptions::default()
        })
        .unwrap();
        let router_b = Router::open(&RouterOptions {
            listen: vec![endpoint(b)],
            connect: vec![endpoint(a)],
            ..RouterOptions::default()
        })
        .unwrap();
        let client = |port: u16| {
            let network = NetworkOptions {
                listen: vec!["tcp/127.0.0.1:0".into()],
                connect: vec![endpoint(port)],
                mode: Mode::Client,
                ..NetworkOptions::default()
            };
            zenoh::open(network.zenoh_config().unwrap()).wait().unwrap()
        };
        let (sender, near, far) = (client(a), client(a), client(b));
        let key = "skidsim/router-test/data/state";
        let near_sub = near.declare_subscriber(key).wait().unwrap();
        let far_sub = far.declare_subscriber(key).wait().unwrap();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        let (mut near_heard, mut far_heard) = (false, false);
        while !(near_heard && far_heard) {
            assert!(
                std::time::Instant::now() < deadline,
                "not heard through the routers: near {near_heard}, far {far_heard}"
            );
            sender.put(key, "x").wait().unwrap();
            let wait = std::time::Duration::from_millis(50);
            near_heard |= near_sub.recv_timeout(wait).unwrap().is_some();
            far_heard |= far_sub.recv_timeout(wait).unwrap().is_some();
        }
        assert_eq!(router_b.linked_routers(), vec![router_a.zid()]);
        for s in [sender, near, far] {
            let _ = s.close().wait();
        }
        router_b.close();
        router_a.close();
    }

    #[test]
    fn a_router_needs_an_endpoint_and_a_router_identity() {
        assert!(matches!(
            Router::open(&RouterOptions::default()),
            Err(RouterError::Config(_))
        ));
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("creds");
        let plant = crate::access::parse_participants(&["plant=plant"]).unwrap();
        crate::access::write_credentials(&dir, &plant, &["site".to_string()], 1).unwrap();
        let port = free_loopback_port().unwrap();
        let options = |identity: &str| RouterOptions {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            credentials: Some(dir.join(identity)),
            ..RouterOptions::default()
        };
        match Router::open(&options("plant")) {
            Err(RouterError::Config(e)) => assert!(e.contains("not a router's"), "{e}"),
            other => panic!(
                "a participant's credentials made a router: {:?}",
                other.is_ok()
            ),
        }
        Router::open(&options("site")).unwrap().close();
    }
}
