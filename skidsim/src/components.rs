//! Python components in the place of a service (docs/components.md): which one a run takes
//! (`--controller`, else the scenario's `[components]`), the Python that runs it, the check
//! before the run, its command line, and the failure of its code it reports.
//!
//! A component's process is `python -m skidsim.component FILE.py:CLASS --role ROLE ...`,
//! supervised as the service it replaces (same name, same restarts). When the user's code fails
//! (an exception, a NaN, a wrong value) it writes the message to its error file and exits 1: the
//! run then ends with that message instead of restarting a process that would fail the same way.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{anyhow, bail, Context};
use skidsim_scenario::ComponentSpec;

/// The file beside the run's output naming its Python controller, for `skidsim resume`.
const CONTROLLER_FILE: &str = "controller.component";

/// A Python controller and the interpreter that runs it.
#[derive(Clone, Debug)]
pub struct PythonComponent {
    /// Its file made absolute, so that it does not depend on the working directory.
    pub spec: ComponentSpec,
    pub python: PathBuf,
}

/// The interpreter: as given (`--python`, `SKIDSIM_PYTHON`), else the checkout's `.venv`
/// (made by `scripts/lib/setup.sh`) if this binary was built in one, else `python3`.
pub fn python(given: Option<&Path>) -> PathBuf {
    if let Some(p) = given {
        return p.to_path_buf();
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    if venv.exists() {
        return venv;
    }
    PathBuf::from("python3")
}

impl PythonComponent {
    /// The run's controller: `given` (the command line's), else the one the scenario file
    /// names, else none (the controller service).
    pub fn controller(
        given: Option<&ComponentSpec>,
        scenario: &Path,
        python_given: Option<&Path>,
    ) -> anyhow::Result<Option<PythonComponent>> {
        let spec = match given {
            Some(spec) => Some(spec.clone()),
            None => {
                skidsim_scenario::components(scenario)
                    .map_err(|e| anyhow!("{e}"))?
                    .controller
            }
        };
        spec.map(|spec| {
            let file = std::path::absolute(&spec.file)
                .with_context(|| format!("{}", spec.file.display()))?;
            Ok(PythonComponent {
                spec: ComponentSpec { file, ..spec },
                python: python(python_given),
            })
        })
        .transpose()
    }

    /// The command that runs it as `role`, writing a failure of its code to `error_file`.
    pub fn command(&self, role: &str, error_file: &Path) -> Command {
        let mut cmd = Command::new(&self.python);
        cmd.arg("-m")
            .arg("skidsim.component")
            .arg(self.spec.to_string())
            .arg("--role")
            .arg(role)
            .arg("--error-file")
            .arg(error_file);
        cmd
    }

    /// Before the run: the interpreter runs `skidsim.component`, which loads the class, builds
    /// it for the scenario and snapshots it; the error says what failed (a bad usage: exit 2).
    pub fn check(&self, scenario: &Path) -> anyhow::Result<()> {
        let out = Command::new(&self.python)
            .args(["-m", "skidsim.component"])
            .arg(self.spec.to_string())
            .args(["--role", "controller", "--check"])
            .arg(scenario)
            .output()
            .with_context(|| {
                format!(
                    "cannot start {} for the component {} (give --python or SKIDSIM_PYTHON)",
                    self.python.display(),
                    self.spec
                )
            })?;
        if out.status.success() {
            return Ok(());
        }
        let stderr = String::from_utf8_lossy(&out.stderr);
        let last = stderr.trim().lines().last().unwrap_or("").trim();
        let why = last.strip_prefix("error: ").unwrap_or(last);
        bail!(
            "the component {} does not load with {}: {why}",
            self.spec,
            self.python.display()
        )
    }

    /// Records the run's controller in its output folder for `skidsim resume`: the component,
    /// or (none) that the controller service ran.
    pub fn save(component: Option<&PythonComponent>, out: &Path) -> anyhow::Result<()> {
        let path = out.join(CONTROLLER_FILE);
        match component {
            Some(c) => std::fs::write(&path, format!("{}\n", c.spec)),
            None => match std::fs::remove_file(&path) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
                _ => Ok(()),
            },
        }
        .with_context(|| format!("cannot write {}", path.display()))
    }

    /// The controller a run in `out` was recorded with, if a component.
    pub fn saved(out: &Path) -> anyhow::Result<Option<PythonComponent>> {
        let path = out.join(CONTROLLER_FILE);
        let Ok(text) = std::fs::read_to_string(&path) else {
            return Ok(None);
        };
        let spec =
            ComponentSpec::parse(text.trim()).map_err(|e| anyhow!("{}: {e}", path.display()))?;
        Ok(Some(PythonComponent {
            spec,
            python: python(None),
        }))
    }
}

/// The message a component's process left in `error_file` when its code failed, if any.
pub fn failure(error_file: &Path) -> Option<String> {
    let text = std::fs::read_to_string(error_file).ok()?;
    Some(text.trim().to_string()).filter(|t| !t.is_empty())
}
