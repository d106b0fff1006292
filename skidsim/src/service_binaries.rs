//! The service binaries a local run starts, their participant names, and where they are.

use std::path::{Path, PathBuf};

/// The service binaries, in start order: the time-master first, as everyone connects to it.
pub const SERVICES: [&str; 4] = [
    "time-master",
    "plant-service",
    "controller-service",
    "trajectory-service",
];

/// The identity (participant name) of a service started here: its name without `-service`.
pub fn identity(service: &str) -> &str {
    service.strip_suffix("-service").unwrap_or(service)
}

/// The service binary of a participant name.
pub fn service_of(participant: &str) -> Option<&'static str> {
    SERVICES
        .iter()
        .copied()
        .find(|s| s.strip_suffix("-service") == Some(participant))
}

/// Where the service binaries are: `$SKIDSIM_BIN_DIR`, else beside this executable (or one
/// level up, for test executables under `target/*/deps`).
pub fn default_bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("SKIDSIM_BIN_DIR") {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().unwrap_or_default();
    let dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    if dir.join(SERVICES[0]).exists() {
        return dir;
    }
    dir.parent().map(Path::to_path_buf).unwrap_or(dir)
}
