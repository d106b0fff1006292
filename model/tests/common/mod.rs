//! What the integration tests share: the repository's scenarios.

use std::path::PathBuf;

use skidsim_model::scenario::Scenario;

/// `scenarios/<name>.toml` of the repository, loaded and validated.
pub fn scenario(name: &str) -> Scenario {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios")
        .join(format!("{name}.toml"));
    skidsim_scenario::load(&path).unwrap_or_else(|e| panic!("{e}"))
}
