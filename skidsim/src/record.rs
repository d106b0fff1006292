//! The sink of a run: whatever produces the samples (in-process or over the network) hands them
//! here one by one, and the recorder streams them to the sample files of its `--formats`
//! (samples.csv, samples.parquet, run.mcap), the digest, the summary statistics and the
//! decimated plot buffer, so no run length is limited by memory.

use std::io;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use skidsim_model::sample::{RunDigest, Sample};
use skidsim_model::scenario::Scenario;
use skidsim_protocol::durable::write_atomically;
use skidsim_protocol::saved::KeptCheckpoints;

use crate::cli::RecordingArgs;
use crate::csv::CsvFile;
use crate::formats::Format;
use crate::foxglove_view::FoxgloveView;
use crate::parquet_samples::ParquetFile;
use crate::plots::{self, PlotBuffer};
use crate::recorder_state::{is_kept_step, RecorderState};
use crate::rows::{RowFile, RowFiles};
use crate::summary::{NetworkReport, Stats, Summary};

/// How a run ended, as its driver saw it.
pub struct RunEnd {
    /// Why the run stopped early, if it did.
    pub error: Option<String>,
    /// Time the source spent producing the samples (computing or receiving them).
    pub simulation_seconds: f64,
    /// Time of the whole produce-and-record loop.
    pub loop_seconds: f64,
    /// When the command started, for the wall time.
    pub started: Instant,
    /// For a distributed run: its id and what each participant rejected.
    pub network: Option<NetworkReport>,
}

/// What a run writes to its output directory, sample by sample (not the lockstep's `Recorder`,
/// the participant that receives the samples over the network).
pub struct RunOutput {
    scenario: Scenario,
    dir: PathBuf,
    every: u64,
    formats: Vec<Format>,
    files: RowFiles,
    rows: u64,
    digest: RunDigest,
    stats: Stats,
    plot: PlotBuffer,
    /// Where the recorder's state is written before each checkpoint step, if it is.
    keep_states: Option<KeptCheckpoints>,
}

/// Where a fork's sample files start: the files of its base's folder, up to a step.
#[derive(Clone, Copy)]
pub struct Prefix<'a> {
    pub base: &'a Path,
    pub until: u64,
}

impl RunOutput {
    /// Creates `dir` and in it the sample file of each of the formats, and starts the live view
    /// if there is one.
    pub fn create(
        scenario: &Scenario,
        dir: &Path,
        every: u64,
        recording: &RecordingArgs,
    ) -> anyhow::Result<RunOutput> {
        RunOutput::open(scenario, dir, every, recording, None)
    }

    /// Why a fork's recorder cannot go on from its base's files and state
    /// ([`RunOutput::continue_from`]), if it cannot: run.mcap and the live view are written
    /// from rows, and each other file is copied from the base's own.
    pub fn cannot_continue(recording: &RecordingArgs, base: &Path) -> Option<String> {
        if recording.live.is_some() {
            return Some("the live view is sent every row".into());
        }
        recording.formats.iter().find_map(|&format| match format {
            Format::Mcap => Some("run.mcap is written from every row".into()),
            _ if crate::formats::samples_file_of(base, format).is_none() => Some(format!(
                "the base has no complete {} to copy",
                format.file_name()
            )),
            _ => None,
        })
    }

    /// The recorder of a fork from `prefix`: its sample files start with the base's rows before
    /// `prefix.until`, copied, and its digest, statistics and plots go on from the base's
    /// `state` at that step. [`RunOutput::cannot_continue`] must have said it can.
    pub fn continue_from(
        scenario: &Scenario,
        dir: &Path,
        recording: &RecordingArgs,
        prefix: Prefix<'_>,
        state: RecorderState,
    ) -> anyhow::Result<RunOutput> {
        let why = |e: String| anyhow::anyhow!("the recorder state of step {}: {e}", prefix.until);
        let stats = Stats::resume(scenario, state.stats).map_err(why)?;
        let plot = PlotBuffer::resume(scenario.steps, prefix.until, state.plot).map_err(why)?;
        if state.rows != prefix.until {
            return Err(why(format!(
                "{} rows were written where {} were expected",
                state.rows, prefix.until
            )));
        }
        let mut output = RunOutput::open(scenario, dir, 1, recording, Some(prefix))?;
        output.rows = state.rows;
        output.digest = state.digest;
        output.stats = stats;
        output.plot = plot;
        Ok(output)
    }

    /// Writes the recorder's state into the kept checkpoints' folder before each kept
    /// checkpoint step from now on, for forks (`skidsim run --keep-checkpoints`).
    pub fn keep_states(&mut self, kept: &KeptCheckpoints) {
        self.keep_states = Some(kept.clone());
    }

