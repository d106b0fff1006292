//! The credentials of a secured local run (`skidsim run --secure`): given, or made for the run.

use std::path::{Path, PathBuf};

use anyhow::anyhow;
use skidsim_lockstep::access::{parse_participants, write_credentials, DEFAULT_PARTICIPANTS};

/// The credentials of a secured local run: given, or made for this one run in a private
/// temporary folder that is removed when this is dropped.
pub enum RunCredentials {
    Given(PathBuf),
    Temporary(PathBuf),
}

impl RunCredentials {
    /// Credentials for the default participants (those `skidsim run` starts), valid a day.
    pub fn temporary() -> anyhow::Result<Self> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let dir = std::env::temp_dir().join(format!(
            "skidsim-credentials-{}-{nanos}",
            std::process::id()
        ));
        let participants = parse_participants(&DEFAULT_PARTICIPANTS.split(',').collect::<Vec<_>>())
            .map_err(|e| anyhow!(e))?;
        write_credentials(&dir, &participants, &[], 1)?;
        Ok(RunCredentials::Temporary(dir))
    }

    pub fn root(&self) -> &Path {
        match self {
            RunCredentials::Given(dir) | RunCredentials::Temporary(dir) => dir,
        }
    }
}

impl Drop for RunCredentials {
    fn drop(&mut self) {
        if let RunCredentials::Temporary(dir) = self {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}
