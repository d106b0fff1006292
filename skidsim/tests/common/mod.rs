//! What the tests that start `skidsim run` share: paths, the in-process reference digest, a
//! child that is killed when dropped, a run started and waited for with a timeout, a free port
//! and a Zenoh session on loopback.
#![allow(dead_code, unused_imports)] // each test file uses its part

pub mod hosts;
pub mod netns;

pub use skidsim_test_support::{free_port, repo, scenario, shortened, Guard};

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use skidsim_protocol::keys::Keys;
use tempfile::TempDir;
use zenoh::Wait;

pub const RUN_TIMEOUT: Duration = Duration::from_secs(180);

pub fn in_process_digest(path: &Path) -> String {
    skidsim_test_support::in_process_digest(&skidsim_scenario::load(path).unwrap())
}

pub fn service_binary(name: &str) -> PathBuf {
    let path = Path::new(env!("CARGO_BIN_EXE_skidsim")).with_file_name(name);
    assert!(
        path.exists(),
        "{} is missing: build the workspace (cargo test --workspace)",
        path.display()
    );
    path
}

/// Waits (60 s at most) until a started run has recorded about 3 000 samples (1 MB of
/// samples.csv), so a fault hits it while it runs; returns the file's path.
pub fn wait_for_samples(run: &mut Guard, out: &Path) -> PathBuf {
    wait_for_csv_bytes(run, out, 1_000_000, Duration::from_secs(60))
}

