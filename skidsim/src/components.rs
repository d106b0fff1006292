//! Python components in the place of services (docs/components.md): which ones a run takes
//! (`--controller`, `--plant`, `--trajectory`, else the scenario's `[components]`), the Python
//! that runs them, the check before the run, their command lines, and the failure of their code
//! they report.
//!
//! A component's process is `python -m skidsim.component FILE.py:CLASS --role ROLE ...` (or
//! `FILE.fmu`: an FMI unit, hosted by `skidsim.fmu` in the same runner), supervised as the
//! service it replaces (same name, same restarts). When the user's code fails
//! (an exception, a NaN, a wrong value) it writes the message to its error file and exits 1: the
//! run then ends with that message instead of restarting a process that would fail the same way.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{anyhow, bail, Context};
use skidsim_scenario::ComponentSpec;

/// The roles a component can take, by the participant name of the service it replaces.
pub const ROLES: [&str; 3] = ["controller", "plant", "trajectory"];

/// A Python class in the place of one service, and the interpreter that runs it.
#[derive(Clone, Debug)]
pub struct PythonComponent {
    /// One of [`ROLES`].
    pub role: &'static str,
    /// Its file made absolute, so that it does not depend on the working directory.
    pub spec: ComponentSpec,
    pub python: PathBuf,
}

/// The components of a run, at most one a role.
#[derive(Clone, Debug, Default)]
pub struct Components(Vec<PythonComponent>);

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

/// The file beside a run's output naming the Python class of `role`, for `skidsim resume`.
fn saved_file(out: &Path, role: &str) -> PathBuf {
    out.join(format!("{role}.component"))
}

impl Components {
    /// The run's components: for each role of [`ROLES`] the one `given` (the command line's,
    /// in that order), else the one the scenario file names, else none (the service).
    pub fn of_run(
        given: [Option<&ComponentSpec>; 3],
        scenario: &Path,
        python_given: Option<&Path>,
    ) -> anyhow::Result<Components> {
        let named = skidsim_scenario::components(scenario).map_err(|e| anyhow!("{e}"))?;
        let named = [named.controller, named.plant, named.trajectory];
        let mut components = Vec::new();
        for ((role, given), named) in ROLES.into_iter().zip(given).zip(named) {
            let Some(spec) = given.cloned().or(named) else {
                continue;
            };
            let file = std::path::absolute(&spec.file)
                .with_context(|| format!("{}", spec.file.display()))?;
            components.push(PythonComponent {
                role,
                spec: ComponentSpec { file, ..spec },
                python: python(python_given),
            });
        }
        Ok(Components(components))
    }

    pub fn iter(&self) -> impl Iterator<Item = &PythonComponent> {
        self.0.iter()
    }

    /// The component in the place of the participant `name`, if any.
    pub fn of(&self, name: &str) -> Option<&PythonComponent> {
        self.0.iter().find(|c| c.role == name)
    }

    /// Before the run: each loads, builds for the scenario and snapshots (a bad usage else).
    pub fn check(&self, scenario: &Path) -> anyhow::Result<()> {
        self.0.iter().try_for_each(|c| c.check(scenario))
    }

    /// Records the run's components in its output folder for `skidsim resume`: a file for each
    /// role a component took, none for a role its service ran.
    pub fn save(&self, out: &Path) -> anyhow::Result<()> {
        for role in ROLES {
            let path = saved_file(out, role);
            match self.of(role) {
                Some(c) => std::fs::write(&path, format!("{}\n", c.spec)),
                None => match std::fs::remove_file(&path) {
                    Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
                    _ => Ok(()),
                },
            }
            .with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(())
    }

    /// The components a run in `out` was recorded with, run by `$SKIDSIM_PYTHON` if set (resume
    /// and forks take no `--python`), else as [`python`] finds one.
    pub fn saved(out: &Path) -> anyhow::Result<Components> {
        let given = std::env::var_os("SKIDSIM_PYTHON")
            .filter(|v| !v.is_empty())
            .map(PathBuf::from);
        let mut components = Vec::new();
        for role in ROLES {
            let path = saved_file(out, role);
            let Ok(text) = std::fs::read_to_string(&path) else {
                continue;
            };
            let spec = ComponentSpec::parse(text.trim())
                .map_err(|e| anyhow!("{}: {e}", path.display()))?;
            components.push(PythonComponent {
                role,
                spec,
                python: python(given.as_deref()),
            });
        }
        Ok(Components(components))
    }
}

impl PythonComponent {
    /// The command that runs it, writing a failure of its code to `error_file`.
    pub fn command(&self, error_file: &Path) -> Command {
        let mut cmd = Command::new(&self.python);
        cmd.arg("-m")
            .arg("skidsim.component")
            .arg(self.spec.to_string())
            .arg("--role")
            .arg(self.role)
            .arg("--error-file")
            .arg(error_file);
        cmd
    }

    /// Before the run: the interpreter runs `skidsim.component`, which loads the class, builds
    /// it for the scenario and snapshots it; the error says what failed (a bad usage: exit 2).
    fn check(&self, scenario: &Path) -> anyhow::Result<()> {
        let out = Command::new(&self.python)
            .args(["-m", "skidsim.component"])
            .arg(self.spec.to_string())
            .args(["--role", self.role, "--check"])
            .arg(scenario)
            .output()
            .with_context(|| {
                format!(
                    "cannot start {} for the {} component {} (give --python or SKIDSIM_PYTHON)",
                    self.python.display(),
                    self.role,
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
            "the {} component {} does not load with {}: {why}",
            self.role,
            self.spec,
            self.python.display()
        )
    }
}

/// The message a component's process left in `error_file` when its code failed, if any.
pub fn failure(error_file: &Path) -> Option<String> {
    let text = std::fs::read_to_string(error_file).ok()?;
    Some(text.trim().to_string()).filter(|t| !t.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(text: &str) -> ComponentSpec {
        ComponentSpec::parse(text).unwrap()
    }

    #[test]
    fn the_command_line_wins_role_by_role_and_a_run_keeps_its_components() {
        let dir = tempfile::tempdir().unwrap();
        let scenario = dir.path().join("s.toml");
        let paper = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml");
        std::fs::write(
            &scenario,
            std::fs::read_to_string(paper).unwrap()
                + "[components]\ncontroller = \"laws/pd.py:Pd\"\nplant = \"p.py:P\"\n",
        )
        .unwrap();
        let given = spec("/abs/eight.py:Eight");
        let other = spec("/abs/kin.fmu");
        let run = Components::of_run([None, Some(&other), Some(&given)], &scenario, None).unwrap();
        let named: Vec<_> = run.iter().map(|c| (c.role, c.spec.to_string())).collect();
        assert_eq!(
            named,
            [
                (
                    "controller",
                    dir.path().join("laws/pd.py:Pd").display().to_string()
                ),
                ("plant", "/abs/kin.fmu".to_string()),
                ("trajectory", "/abs/eight.py:Eight".to_string()),
            ]
        );
        assert_eq!(run.of("plant").unwrap().spec, other);
        assert!(run.of("recorder").is_none());

        let out = dir.path().join("out");
        std::fs::create_dir_all(&out).unwrap();
        run.save(&out).unwrap();
        let saved = Components::saved(&out).unwrap();
        let again: Vec<_> = saved.iter().map(|c| (c.role, c.spec.to_string())).collect();
        assert_eq!(again, named);
        // A run of the services alone leaves no component behind for a resume.
        Components::default().save(&out).unwrap();
        assert_eq!(Components::saved(&out).unwrap().iter().count(), 0);
    }
}