    fn open(
        scenario: &Scenario,
        dir: &Path,
        every: u64,
        recording: &RecordingArgs,
        prefix: Option<Prefix<'_>>,
    ) -> anyhow::Result<RunOutput> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the output directory {}", dir.display()))?;
        let mut formats: Vec<Format> = Vec::new();
        for format in &recording.formats {
            if !formats.contains(format) {
                formats.push(*format);
            }
        }
        let mut files = Vec::new();
        for &format in &formats {
            let path = dir.join(format.file_name());
            let base = prefix.map(|p| (p.base.join(format.file_name()), p.until));
            let file: anyhow::Result<Box<dyn RowFile>> = match (format, &base) {
                (Format::Csv, None) => Ok(Box::new(CsvFile::create(&path)?)),
                (Format::Csv, Some((from, k))) => {
                    Ok(Box::new(CsvFile::continuing(&path, from, *k)?))
                }
                (Format::Parquet, None) => Ok(Box::new(ParquetFile::create(&path)?)),
                (Format::Parquet, Some((from, k))) => {
                    Ok(Box::new(ParquetFile::continuing(&path, from, *k)?))
                }
                // With the live view, below.
                (Format::Mcap, _) => continue,
            };
            let file = file.with_context(|| match &base {
                Some((from, _)) => {
                    format!("cannot write {} from {}", path.display(), from.display())
                }
                None => format!("cannot write {}", path.display()),
            })?;
            files.push((path.display().to_string(), file));
        }
        let mcap = formats
            .contains(&Format::Mcap)
            .then(|| dir.join(Format::Mcap.file_name()));
        if mcap.is_some() || recording.live.is_some() {
            let view =
                FoxgloveView::new(mcap.as_deref(), recording.live).with_context(
                    || match &mcap {
                        Some(path) => format!("cannot write {}", path.display()),
                        None => "cannot start the live view".to_string(),
                    },
                )?;
            if let Some(addr) = view.live_address() {
                println!(
                    "live view on ws://{addr} (Foxglove: open a connection, Foxglove WebSocket)"
                );
            }
            let name = match &mcap {
                Some(path) => path.display().to_string(),
                None => "the live view".to_string(),
            };
            files.push((name, Box::new(view)));
        }
        Ok(RunOutput {
            scenario: scenario.clone(),
            dir: dir.to_path_buf(),
            every: every.max(1),
            formats,
            files: RowFiles::start(files)
                .context("cannot start the writers of the sample files")?,
            rows: 0,
            digest: RunDigest::new(),
            stats: Stats::new(scenario),
            plot: PlotBuffer::new(scenario.steps),
            keep_states: None,
        })
    }

    /// Writes the summary of a distributed run that has not ended yet, which the summary at its
    /// end replaces: should that one never be written (this process killed, the disk full),
    /// `skidsim resume` still finds the run's id and settings.
    pub fn write_unfinished_summary(&self, run_id: &str, secured: bool) -> anyhow::Result<()> {
        let summary = serde_json::json!({
            "scenario": self.scenario.name,
            "completed": false,
            "error": "the run has not ended: it is running, or the process recording it was \
                      stopped before it could write its summary",
            "mode": "distributed",
            "every": self.every,
            "network": { "run_id": run_id, "secured": secured },
        });
        let path = self.dir.join("summary.json");
        write_atomically(&path, format!("{summary:#}\n").as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))
    }

    /// Records step k; samples must come in step order.
    pub fn record(&mut self, sample: &Sample) -> io::Result<()> {
        self.record_values(sample.step, sample.reference.segment, &sample.values())
    }

    /// Records step k given as its values (a row read back from a sample file) and the trajectory
    /// segment it is in.
    pub fn record_values(
        &mut self,
        step: u64,
        segment: u32,
        values: &[f64; Sample::COLUMNS.len()],
    ) -> io::Result<()> {
        if let Some(kept) = self
            .keep_states
            .as_ref()
            .filter(|kept| is_kept_step(&self.scenario, kept, step))
        {
            RecorderState {
                step,
                rows: self.rows,
                digest: self.digest.clone(),
                stats: self.stats.state(),
                plot: self.plot.state().clone(),
            }
            .write(&kept.dir)?;
        }
        self.digest.add_values(step, values);
        self.stats.add(step, segment, values);
        self.plot.add(values);
        if step.is_multiple_of(self.every) {
            self.files.push(step, values)?;
            self.rows += 1;
        }
        Ok(())
    }

    /// Writes every row recorded so far to the sample files: a checkpoint waits for it, so
    /// that whatever stops this process after the checkpoint, `skidsim resume` finds its rows.
    pub fn flush(&mut self) -> io::Result<()> {
        self.files.flush()
    }

    /// Completes the sample files, draws the plots and writes `summary.json`. A sample file
    /// that could not be written whole is the run's error (unless it had one): the summary
    /// still says what was recorded.
    pub fn finish(mut self, end: RunEnd) -> anyhow::Result<Summary> {
        let files_error = self.files.close().err().map(|e| e.to_string());
        let error = end.error.or(files_error);
        // A file that cannot be written after the run failed (the disk is full) does not hide
        // why it failed.
        let cause = error.clone();
        let after_the_cause = |e: anyhow::Error| match &cause {
            Some(why) => anyhow::anyhow!("{why}; then {e:#}"),
            None => e,
        };
        let stats = self.stats.finish();
        let plot_warning =
            plots::render(&self.dir, &self.scenario, self.plot.finish(), &stats.faults)
                .map_err(after_the_cause)?;
        let summary = Summary {
            scenario: self.scenario.name.clone(),
            completed: error.is_none(),
            error,
            steps: self.digest.samples(),
            digest: self.digest.hex(),
            steps_per_second: self.digest.samples() as f64 / end.simulation_seconds,
            simulation_seconds: end.simulation_seconds,
            loop_seconds: end.loop_seconds,
            wall_seconds: end.started.elapsed().as_secs_f64(),
            rows: self.rows,
            every: self.every,
            files: self.formats.iter().map(|f| f.file_name()).collect(),
            warnings: plot_warning.into_iter().collect(),
            mode: if end.network.is_some() {
                "distributed"
            } else {
                "in-process"
            },
            network: end.network,
            stats,
        };
        let path = self.dir.join("summary.json");
        let mut json = serde_json::to_vec_pretty(&summary)?;
        json.push(b'\n');
        // Atomically: a failed write leaves the summary written when the run started.
        write_atomically(&path, &json)
            .with_context(|| format!("cannot write {}", path.display()))
            .map_err(after_the_cause)?;
        Ok(summary)
    }
}
