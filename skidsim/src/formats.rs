//! The files a run's samples are written to (`--formats`; docs/formats.md): each has its
//! readers and its cost, so a run writes those it is for.

use std::path::Path;

use clap::ValueEnum;

/// One file of a run's samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// samples.csv: text, one line per row; kept whole up to the last row written if the
    /// recorder is killed.
    Csv,
    /// samples.parquet: typed, compressed columns for pandas, polars and Arrow; complete once
    /// the run ends.
    Parquet,
    /// run.mcap: the run as Foxglove's well-known messages at their simulated times.
    Mcap,
}

/// `--formats` unset.
pub const DEFAULT_FORMATS: &str = "csv,parquet,mcap";

impl Format {
    pub fn file_name(self) -> &'static str {
        match self {
            Format::Csv => "samples.csv",
            Format::Parquet => "samples.parquet",
            Format::Mcap => "run.mcap",
        }
    }
}

/// The samples file of a run's folder that reads back fastest: samples.parquet if it is there,
/// else samples.csv (a run recorded without Parquet, or killed before it completed the file).
pub fn samples_file(dir: &Path) -> Option<(Format, std::path::PathBuf)> {
    [Format::Parquet, Format::Csv]
        .into_iter()
        .find_map(|f| samples_file_of(dir, f).map(|path| (f, path)))
}

/// The file of `format` in a run's folder, if it is there and complete (a samples.parquet ends
/// with its footer).
pub fn samples_file_of(dir: &Path, format: Format) -> Option<std::path::PathBuf> {
    let path = dir.join(format.file_name());
    (path.is_file() && (format != Format::Parquet || complete_parquet(&path))).then_some(path)
}

/// Whether a Parquet file ends with its footer (a recorder killed mid-run leaves one without).
fn complete_parquet(path: &Path) -> bool {
    use std::io::{Read, Seek, SeekFrom};
    let mut magic = [0u8; 4];
    std::fs::File::open(path)
        .and_then(|mut f| {
            f.seek(SeekFrom::End(-4))?;
            f.read_exact(&mut magic)
        })
        .is_ok_and(|()| &magic == b"PAR1")
}
