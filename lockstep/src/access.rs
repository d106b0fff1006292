//! Who may do what in a secured run: mutual TLS between every pair of peers, and Zenoh's access
//! control (ACL) by the common name (CN) of each peer's certificate.
//!
//! Why certificates and not Zenoh's user/password authentication: a username is proven only by
//! the side that opens a link, and gossip autoconnect has each peer open about half the links of
//! the mesh, so on those links the ACL would know no name (pinned by `lockstep/tests/acl.rs`).
//! With mutual TLS both ends present a certificate signed by the run's authority, whichever end
//! opened the link, and each end's ACL sees the other's CN.
//!
//! Credentials are a folder per identity ([`write_credentials`]): the authority's certificate,
//! the identity's certificate and private key, the access-control section every peer enforces
//! and a note of the identity's name and the run's participants. The authority's own key is
//! never written: nobody can mint another identity for the same credentials, and adding one
//! means making them all anew. Identities: every participant by its name, the time-master,
//! [`INJECTOR`] and [`OBSERVER`] for clients, and the routers that link hosts (docs/hosts.md).
//!
//! What the ACL allows (every peer enforces it on what it receives; the run id is a wildcard, so
//! credentials serve any run of the same participants):
//! - every identity may subscribe, query liveliness and query `status`;
//! - a participant may put only its own role's output data keys ([`outputs`]), its progress and
//!   its checkpoint snapshots,
//!   and declare only its own liveliness token;
//! - only the time-master may grant, declare the queryables and reply;
//! - only participants may query `ctl/join` and `ctl/ready`;
//! - only [`INJECTOR`] and the federates (the clients that inject at exact steps from inside the
//!   lockstep) may query `inject`;
//! - a router may send everything under `skidsim/`: what it forwards was checked by the ACL of
//!   the router it first entered, against the certificate of the process that sent it.
//!
//! Everything else is denied, silently: Zenoh drops a refused message without telling its sender.

use std::fs::{DirBuilder, OpenOptions};
use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use zenoh::Config;

use crate::network::ConfigError;
use skidsim_protocol::keys::{Keys, MASTER_NAME};
use skidsim_protocol::wire::{Role, Topic};

/// The identity of clients that may inject events and read the run.
pub const INJECTOR: &str = "injector";
/// The identity of clients that may only read the run (status, samples).
pub const OBSERVER: &str = "observer";

/// The participants the time-master waits for when not told otherwise, as NAME=ROLE.
pub const DEFAULT_PARTICIPANTS: &str =
    "plant=plant,controller=controller,trajectory=trajectory,recorder=recorder";

const CA_FILE: &str = "ca.pem";
const CERT_FILE: &str = "cert.pem";
const KEY_FILE: &str = "key.pem";
const ACCESS_FILE: &str = "access.json5";
const IDENTITY_FILE: &str = "identity.json";

/// The data topics a role publishes: the only data keys its identity may put.
pub fn outputs(role: Role) -> &'static [Topic] {
    match role {
        Role::Plant => &[Topic::State, Topic::StateRecord],
        Role::Controller => &[Topic::Control, Topic::ControlRecord],
        Role::Trajectory => &[Topic::Reference],
        Role::Federate => &[Topic::Force],
        Role::Recorder => &[],
    }
}

fn parse_role(s: &str) -> Option<Role> {
    [
        Role::Plant,
        Role::Controller,
        Role::Trajectory,
        Role::Recorder,
        Role::Federate,
    ]
    .into_iter()
    .find(|r| r.name() == s)
}

/// The participants of a run from NAME=ROLE items, in their order.
pub fn parse_participants<S: AsRef<str>>(items: &[S]) -> Result<Vec<(String, Role)>, String> {
    let mut participants: Vec<(String, Role)> = Vec::new();
    for item in items {
        let item = item.as_ref();
        let (name, role) = item
            .split_once('=')
            .ok_or_else(|| format!("participants: `{item}` is not NAME=ROLE"))?;
        let role = parse_role(role).ok_or_else(|| {
            format!(
                "participants: `{role}` is not a role (plant, controller, trajectory, recorder, federate)"
            )
        })?;
        Keys::new(name).map_err(|_| format!("participants: `{name}` is not a valid name"))?;
        if name == MASTER_NAME || participants.iter().any(|(n, _)| n == name) {
            return Err(format!("participants: `{name}` is named twice"));
        }
        participants.push((name.to_string(), role));
    }
    Ok(participants)
}

fn participant_list(participants: &[(String, Role)]) -> Vec<String> {
    participants
        .iter()
        .map(|(n, r)| format!("{n}={}", r.name()))
        .collect()
}

