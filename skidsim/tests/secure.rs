//! Secured distributed runs (mutual TLS and access control, `skidsim_lockstep::access`) on
//! loopback, with the real services: the paper's run gives the in-process digest while clients
//! try what their credentials do not allow:
//! - a stranger speaking plain TCP, and an impostor with certificates of another authority, get
//!   no link at all, so no answer to anything;
//! - an observer (credentials of the run, no right to inject) reads the status, but its
//!   injection gets no answer, and its forged samples, progress, grant (an abort) and liveliness
//!   token never reach a participant;
//! - an injector's injection reaches the time-master (which answers, here refusing a malformed
//!   request), while its forged samples are dropped like the observer's.
//!
//! The run shows it: the same digest, no rejection counted by any participant (nothing
//! reached them), no forged abort or vanished participant; the time-master logs the links
//! refused at the TLS handshake (Zenoh's TLS link warns) and the injector's request, and nothing
//! of the observer's and injector's forgeries: Zenoh drops what the access control refuses
//! without a report to anyone (it logs each refusal at trace level only).
//!
//! Needs the service binaries beside `skidsim` (`cargo test --workspace` builds them).

use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::Value;
use skidsim_protocol::keys::Keys;
use skidsim_protocol::wire::{encode, Header, MasterMessage, Topic, PROTOCOL_VERSION};
use tempfile::TempDir;
use zenoh::{Session, Wait};

mod common;

use common::{
    client_session, client_session_as, digest, finish, in_process_digest, make_credentials, query,
    rejections, run_distributed, scenario, shortened, start_joinable_run, start_run, status_within,
    Guard,
};

/// Waits until the run is past its barrier, as seen by a client with a right to the status; if it
/// does not get there, fails with what the run and its time-master said.
fn wait_running(s: &Session, keys: &Keys, run: Guard, out: &Path) -> Guard {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let phase = status_within(s, keys, Duration::from_secs(15))
            .map(|v| v["phase"].as_str().unwrap_or("").to_string());
        match phase.as_deref() {
            Some("running") => return run,
            Some("barrier") | None if Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(50))
            }
            other => {
                let done = finish(run, out);
                let master = std::fs::read_to_string(out.join("logs/time-master.log"))
                    .unwrap_or_else(|e| format!("no time-master log: {e}"));
                panic!(
                    "the run is not running ({other:?}); it ended with {}:\n{}\n{}\ntime-master:\n{master}",
                    done.status, done.stdout, done.stderr
                );
            }
        }
    }
}

