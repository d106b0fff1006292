//! What the workspace's tests share, so that each helper exists once: the checkout's paths,
//! scenarios made shorter, the in-process reference digest, a child process killed when
//! dropped, a free loopback port and the wait for a listener on it.

use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

use skidsim_model::runner::InProcessRun;
use skidsim_model::sample::RunDigest;
use skidsim_model::scenario::Scenario;

/// The checkout's root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A scenario file of `scenarios/`.
pub fn scenario(name: &str) -> PathBuf {
    repo().join("scenarios").join(name)
}

/// The text of `scenarios/<name>` with another duration.
pub fn shortened_text(name: &str, seconds: f64) -> String {
    let text = std::fs::read_to_string(scenario(name)).unwrap();
    let lines: Vec<String> = text
        .lines()
        .map(|l| match l.starts_with("duration = ") {
            true => format!("duration = {seconds}"),
            false => l.to_string(),
        })
        .collect();
    lines.join("\n")
}

/// A copy of `scenarios/<name>` with another duration, in `dir`.
pub fn shortened(name: &str, seconds: f64, dir: &Path) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, shortened_text(name, seconds)).unwrap();
    path
}

/// The digest of the scenario's run by the in-process runner: what every distributed run of it
/// must reproduce.
pub fn in_process_digest(scenario: &Scenario) -> String {
    let mut digest = RunDigest::new();
    InProcessRun::new(scenario)
        .run_to_end(|s| digest.add(s))
        .unwrap();
    digest.hex()
}

/// A child process killed when dropped, so that no test leaves one behind, even when it fails.
pub struct Guard(pub Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Guard {
    pub fn wait_timeout(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.0.try_wait().unwrap() {
                return status;
            }
            assert!(Instant::now() < deadline, "timed out after {timeout:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// What the child printed, once it has ended: (stdout, stderr).
    pub fn take_output(&mut self) -> (String, String) {
        use std::io::Read;
        let (mut stdout, mut stderr) = (String::new(), String::new());
        if let Some(mut o) = self.0.stdout.take() {
            let _ = o.read_to_string(&mut stdout);
        }
        if let Some(mut e) = self.0.stderr.take() {
            let _ = e.read_to_string(&mut stderr);
        }
        (stdout, stderr)
    }
}

/// A loopback port free now, below the ephemeral range, as the supervisor picks the
/// time-master's.
pub fn free_port() -> u16 {
    skidsim_lockstep::network::free_loopback_port().unwrap()
}

/// Waits until something accepts connections on `port` of loopback; panics after `timeout`.
pub fn wait_until_listening(port: u16, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    let address = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    while std::net::TcpStream::connect_timeout(&address, Duration::from_millis(100)).is_err() {
        assert!(Instant::now() < deadline, "nothing listens on port {port}");
        std::thread::sleep(Duration::from_millis(5));
    }
}
