//! Zenoh's mutual TLS and access control (ACL) as a secured skidsim run uses them
//! (`skidsim_lockstep::access`), on loopback with the features this workspace builds
//! (`transport_tls`): the time-master's session refuses a peer without a certificate, with one
//! of another authority, or speaking plain TCP; lets an observer read the status but not inject;
//! lets an injector inject.
//!
//! It also pins the fact the design rests on: with mutual TLS, a link the ACL-enforcing side
//! opened itself (as gossip autoconnect opens about half the links of a run's mesh) carries the
//! remote's certificate name too, so the injector is known on it. Zenoh's user/password
//! authentication was one-way (only the side that opens a link proves its name), which is why a
//! secured run uses certificates: this workspace no longer builds `auth_usrpwd`.
//!
//! Credentials here are made per test in a temporary folder; none is in the repository.

use std::path::{Path, PathBuf};
use std::time::Duration;

use skidsim_lockstep::access::write_credentials;
use skidsim_test_support::free_port;
use zenoh::{Config, Session, Wait};

/// Only injectors may query `inject`; observers (and injectors) may query `status`; the
/// time-master may declare the queryables and reply.
const ACL: &str = r#"{
  enabled: true,
  default_permission: "deny",
  rules: [
    { id: "inject", messages: ["query"], flows: ["ingress"], permission: "allow",
      key_exprs: ["skidsim/acl/inject"] },
    { id: "status", messages: ["query"], flows: ["ingress"], permission: "allow",
      key_exprs: ["skidsim/acl/status"] },
    { id: "master", messages: ["declare_queryable", "reply"], flows: ["ingress"],
      permission: "allow", key_exprs: ["skidsim/acl/*"] },
    { id: "deliver", messages: ["query", "reply", "declare_queryable"], flows: ["egress"],
      permission: "allow", key_exprs: ["skidsim/acl/*"] },
  ],
  subjects: [
    { id: "injectors", cert_common_names: ["injector"] },
    { id: "observers", cert_common_names: ["observer", "injector"] },
    { id: "master", cert_common_names: ["time-master"] },
    { id: "members", cert_common_names: ["observer", "injector", "time-master"] },
  ],
  policies: [
    { rules: ["inject"], subjects: ["injectors"] },
    { rules: ["status"], subjects: ["observers"] },
    { rules: ["master"], subjects: ["master"] },
    { rules: ["deliver"], subjects: ["members"] },
  ],
}"#;

/// How a peer speaks: plain TCP, TLS without a client certificate, or mutual TLS as an identity
/// of a credentials folder.
enum Tls {
    Plain,
    NoCertificate(PathBuf),
    Identity(PathBuf),
}

struct Peer<'a> {
    listen: &'a [String],
    connect: &'a [String],
    tls: Tls,
    acl: bool,
}

fn open(p: Peer<'_>) -> Session {
    let mut c = Config::default();
    let mut set = |k: &str, v: String| c.insert_json5(k, &v).unwrap_or_else(|e| panic!("{k}: {e}"));
    set("mode", "\"peer\"".into());
    set("scouting/multicast/enabled", "false".into());
    set("scouting/gossip/enabled", "false".into());
    let scheme = |e: &String| match p.tls {
        Tls::Plain => e.clone(),
        _ => e.replacen("tcp/", "tls/", 1),
    };
    let listen: Vec<String> = p.listen.iter().map(scheme).collect();
    let connect: Vec<String> = p.connect.iter().map(scheme).collect();
    set("listen/endpoints", format!("{listen:?}"));
    set("connect/endpoints", format!("{connect:?}"));
    let file = |dir: &Path, f: &str| format!("{:?}", dir.join(f).display().to_string());
    match &p.tls {
        Tls::Plain => {}
        Tls::NoCertificate(dir) => {
            set(
                "transport/link/tls/root_ca_certificate",
                file(dir, "ca.pem"),
            );
            set("transport/link/tls/verify_name_on_connect", "false".into());
        }
        Tls::Identity(dir) => {
            let tls = "transport/link/tls/";
            set(&format!("{tls}root_ca_certificate"), file(dir, "ca.pem"));
            for side in ["listen", "connect"] {
                set(&format!("{tls}{side}_certificate"), file(dir, "cert.pem"));
                set(&format!("{tls}{side}_private_key"), file(dir, "key.pem"));
            }
            set(&format!("{tls}enable_mtls"), "true".into());
            set(&format!("{tls}verify_name_on_connect"), "false".into());
        }
    }
    if p.acl {
        set("access_control", ACL.into());
    }
    zenoh::open(c).wait().expect("a peer session opens")
}

