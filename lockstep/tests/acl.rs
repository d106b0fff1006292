//! Zenoh's user/password authentication and access control (ACL) as skidsim would use them, on
//! loopback with the features this workspace builds (`auth_usrpwd`): the time-master's session
//! refuses a link without credentials or with a wrong password, lets an authenticated user
//! without the right to inject read the status but not inject, and lets an injector inject.
//!
//! It also pins the constraint any design for a peer-to-peer run must respect: Zenoh's
//! user/password authentication is one-way (the side that opens a link proves who it is to the
//! side that accepts it), so on a link the ACL-enforcing side opened itself the remote has no
//! username and only the default permission applies: an injector reached that way is refused.
//!
//! Credentials here are made up per test in a temporary folder; none is in the repository.

use std::path::Path;
use std::time::Duration;

use zenoh::{Config, Session, Wait};

fn port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Only injectors may query `inject`; observers (and injectors) may query `status`.
const ACL: &str = r#"{
  enabled: true,
  default_permission: "deny",
  rules: [
    { id: "inject", messages: ["query", "reply", "declare_queryable"],
      flows: ["ingress", "egress"], permission: "allow", key_exprs: ["skidsim/acl/inject"] },
    { id: "status", messages: ["query", "reply", "declare_queryable"],
      flows: ["ingress", "egress"], permission: "allow", key_exprs: ["skidsim/acl/status"] },
  ],
  subjects: [
    { id: "injectors", usernames: ["injector"] },
    { id: "observers", usernames: ["observer", "injector"] },
  ],
  policies: [
    { rules: ["inject"], subjects: ["injectors"] },
    { rules: ["status"], subjects: ["observers"] },
  ],
}"#;

struct Peer<'a> {
    listen: &'a [String],
    connect: &'a [String],
    user: Option<(&'a str, &'a str)>,
    dictionary: Option<&'a Path>,
    acl: bool,
}

fn open(p: Peer<'_>) -> Session {
    let mut c = Config::default();
    let mut set = |k: &str, v: String| c.insert_json5(k, &v).unwrap_or_else(|e| panic!("{k}: {e}"));
    set("mode", "\"peer\"".into());
    set("scouting/multicast/enabled", "false".into());
    set("scouting/gossip/enabled", "false".into());
    set("listen/endpoints", format!("{:?}", p.listen));
    set("connect/endpoints", format!("{:?}", p.connect));
    if let Some((user, password)) = p.user {
        set("transport/auth/usrpwd/user", format!("{user:?}"));
        set("transport/auth/usrpwd/password", format!("{password:?}"));
    }
    if let Some(d) = p.dictionary {
        set(
            "transport/auth/usrpwd/dictionary_file",
            format!("{:?}", d.display().to_string()),
        );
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

fn master(listen: &[String], connect: &[String], dictionary: &Path) -> Session {
    let s = open(Peer {
        listen,
        connect,
        user: Some(("time-master", "tm-secret")),
        dictionary: Some(dictionary),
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

#[test]
fn only_authenticated_injectors_inject_on_links_the_master_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let dictionary = dir.path().join("users.txt");
    std::fs::write(
        &dictionary,
        "time-master:tm-secret\nobserver:obs-secret\ninjector:inj-secret\n",
    )
    .unwrap();
    let endpoint = vec![format!("tcp/127.0.0.1:{}", port())];
    let _master = master(&endpoint, &[], &dictionary);
    let client = |user| {
        open(Peer {
            listen: &[],
            connect: &endpoint,
            user,
            dictionary: None,
            acl: false,
        })
    };

    let injector = client(Some(("injector", "inj-secret")));
    assert_eq!(
        ask(&injector, "skidsim/acl/status").as_deref(),
        Some("running")
    );
    assert_eq!(
        ask(&injector, "skidsim/acl/inject").as_deref(),
        Some("injected")
    );

    let observer = client(Some(("observer", "obs-secret")));
    assert_eq!(
        ask(&observer, "skidsim/acl/status").as_deref(),
        Some("running")
    );
    assert!(
        refused(&observer, "skidsim/acl/inject"),
        "an observer injected"
    );

    let anonymous = client(None);
    assert_eq!(
        ask(&anonymous, "skidsim/acl/status"),
        None,
        "no credentials"
    );
    assert_eq!(
        ask(&anonymous, "skidsim/acl/inject"),
        None,
        "no credentials"
    );

    let impostor = client(Some(("injector", "guessed")));
    assert_eq!(
        ask(&impostor, "skidsim/acl/inject"),
        None,
        "a wrong password"
    );
}

#[test]
fn a_link_the_master_opened_carries_no_username_so_the_default_permission_applies() {
    let dir = tempfile::tempdir().unwrap();
    let dictionary = dir.path().join("users.txt");
    std::fs::write(&dictionary, "time-master:tm-secret\ninjector:inj-secret\n").unwrap();
    let injector_dictionary = dir.path().join("injector-users.txt");
    std::fs::write(&injector_dictionary, "time-master:tm-secret\n").unwrap();
    // The injector listens and the master connects to it (as gossip autoconnect would).
    let injector_endpoint = vec![format!("tcp/127.0.0.1:{}", port())];
    let injector = open(Peer {
        listen: &injector_endpoint,
        connect: &[],
        user: Some(("injector", "inj-secret")),
        dictionary: Some(&injector_dictionary),
        acl: false,
    });
    let master_session = master(
        &[format!("tcp/127.0.0.1:{}", port())],
        &injector_endpoint,
        &dictionary,
    );
    // The link is up (the master lists the injector among its peers) before the refusal is
    // tested, so that silence means the ACL, not a missing route.
    let injector_id = injector.zid();
    let mut linked = false;
    for _ in 0..150 {
        if master_session
            .info()
            .peers_zid()
            .wait()
            .any(|z| z == injector_id)
        {
            linked = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(linked, "the master never connected to the injector");
    assert!(
        refused(&injector, "skidsim/acl/inject"),
        "a username was known on a link the ACL side opened"
    );
}