/// Everything a client without the rights could forge: bad samples on every data key (a
/// participant counts each it receives as a rejection), a progress report in the plant's name,
/// an abort in the time-master's, a join, and the plant's liveliness token, declared then
/// withdrawn (the time-master would fail the run: "`plant` vanished").
fn forge(s: &Session, keys: &Keys) {
    let header = Header {
        protocol: PROTOCOL_VERSION,
        run: keys.run().to_string(),
        source: "time-master".into(),
        step: 1,
        epoch: 0,
    };
    let abort = encode(&header, &MasterMessage::Abort("forged".into()));
    for _ in 0..20 {
        for topic in Topic::ALL {
            s.put(keys.data(topic), b"forged sample".to_vec())
                .wait()
                .unwrap();
        }
        s.put(keys.progress("plant"), b"forged progress".to_vec())
            .wait()
            .unwrap();
        s.put(keys.grant(), abort.clone()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    let token = s.liveliness().declare_token(keys.alive("plant", 7)).wait();
    std::thread::sleep(Duration::from_millis(300));
    drop(token);
    assert_eq!(
        query(s, &keys.join(), b"forged join", Duration::from_secs(1)),
        None,
        "a forged join was answered"
    );
}

const INJECTION: &[u8] = br#"{"event": {"noise": {"channel": "eta1", "sigma": 0.2, "seed": 5}}}"#;

#[test]
fn a_secured_run_refuses_what_credentials_do_not_allow_and_keeps_its_digest() {
    let dir = TempDir::new().unwrap();
    let credentials = make_credentials(&dir.path().join("credentials"), None);
    let foreign = make_credentials(&dir.path().join("foreign"), None);
    let path = scenario("paper.toml");
    let expected = in_process_digest(&path);
    let out = dir.path().join("out");
    let (run, port, run_id) = start_joinable_run(
        &path,
        &out,
        "secure",
        &[
            "--credentials",
            credentials.to_str().unwrap(),
            // 25 s of wall time, whatever the machine's speed: the checks below need the run.
            "--real-time",
            "4",
        ],
    );
    let keys = Keys::new(&run_id).unwrap();

    let observer = client_session_as(port, Some(&credentials.join("observer")));
    let run = wait_running(&observer, &keys, run, &out);
    let injector = client_session_as(port, Some(&credentials.join("injector")));
    assert!(
        status_within(&injector, &keys, Duration::from_secs(15)).is_some(),
        "the injector cannot read the status"
    );

    // No link for those without credentials of this run.
    for (who, session) in [
        ("a plain-TCP stranger", client_session(port)),
        (
            "an impostor of another authority",
            client_session_as(port, Some(&foreign.join("injector"))),
        ),
    ] {
        assert!(
            status_within(&session, &keys, Duration::from_secs(3)).is_none(),
            "{who} read the status"
        );
        assert_eq!(
            query(&session, &keys.inject(), INJECTION, Duration::from_secs(2)),
            None,
            "{who} injected"
        );
        assert!(
            session.info().peers_zid().wait().next().is_none(),
            "{who} got a link"
        );
        forge(&session, &keys);
    }

    // The observer reads but cannot inject: the time-master answers its status, not its
    // injection (refused by the access control, which tells nobody).
    assert!(status_within(&observer, &keys, Duration::from_secs(5)).is_some());
    assert_eq!(
        query(&observer, &keys.inject(), INJECTION, Duration::from_secs(2)),
        None,
        "an observer injected"
    );
    forge(&observer, &keys);

    // The injector's injection reaches the time-master, which answers (here: malformed).
    let reply: Value = serde_json::from_slice(
        &query(
            &injector,
            &keys.inject(),
            b"{\"not an event\": 1}",
            Duration::from_secs(5),
        )
        .expect("the injector's injection is answered"),
    )
    .unwrap();
    assert_eq!(reply["accepted"], false, "{reply}");
    assert_eq!(reply["kind"], "malformed", "{reply}");
    forge(&injector, &keys);

    let done = finish(run, &out);
    assert!(
        done.status.success(),
        "the secured run failed: {}",
        done.stderr
    );
    assert_eq!(digest(&done), expected, "the clients changed the run");
    assert_eq!(done.summary["steps"], 100_000);
    assert_eq!(
        rejections(&done.summary),
        0,
        "forged messages reached participants: {}",
        done.summary["network"]["rejected"]
    );
    let master_log = std::fs::read_to_string(out.join("logs/time-master.log")).unwrap();
    assert!(
        master_log.contains("refused an injection"),
        "the time-master did not log the injector's request"
    );
    assert_eq!(
        master_log.matches("refused an injection").count(),
        1,
        "the time-master saw an injection other than the injector's:\n{master_log}"
    );
    assert!(
        !master_log.contains("progress of `plant`"),
        "a forged progress report reached the time-master:\n{master_log}"
    );
    // The links refused at the TLS handshake are what the time-master's log shows (Zenoh's TLS
    // link warns): the stranger's plain TCP, the impostor's certificate of another authority.
    for refusal in ["InvalidContentType", "received fatal alert"] {
        assert!(
            master_log.contains(refusal),
            "the time-master's log does not show the refused link ({refusal}):\n{master_log}"
        );
    }
}

/// `skidsim run --secure` makes credentials for the run alone, in a private temporary folder
/// it removes at the end, and the run gives the in-process digest.
#[test]
fn a_run_with_temporary_credentials_gives_the_in_process_digest_and_removes_them() {
    let dir = TempDir::new().unwrap();
    let path = shortened("paper-disturbed.toml", 10.0, dir.path());
    let (done, _out) = run_distributed(&path, &["--secure"]);
    assert_eq!(digest(&done), in_process_digest(&path));
    let folder = done
        .stdout
        .split_whitespace()
        .find_map(|w| w.strip_suffix("/{injector,observer})"))
        .unwrap_or_else(|| panic!("no credentials folder in: {}", done.stdout));
    assert!(
        folder.contains("skidsim-credentials-"),
        "credentials in {folder}"
    );
    assert!(!Path::new(folder).exists(), "{folder} was not removed");
}

/// Credentials made for other participants are refused at start, naming both lists (the access
/// control would otherwise refuse the others' messages and the run would stall).
#[test]
fn credentials_for_other_participants_are_refused_at_start() {
    let dir = TempDir::new().unwrap();
    let credentials = make_credentials(
        &dir.path().join("credentials"),
        Some("plant=plant,controller=controller,trajectory=trajectory,recorder=recorder,terrain=federate"),
    );
    let out = dir.path().join("out");
    let done = finish(
        start_run(
            &scenario("paper.toml"),
            &out,
            &["--credentials", credentials.to_str().unwrap()],
        ),
        &out,
    );
    assert!(!done.status.success());
    let log = std::fs::read_to_string(out.join("logs/time-master.log")).unwrap();
    assert!(
        log.contains("were made for the participants") && log.contains("terrain=federate"),
        "{log}"
    );
}