/// The reply to a query on `key`, or None if nothing answered within `attempts` tries of about
/// 0.3 s each.
fn ask_within(s: &Session, key: &str, attempts: usize) -> Option<String> {
    for _ in 0..attempts {
        let replies = s
            .get(key)
            .timeout(Duration::from_millis(200))
            .wait()
            .unwrap();
        if let Ok(reply) = replies.recv() {
            let sample = reply.result().expect("a reply, not an error");
            return Some(sample.payload().try_to_string().unwrap().into_owned());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    None
}

/// A query that must be answered: up to 15 s for the links to come up.
fn ask(s: &Session, key: &str) -> Option<String> {
    ask_within(s, key, 50)
}

/// A query that must not be answered: the route is known to exist by then, so 2 s of silence.
fn refused(s: &Session, key: &str) -> bool {
    ask_within(s, key, 7).is_none()
}

fn master(listen: &[String], connect: &[String], credentials: &Path) -> Session {
    let s = open(Peer {
        listen,
        connect,
        tls: Tls::Identity(credentials.join("time-master")),
        acl: true,
    });
    for (key, answer) in [
        ("skidsim/acl/inject", "injected"),
        ("skidsim/acl/status", "running"),
    ] {
        let q = s
            .declare_queryable(key)
            .callback(move |q| {
                let _ = q.reply(q.key_expr().clone(), answer).wait();
            })
            .wait()
            .unwrap();
        std::mem::forget(q);
    }
    s
}

fn credentials(dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(name);
    write_credentials(&path, &[], &[], 1).expect("credentials are written");
    path
}

#[test]
fn only_injectors_with_certificates_of_the_run_inject_on_links_the_master_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let run = credentials(dir.path(), "run");
    let foreign = credentials(dir.path(), "foreign");
    let endpoint = vec![format!("tcp/127.0.0.1:{}", free_port())];
    let _master = master(&endpoint, &[], &run);
    let client = |tls| {
        open(Peer {
            listen: &[],
            connect: &endpoint,
            tls,
            acl: false,
        })
    };

    let injector = client(Tls::Identity(run.join("injector")));
    assert_eq!(
        ask(&injector, "skidsim/acl/status").as_deref(),
        Some("running")
    );
    assert_eq!(
        ask(&injector, "skidsim/acl/inject").as_deref(),
        Some("injected")
    );

    let observer = client(Tls::Identity(run.join("observer")));
    assert_eq!(
        ask(&observer, "skidsim/acl/status").as_deref(),
        Some("running")
    );
    assert!(
        refused(&observer, "skidsim/acl/inject"),
        "an observer injected"
    );

    for (why, tls) in [
        ("plain TCP", Tls::Plain),
        (
            "no client certificate",
            Tls::NoCertificate(run.join("injector")),
        ),
        (
            "a certificate of another authority",
            Tls::Identity(foreign.join("injector")),
        ),
    ] {
        let stranger = client(tls);
        assert_eq!(
            ask_within(&stranger, "skidsim/acl/status", 10),
            None,
            "{why}"
        );
        assert!(
            stranger.info().peers_zid().wait().next().is_none(),
            "{why}: a link came up"
        );
    }
}

/// A client with `identity` that listens, and a master that connects to it (as gossip
/// autoconnect would): the link is the master's.
fn linked_by_the_master(run: &Path, identity: &str) -> (Session, Session) {
    let endpoint = vec![format!("tcp/127.0.0.1:{}", free_port())];
    let client = open(Peer {
        listen: &endpoint,
        connect: &[],
        tls: Tls::Identity(run.join(identity)),
        acl: false,
    });
    let master = master(&[format!("tcp/127.0.0.1:{}", free_port())], &endpoint, run);
    (client, master)
}

#[test]
fn a_link_the_master_opened_carries_the_certificate_name_so_the_injector_is_known() {
    let dir = tempfile::tempdir().unwrap();
    let run = credentials(dir.path(), "run");
    let (injector, _master) = linked_by_the_master(&run, "injector");
    assert_eq!(
        ask(&injector, "skidsim/acl/inject").as_deref(),
        Some("injected"),
        "the ACL did not know the injector on a link the master opened"
    );
    let (observer, _master) = linked_by_the_master(&run, "observer");
    assert_eq!(
        ask(&observer, "skidsim/acl/status").as_deref(),
        Some("running")
    );
    assert!(
        refused(&observer, "skidsim/acl/inject"),
        "an observer injected on a link the master opened"
    );
}