/// Every identity of a run: the participants, the time-master, the two client identities and the
/// routers.
fn identities(participants: &[(String, Role)], routers: &[String]) -> Vec<String> {
    let mut names: Vec<String> = participants.iter().map(|(n, _)| n.clone()).collect();
    for extra in [MASTER_NAME, INJECTOR, OBSERVER] {
        if !names.iter().any(|n| n == extra) {
            names.push(extra.to_string());
        }
    }
    names.extend(routers.iter().cloned());
    names
}

/// The routers' identities from NAME items: valid names, none another identity's of the run.
pub fn parse_routers<S: AsRef<str>>(
    items: &[S],
    participants: &[(String, Role)],
) -> Result<Vec<String>, String> {
    let mut routers: Vec<String> = Vec::new();
    for name in items.iter().map(AsRef::as_ref) {
        Keys::new(name).map_err(|_| format!("routers: `{name}` is not a valid name"))?;
        if identities(participants, &routers).iter().any(|n| n == name) {
            return Err(format!(
                "routers: `{name}` is named twice (or is a participant's, the time-master's or a client's name)"
            ));
        }
        routers.push(name.to_string());
    }
    Ok(routers)
}

/// The `access_control` section of every peer's Zenoh configuration (see the module's doc), for
/// these participants and routers.
pub fn access_control(participants: &[(String, Role)], routers: &[String]) -> Value {
    let key = |rest: &str| format!("skidsim/*/{rest}");
    let rule = |id: &str, messages: &[&str], flows: &[&str], keys: Vec<String>| {
        json!({ "id": id, "messages": messages, "flows": flows, "permission": "allow",
                "key_exprs": keys })
    };
    let subject = |id: String, names: Vec<String>| json!({ "id": id, "cert_common_names": names });
    let own = |name: &str| format!("own-{name}");
    let all_messages = [
        "put",
        "delete",
        "declare_subscriber",
        "query",
        "reply",
        "declare_queryable",
        "liveliness_token",
        "liveliness_query",
        "declare_liveliness_subscriber",
    ];
    let mut rules = vec![
        rule(
            "observe",
            &[
                "declare_subscriber",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            &["ingress", "egress"],
            vec![key("**")],
        ),
        // What a peer sends is its own business: the receiving peer's ingress rules decide.
        rule("deliver", &all_messages, &["egress"], vec![key("**")]),
        rule("status", &["query"], &["ingress"], vec![key("status")]),
        rule("inject", &["query"], &["ingress"], vec![key("inject")]),
        rule(
            "lockstep",
            &["query"],
            &["ingress"],
            vec![key("ctl/join"), key("ctl/ready")],
        ),
        rule(
            &own(MASTER_NAME),
            &["put", "declare_queryable", "reply", "liveliness_token"],
            &["ingress"],
            ["ctl/grant", "ctl/join", "ctl/ready", "inject", "status"]
                .iter()
                .map(|k| key(k))
                .chain([key(&format!("alive/{MASTER_NAME}/*"))])
                .collect(),
        ),
    ];
    let mut policies = vec![
        json!({ "rules": ["observe", "deliver", "status"], "subjects": ["members"] }),
        json!({ "rules": ["inject"], "subjects": ["injectors"] }),
        json!({ "rules": ["lockstep"], "subjects": ["participants"] }),
        json!({ "rules": [own(MASTER_NAME)], "subjects": [own(MASTER_NAME)] }),
    ];
    let mut subjects = vec![
        subject("members".into(), identities(participants, routers)),
        subject(
            "participants".into(),
            participants.iter().map(|(n, _)| n.clone()).collect(),
        ),
        subject(
            "injectors".into(),
            std::iter::once(INJECTOR.to_string())
                .chain(
                    participants
                        .iter()
                        .filter(|(_, r)| *r == Role::Federate)
                        .map(|(n, _)| n.clone()),
                )
                .collect(),
        ),
        subject(own(MASTER_NAME), vec![MASTER_NAME.into()]),
    ];
    for (name, role) in participants {
        let keys = outputs(*role)
            .iter()
            .map(|t| key(&format!("data/{}", t.name())))
            .chain([
                key(&format!("ctl/progress/{name}")),
                key(&format!("ctl/checkpoint/{name}")),
                key(&format!("alive/{name}/*")),
            ])
            .collect();
        rules.push(rule(
            &own(name),
            &["put", "liveliness_token"],
            &["ingress"],
            keys,
        ));
        subjects.push(subject(own(name), vec![name.clone()]));
        policies.push(json!({ "rules": [own(name)], "subjects": [own(name)] }));
    }
    if !routers.is_empty() {
        // A router forwards what other routers and its clients sent; each of those messages was
        // checked on entering the network, by the first router's ingress rules above.
        rules.push(rule(
            "forward",
            &all_messages,
            &["ingress"],
            vec![key("**")],
        ));
        subjects.push(subject("routers".into(), routers.to_vec()));
        policies.push(json!({ "rules": ["forward"], "subjects": ["routers"] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// The note in each identity's folder: whose it is and for which participants (and routers) it
/// was made.
#[derive(Serialize, Deserialize)]
struct IdentityNote {
    name: String,
    participants: Vec<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    routers: Vec<String>,
}

/// Writes `contents` to a new file readable by its owner only.
fn write_private(path: &Path, contents: &[u8]) -> std::io::Result<()> {
    OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)?
        .write_all(contents)
}

fn private_dir(path: &Path) -> std::io::Result<()> {
    DirBuilder::new().mode(0o700).create(path)
}

/// Credentials could not be made.
#[derive(Debug, thiserror::Error)]
pub enum CredentialsError {
    #[error("{0} exists: credentials are only written into a new folder")]
    Exists(PathBuf),
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    #[error("certificate: {0}")]
    Certificate(#[from] rcgen::Error),
    #[error("{0}")]
    Participants(String),
}

/// Makes a certificate authority and one identity per participant, the time-master, [`INJECTOR`],
/// [`OBSERVER`] and each router, valid for `days` days, in `dir/<identity>/` (`dir` is created,
/// owner-only; it must not exist). Returns the identities' names.
pub fn write_credentials(
    dir: &Path,
    participants: &[(String, Role)],
    routers: &[String],
    days: u32,
) -> Result<Vec<String>, CredentialsError> {
    use rcgen::{
        BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer,
        KeyPair, KeyUsagePurpose,
    };
    if dir.exists() {
        return Err(CredentialsError::Exists(dir.to_path_buf()));
    }
    let now = time::OffsetDateTime::now_utc();
    // A day of slack before now, for clocks of other machines (compose, clients) a little behind.
    let (not_before, not_after) = (
        now - time::Duration::days(1),
        now + time::Duration::days(i64::from(days.max(1))),
    );
    let mut ca = CertificateParams::default();
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.distinguished_name
        .push(DnType::CommonName, "skidsim run authority");
    ca.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    (ca.not_before, ca.not_after) = (not_before, not_after);
    let ca_key = KeyPair::generate()?;
    let ca_pem = ca.self_signed(&ca_key)?.pem();
    let issuer = Issuer::new(ca, ca_key);

    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |e| CredentialsError::Io(path, e)
    };
    private_dir(dir).map_err(io(dir))?;
    let access = serde_json::to_string_pretty(&access_control(participants, routers))
        .expect("the access control serialises");
    let names = identities(participants, routers);
    for name in &names {
        // Peers are told apart by the CN alone: names are not checked against addresses
        // (`verify_name_on_connect` is off), as gossip connects peers by addresses no
        // certificate could list in advance.
        let mut params = CertificateParams::new(vec![name.clone()])?;
        params.distinguished_name.push(DnType::CommonName, name);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        // Every peer both accepts links and opens them.
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        params.use_authority_key_identifier_extension = true;
        (params.not_before, params.not_after) = (not_before, not_after);
        let key = KeyPair::generate()?;
        let cert = params.signed_by(&key, &issuer)?;
        let folder = dir.join(name);
        private_dir(&folder).map_err(io(&folder))?;
        let note = IdentityNote {
            name: name.clone(),
            participants: participant_list(participants),
            routers: routers.to_vec(),
        };
        let note = serde_json::to_string_pretty(&note).expect("the note serialises");
        for (file, contents) in [
            (CA_FILE, ca_pem.as_bytes()),
            (CERT_FILE, cert.pem().as_bytes()),
            (KEY_FILE, key.serialize_pem().as_bytes()),
            (ACCESS_FILE, access.as_bytes()),
            (IDENTITY_FILE, note.as_bytes()),
        ] {
            let path = folder.join(file);
            write_private(&path, contents).map_err(io(&path))?;
        }
    }
    Ok(names)
}

/// One identity's credentials, as [`write_credentials`] made them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Credentials {
    dir: PathBuf,
    name: String,
    participants: Vec<String>,
    routers: Vec<String>,
}

fn config_error(path: &Path, reason: impl std::fmt::Display) -> ConfigError {
    ConfigError {
        key: "credentials".into(),
        value: path.display().to_string(),
        reason: reason.to_string(),
    }
}

impl Credentials {
    /// Reads the identity in `dir`; the files are checked to be there, not yet parsed (Zenoh
    /// does that when the session opens).
    pub fn open(dir: &Path) -> Result<Self, ConfigError> {
        let dir = dir.canonicalize().map_err(|e| {
            config_error(
                dir,
                format!("{e} (make credentials with `skidsim credentials`)"),
            )
        })?;
        for file in [CA_FILE, CERT_FILE, KEY_FILE, ACCESS_FILE] {
            if !dir.join(file).is_file() {
                return Err(config_error(&dir, format!("no {file} in it")));
            }
        }
        let note_path = dir.join(IDENTITY_FILE);
        let note: IdentityNote = std::fs::read_to_string(&note_path)
            .map_err(|e| e.to_string())
            .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
            .map_err(|e| config_error(&note_path, e))?;
        Ok(Credentials {
            dir,
            name: note.name,
            participants: note.participants,
            routers: note.routers,
        })
    }

    /// The identity's name: its certificate's CN.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Refuses to run as `name` with another identity's credentials: its messages would be
    /// refused by every peer and the run would stall instead of failing at once.
    pub fn check_name(&self, name: &str) -> Result<(), String> {
        if self.name == name {
            Ok(())
        } else {
            Err(format!(
                "the credentials in {} are `{}`'s, not `{name}`'s",
                self.dir.display(),
                self.name
            ))
        }
    }

    /// Refuses to run a router with the credentials of an identity that is not one: the other
    /// routers and the clients would refuse what it forwards.
    pub fn check_router(&self) -> Result<(), String> {
        if self.routers.contains(&self.name) {
            Ok(())
        } else {
            Err(format!(
                "the credentials in {} are `{}`'s, not a router's: make router identities with \
                 `skidsim credentials DIR --routers NAME,...` and give a router its own folder",
                self.dir.display(),
                self.name
            ))
        }
    }

    /// Refuses a run whose participants are not those the credentials were made for: the ACL
    /// would refuse the others' messages.
    pub fn check_participants(&self, participants: &[(String, Role)]) -> Result<(), String> {
        let expected = participant_list(participants);
        if self.participants == expected {
            Ok(())
        } else {
            Err(format!(
                "the credentials in {} were made for the participants {}, this run has {}: make \
                 them anew with `skidsim credentials DIR --participants {}`",
                self.dir.display(),
                self.participants.join(","),
                expected.join(","),
                expected.join(",")
            ))
        }
    }

    /// A TLS endpoint for `endpoint`: a secured peer speaks TLS only, so `tcp/` is read as `tls/`.
    pub fn endpoint(endpoint: &str) -> String {
        match endpoint.strip_prefix("tcp/") {
            Some(address) => format!("tls/{address}"),
            None => endpoint.to_string(),
        }
    }

    /// Mutual TLS with this identity's certificate and the ACL, in `config`.
    pub fn apply(&self, config: &mut Config) -> Result<(), ConfigError> {
        let path = |file: &str| format!("{:?}", self.dir.join(file).display().to_string());
        let access_path = self.dir.join(ACCESS_FILE);
        let access =
            std::fs::read_to_string(&access_path).map_err(|e| config_error(&access_path, e))?;
        let settings = [
            ("transport/link/tls/root_ca_certificate", path(CA_FILE)),
            ("transport/link/tls/listen_certificate", path(CERT_FILE)),
            ("transport/link/tls/listen_private_key", path(KEY_FILE)),
            ("transport/link/tls/connect_certificate", path(CERT_FILE)),
            ("transport/link/tls/connect_private_key", path(KEY_FILE)),
            ("transport/link/tls/enable_mtls", "true".into()),
            ("transport/link/tls/verify_name_on_connect", "false".into()),
            ("access_control", access),
        ];
        for (key, value) in settings {
            config.insert_json5(key, &value).map_err(|e| ConfigError {
                key: key.into(),
                value: if key == "access_control" {
                    access_path.display().to_string()
                } else {
                    value.clone()
                },
                reason: e.to_string(),
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn participants_parse_and_print_back() {
        let list = ["plant=plant", "terrain=federate"];
        let parsed = parse_participants(&list).unwrap();
        assert_eq!(parsed[1], ("terrain".to_string(), Role::Federate));
        assert_eq!(participant_list(&parsed), list);
        for bad in ["plant", "plant=boss", "a/b=plant", "time-master=recorder"] {
            assert!(parse_participants(&[bad]).is_err(), "{bad} accepted");
        }
        assert!(parse_participants(&["a=plant", "a=controller"]).is_err());
    }

    #[test]
    fn the_acl_gives_each_participant_its_own_keys_and_injection_to_injectors() {
        let parsed = parse_participants(&["plant=plant", "terrain=federate"]).unwrap();
        let acl = access_control(&parsed, &[]);
        let entry = |section: &str, id: &str| {
            acl[section]
                .as_array()
                .unwrap()
                .iter()
                .find(|e| e["id"] == id)
                .unwrap_or_else(|| panic!("no {section} entry {id}"))
                .clone()
        };
        let rule = |id: &str| entry("rules", id);
        assert_eq!(
            rule("own-plant")["key_exprs"],
            json!([
                "skidsim/*/data/state",
                "skidsim/*/data/record/state",
                "skidsim/*/ctl/progress/plant",
                "skidsim/*/ctl/checkpoint/plant",
                "skidsim/*/alive/plant/*"
            ])
        );
        let subject = |id: &str| entry("subjects", id)["cert_common_names"].clone();
        assert_eq!(subject("injectors"), json!(["injector", "terrain"]));
        assert_eq!(
            subject("members"),
            json!(["plant", "terrain", "time-master", "injector", "observer"])
        );
        // Zenoh accepts it.
        let mut config = Config::default();
        config
            .insert_json5("access_control", &acl.to_string())
            .unwrap();
    }

    #[test]
    fn routers_are_members_that_may_forward_everything_and_have_their_own_identities() {
        let parsed = parse_participants(&["plant=plant"]).unwrap();
        for bad in [&["plant"][..], &["observer"], &["a", "a"], &["a/b"]] {
            assert!(parse_routers(bad, &parsed).is_err(), "{bad:?} accepted");
        }
        let routers = parse_routers(&["site-a", "site-b"], &parsed).unwrap();
        let acl = access_control(&parsed, &routers);
        let find = |section: &str, id: &str| {
            acl[section]
                .as_array()
                .unwrap()
                .iter()
                .find(|e| e["id"] == id)
                .cloned()
        };
        let forward = find("rules", "forward").expect("a forward rule");
        assert_eq!(forward["flows"], json!(["ingress"]));
        assert_eq!(forward["key_exprs"], json!(["skidsim/*/**"]));
        assert!(forward["messages"]
            .as_array()
            .unwrap()
            .contains(&json!("put")));
        assert_eq!(
            find("subjects", "routers").unwrap()["cert_common_names"],
            json!(["site-a", "site-b"])
        );
        let members = find("subjects", "members").unwrap()["cert_common_names"].clone();
        assert!(members.as_array().unwrap().contains(&json!("site-b")));
        // Without routers the ACL is what it was: no forward rule at all.
        let plain = access_control(&parsed, &[]);
        assert!(plain["rules"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["id"] != "forward"));

        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("creds");
        let names = write_credentials(&dir, &parsed, &routers, 2).unwrap();
        assert!(names.contains(&"site-a".to_string()));
        assert!(Credentials::open(&dir.join("site-a"))
            .unwrap()
            .check_router()
            .is_ok());
        let plant = Credentials::open(&dir.join("plant")).unwrap();
        assert!(plant.check_router().unwrap_err().contains("not a router's"));
        assert!(plant.check_participants(&parsed).is_ok());
        let mut config = Config::default();
        Credentials::open(&dir.join("site-b"))
            .unwrap()
            .apply(&mut config)
            .unwrap();
    }

    #[test]
    fn credentials_are_private_and_checked_against_the_run() {
        use std::os::unix::fs::PermissionsExt;
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("creds");
        let parsed = parse_participants(&["plant=plant", "recorder=recorder"]).unwrap();
        let names = write_credentials(&dir, &parsed, &[], 2).unwrap();
        assert_eq!(
            names,
            ["plant", "recorder", "time-master", "injector", "observer"]
        );
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&dir), 0o700);
        assert_eq!(mode(&dir.join("plant/key.pem")), 0o600);
        let plant = Credentials::open(&dir.join("plant")).unwrap();
        assert!(plant.check_name("plant").is_ok());
        assert!(plant.check_name("controller").is_err());
        assert!(plant.check_participants(&parsed).is_ok());
        assert!(plant.check_participants(&parsed[..1]).is_err());
        let mut config = Config::default();
        plant.apply(&mut config).unwrap();
        assert!(matches!(
            write_credentials(&dir, &parsed, &[], 2),
            Err(CredentialsError::Exists(_))
        ));
        assert_eq!(
            Credentials::endpoint("tcp/127.0.0.1:7447"),
            "tls/127.0.0.1:7447"
        );
    }
}
