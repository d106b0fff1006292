//! A run's samples read back a row at a time from whichever file it has (samples.parquet, else
//! samples.csv: [`crate::formats::samples_file`]), for `skidsim resume` and forks, which replay
//! the rows before their checkpoint, and for `skidsim diff`.

use std::path::{Path, PathBuf};

use anyhow::bail;
use skidsim_model::sample::Sample;

use crate::formats::{samples_file, Format};
use crate::parquet_samples::ParquetRows;
use crate::samples::{SamplesReader, Values};

pub enum SampleRows {
    /// A line at a time, parsed on demand.
    Csv(SamplesReader),
    /// The row last read, decoded.
    Parquet {
        rows: ParquetRows,
        values: Box<Values>,
        step: u64,
    },
}

impl SampleRows {
    /// The samples of the run in `dir`.
    pub fn open_dir(dir: &Path) -> anyhow::Result<SampleRows> {
        match samples_file(dir) {
            Some((format, path)) => SampleRows::open(format, &path),
            None => bail!(
                "{} holds neither a complete samples.parquet nor samples.csv: no samples to read \
                 back",
                dir.display()
            ),
        }
    }

    pub fn open(format: Format, path: &Path) -> anyhow::Result<SampleRows> {
        Ok(match format {
            Format::Parquet => SampleRows::Parquet {
                rows: ParquetRows::open(path)?,
                values: Box::new([0.0; Sample::COLUMNS.len()]),
                step: 0,
            },
            Format::Csv => SampleRows::Csv(SamplesReader::open(path)?),
            Format::Mcap => bail!("{}: run.mcap is not read back", path.display()),
        })
    }

    pub fn path(&self) -> &Path {
        match self {
            SampleRows::Csv(r) => r.path(),
            SampleRows::Parquet { rows, .. } => rows.path(),
        }
    }

    /// The line the row last read has in samples.csv (the header is line 1), whichever the file.
    pub fn line_no(&self) -> u64 {
        match self {
            SampleRows::Csv(r) => r.line_no(),
            SampleRows::Parquet { rows, .. } => rows.rows() + 1,
        }
    }

    /// The file and where in it the row last read is: its line or its row.
    pub fn position(&self) -> String {
        match self {
            SampleRows::Csv(r) => format!("{} line {}", r.path().display(), r.line_no()),
            SampleRows::Parquet { rows, .. } => {
                format!("{} row {}", rows.path().display(), rows.rows())
            }
        }
    }

    /// Reads the next row; false at the end.
    pub fn advance(&mut self) -> anyhow::Result<bool> {
        match self {
            SampleRows::Csv(r) => r.next_line(),
            SampleRows::Parquet { rows, values, step } => match rows.next_row(values)? {
                Some(s) => {
                    *step = s;
                    Ok(true)
                }
                None => Ok(false),
            },
        }
    }

    /// The step of the row last read.
    pub fn step(&self) -> anyhow::Result<u64> {
        match self {
            SampleRows::Csv(r) => r.step(),
            SampleRows::Parquet { step, .. } => Ok(*step),
        }
    }

    /// The values of the row last read.
    pub fn values(&self, out: &mut Values) -> anyhow::Result<()> {
        match self {
            SampleRows::Csv(r) => {
                let fields = r.fields()?;
                for (i, (v, field)) in out.iter_mut().zip(&fields).enumerate() {
                    *v = r.value(i, field)?;
                }
            }
            SampleRows::Parquet { values, .. } => *out = **values,
        }
        Ok(())
    }

    /// The next row into `values`, and its step; None at the end.
    pub fn next_row(&mut self, values: &mut Values) -> anyhow::Result<Option<u64>> {
        if !self.advance()? {
            return Ok(None);
        }
        self.values(values)?;
        self.step().map(Some)
    }

    /// Moves the file aside as `<stem>.before-resume.<ext>`, for a resume that writes the run's
    /// files anew; returns where it is now.
    pub fn move_aside(path: &Path) -> anyhow::Result<PathBuf> {
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("samples");
        let (stem, ext) = name.split_once('.').unwrap_or((name, ""));
        let to = path.with_file_name(format!("{stem}.before-resume.{ext}"));
        std::fs::rename(path, &to)
            .map_err(|e| anyhow::anyhow!("cannot move {}: {e}", path.display()))?;
        Ok(to)
    }
}