/// Waits (`within` at most) until a started run's samples.csv holds `bytes`; returns its path.
pub fn wait_for_csv_bytes(run: &mut Guard, out: &Path, bytes: u64, within: Duration) -> PathBuf {
    let deadline = Instant::now() + within;
    let csv = out.join("samples.csv");
    while std::fs::metadata(&csv).map(|m| m.len()).unwrap_or(0) < bytes {
        assert!(Instant::now() < deadline, "no samples recorded");
        if let Some(status) = run.0.try_wait().unwrap() {
            let (stdout, stderr) = run.take_output();
            panic!("the run ended early ({status}):\n{stdout}\n{stderr}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    csv
}

pub fn start_run(scenario: &Path, out: &Path, extra: &[&str]) -> Guard {
    service_binary("time-master");
    let child = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .arg("run")
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .arg("--quiet")
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start skidsim");
    Guard(child)
}

/// Starts a run that clients join: its time-master on a free port and its run id `name-<pid>`.
/// Returns the run, the port and the run id.
pub fn start_joinable_run(
    scenario: &Path,
    out: &Path,
    name: &str,
    extra: &[&str],
) -> (Guard, u16, String) {
    let (port, run_id) = (free_port(), format!("{name}-{}", std::process::id()));
    let port_text = port.to_string();
    let mut args = vec!["--run-id", run_id.as_str(), "--port", port_text.as_str()];
    args.extend_from_slice(extra);
    let run = start_run(scenario, out, &args);
    (run, port, run_id)
}

pub struct Finished {
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
    pub summary: Value,
}

pub fn finish(mut run: Guard, out: &Path) -> Finished {
    let status = run.wait_timeout(RUN_TIMEOUT);
    let (stdout, stderr) = run.take_output();
    let summary = std::fs::read_to_string(out.join("summary.json"))
        .map(|t| serde_json::from_str(&t).unwrap())
        .unwrap_or(Value::Null);
    Finished {
        status,
        stdout,
        stderr,
        summary,
    }
}

pub fn run_distributed(scenario: &Path, extra: &[&str]) -> (Finished, TempDir) {
    let dir = TempDir::new().unwrap();
    let out = dir.path().join("out");
    let done = finish(start_run(scenario, &out, extra), &out);
    assert!(
        done.status.success(),
        "distributed run failed: {}\n{}",
        done.status,
        done.stderr
    );
    assert_eq!(
        done.summary["network"]["late_exits"],
        serde_json::json!([]),
        "a service exited badly after its steps: {}",
        done.stderr
    );
    assert_eq!(done.summary["mode"], "distributed");
    (done, dir)
}

pub fn digest(f: &Finished) -> String {
    f.summary["digest"]
        .as_str()
        .expect("summary has a digest")
        .to_string()
}

/// The messages every participant rejected (summary.json's `network.rejected`), added up.
pub fn rejections(summary: &Value) -> u64 {
    summary["network"]["rejected"]
        .as_object()
        .expect("summary.json lists the rejections")
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum()
}

pub fn client_session(port: u16) -> zenoh::Session {
    client_session_as(port, None)
}

/// A client session to the time-master on `port`, secured with the identity in `credentials`
/// (a folder of `skidsim credentials`) if given.
pub fn client_session_as(port: u16, credentials: Option<&Path>) -> zenoh::Session {
    let network = skidsim_lockstep::network::NetworkOptions {
        listen: vec!["tcp/127.0.0.1:0".into()],
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        lowlatency: false,
        config_file: None,
        credentials: credentials.map(Path::to_path_buf),
        ..Default::default()
    };
    zenoh::open(network.zenoh_config().unwrap()).wait().unwrap()
}

/// The first reply to a query on `key`, if one comes within `timeout`.
pub fn query(s: &zenoh::Session, key: &str, payload: &[u8], timeout: Duration) -> Option<Vec<u8>> {
    let replies = s
        .get(key)
        .payload(payload.to_vec())
        .timeout(timeout)
        .wait()
        .ok()?;
    let reply = replies.recv().ok()?;
    reply
        .result()
        .ok()
        .map(|s| s.payload().to_bytes().into_owned())
}

/// The run's status (JSON), asked until answered or `within` has passed.
pub fn status_within(s: &zenoh::Session, keys: &Keys, within: Duration) -> Option<Value> {
    let deadline = Instant::now() + within;
    while Instant::now() < deadline {
        if let Some(bytes) = query(s, &keys.status(), b"", Duration::from_millis(300)) {
            return serde_json::from_slice(&bytes).ok();
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    None
}

/// Makes credentials with `skidsim credentials DIR` (and these participants, if given).
pub fn make_credentials(dir: &Path, participants: Option<&str>) -> PathBuf {
    match participants {
        Some(p) => make_credentials_with(dir, &["--participants", p]),
        None => make_credentials_with(dir, &[]),
    }
}

/// Makes credentials with `skidsim credentials DIR ARGS...`.
pub fn make_credentials_with(dir: &Path, args: &[&str]) -> PathBuf {
    let output = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .arg("credentials")
        .arg(dir)
        .args(args)
        .stdout(Stdio::null())
        .output()
        .expect("run skidsim credentials");
    assert!(
        output.status.success(),
        "skidsim credentials: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    dir.to_path_buf()
}

/// The pid of a service of a run, from /proc (the run id is on its command line).
pub fn pid_of(service: &str, run_id: &str) -> Option<i32> {
    std::fs::read_dir("/proc")
        .ok()?
        .flatten()
        .find_map(|entry| {
            let pid: i32 = entry.file_name().to_str()?.parse().ok()?;
            let cmdline = std::fs::read(entry.path().join("cmdline")).ok()?;
            let args: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
            let is_it = args
                .first()
                .is_some_and(|a| a.ends_with(service.as_bytes()))
                && args.contains(&run_id.as_bytes());
            is_it.then_some(pid)
        })
}

/// A small tmpfs mounted for one test, unmounted when dropped.
pub struct Tmpfs(pub PathBuf);

impl Tmpfs {
    /// Mounts one of `megabytes` at `at`, or says why it cannot (not root, no mount).
    pub fn mount(at: &Path, megabytes: u64) -> Result<Tmpfs, String> {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            return Err("not root: mounting a tmpfs needs root".into());
        }
        std::fs::create_dir_all(at).unwrap();
        let size = format!("size={megabytes}m");
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &size, "tmpfs"])
            .arg(at)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        match o.status.success() {
            true => Ok(Tmpfs(at.to_path_buf())),
            false => Err(String::from_utf8_lossy(&o.stderr).into_owned()),
        }
    }

    pub fn resize(&self, megabytes: u64) {
        let options = format!("remount,size={megabytes}m");
        let o = Command::new("mount")
            .args(["-o", &options])
            .arg(&self.0)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }

    /// Fills what room is left with a file, `filler` at the top (a disk that became full).
    pub fn fill(&self) {
        use std::io::Write;
        let mut filler = std::fs::File::create(self.0.join("filler")).unwrap();
        let block = vec![0u8; 1 << 16];
        while filler.write_all(&block).is_ok() {}
        // The last partial block: byte by byte, until not one more fits.
        while filler.write_all(&[0]).is_ok() {}
    }

    /// Removes the filler: room again.
    pub fn free(&self) {
        let _ = std::fs::remove_file(self.0.join("filler"));
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// A folder that can be made unwritable under a running process: immutable (`chattr +i`),
/// which refuses even root a new file or a rename in it, while files already open stay
/// writable. Writable again when dropped, so that the test's folder can be removed.
pub struct Unwritable(PathBuf);

impl Unwritable {
    /// The folder `dir` (made if missing), or why it cannot be made immutable here (not root,
    /// no `chattr`, a filesystem without the flag).
    pub fn at(dir: &Path) -> Result<Unwritable, String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let folder = Unwritable(dir.to_path_buf());
        folder.chattr("+i")?;
        folder.chattr("-i")?;
        Ok(folder)
    }

    /// Makes it unwritable.
    pub fn freeze(&self) {
        self.chattr("+i").unwrap();
    }

    /// Makes it writable again.
    pub fn thaw(&self) {
        self.chattr("-i").unwrap();
    }

    fn chattr(&self, flag: &str) -> Result<(), String> {
        let o = Command::new("chattr")
            .arg(flag)
            .arg(&self.0)
            .output()
            .map_err(|e| format!("chattr: {e}"))?;
        match o.status.success() {
            true => Ok(()),
            false => Err(String::from_utf8_lossy(&o.stderr).into_owned()),
        }
    }
}

impl Drop for Unwritable {
    fn drop(&mut self) {
        let _ = self.chattr("-i");
    }
}
