//! samples.csv read back (the writer is [`crate::csv`]): its header check and its row parser, in
//! one place for `skidsim resume` (which replays the rows before its checkpoint) and
//! `skidsim diff` (which streams two files a line at a time and parses only the lines that
//! differ).

use std::fmt;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use skidsim_model::sample::Sample;

/// The values of a row, in [`Sample::COLUMNS`] order.
pub type Values = [f64; Sample::COLUMNS.len()];

/// Why a data row could not be read.
#[derive(Debug)]
pub enum RowError {
    /// Not the columns' number of fields, plus the step.
    Fields(usize),
    /// A field that is not a number: its column and its text.
    NotANumber { column: &'static str, text: String },
}

impl fmt::Display for RowError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RowError::Fields(n) => write!(
                f,
                "{n} fields where a row has {} (the columns and the step)",
                Sample::COLUMNS.len() + 1
            ),
            RowError::NotANumber { column, text } => {
                write!(f, "`{text}` in column {column} is not a number")
            }
        }
    }
}

/// Fields of a row: the columns, then the step.
pub const FIELDS: usize = Sample::COLUMNS.len() + 1;

/// Splits a data row (without its line end) into its fields, unparsed.
pub fn split_fields(line: &str) -> Result<[&str; FIELDS], RowError> {
    let mut fields = [""; FIELDS];
    let (mut count, mut start) = (0, 0);
    // A byte loop: the fields are short, so a memchr per field costs more than it saves.
    // ',' is ASCII, so every cut is at a character boundary.
    for end in (0..=line.len()).filter(|&i| i == line.len() || line.as_bytes()[i] == b',') {
        if let Some(slot) = fields.get_mut(count) {
            *slot = &line[start..end];
        }
        count += 1;
        start = end + 1;
    }
    if count != FIELDS {
        return Err(RowError::Fields(count));
    }
    Ok(fields)
}

fn not_a_number(column: &'static str, field: &str) -> RowError {
    RowError::NotANumber {
        column,
        text: field.to_string(),
    }
}

/// Parses the field of a column.
pub fn parse_value(column: &'static str, field: &str) -> Result<f64, RowError> {
    field.parse().map_err(|_| not_a_number(column, field))
}

/// Parses the step field of a row.
pub fn parse_step(field: &str) -> Result<u64, RowError> {
    field.parse().map_err(|_| not_a_number("step", field))
}

/// A samples.csv streamed a line at a time, its header checked, each line kept as raw bytes
/// until it is parsed: comparing raw lines costs far less than parsing 55 floats.
pub struct SamplesReader {
    path: PathBuf,
    reader: BufReader<File>,
    line: Vec<u8>,
    /// The number (1-based) of the line in `line`.
    line_no: u64,
}

impl SamplesReader {
    /// Opens the file and checks its header row against the one [`crate::csv`] writes.
    pub fn open(path: &Path) -> anyhow::Result<SamplesReader> {
        let file = File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut reader = SamplesReader {
            path: path.to_path_buf(),
            reader: BufReader::with_capacity(1 << 20, file),
            line: Vec::with_capacity(2048),
            line_no: 0,
        };
        if !reader.next_line()? {
            bail!("{} is empty: it is not a samples.csv", path.display());
        }
        let header = String::from_utf8_lossy(reader.line());
        let expected = crate::csv::header();
        if header != expected {
            let found: Vec<&str> = header.split(',').collect();
            let wanted: Vec<&str> = expected.split(',').collect();
            let why = match found.iter().zip(&wanted).position(|(f, w)| f != w) {
                Some(i) => format!(
                    "field {} is `{}` where `{}` was expected",
                    i + 1,
                    found[i],
                    wanted[i]
                ),
                None => format!(
                    "{} fields where samples.csv has {}",
                    found.len(),
                    wanted.len()
                ),
            };
            bail!(
                "{}: not a samples.csv of skidsim: its header is not that of the samples ({why})",
                path.display()
            );
        }
        Ok(reader)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Reads the next line; false at the end of the file. A last line without its line end was
    /// cut mid-row (a truncated file, or one still being written): an error.
    pub fn next_line(&mut self) -> anyhow::Result<bool> {
        self.line.clear();
        let n = self
            .reader
            .read_until(b'\n', &mut self.line)
            .with_context(|| format!("cannot read {}", self.path.display()))?;
        if n == 0 {
            return Ok(false);
        }
        self.line_no += 1;
        if self.line.pop() != Some(b'\n') {
            bail!(
                "{} is truncated: its last line (line {}) is cut mid-row",
                self.path.display(),
                self.line_no
            );
        }
        if self.line.last() == Some(&b'\r') {
            self.line.pop();
        }
        Ok(true)
    }

    /// The line last read, without its line end.
    pub fn line(&self) -> &[u8] {
        &self.line
    }

    /// The number (1-based) of the line last read.
    pub fn line_no(&self) -> u64 {
        self.line_no
    }

    /// The step of the line last read (its last field), without splitting the rest.
    pub fn step(&self) -> anyhow::Result<u64> {
        let field = match self.line.iter().rposition(|&b| b == b',') {
            Some(i) => &self.line[i + 1..],
            None => &self.line[..],
        };
        let field = String::from_utf8_lossy(field);
        parse_step(&field).map_err(|e| self.error(&e))
    }

    /// The fields of the line last read, unparsed: a caller parses those it needs with
    /// [`SamplesReader::value`].
    pub fn fields(&self) -> anyhow::Result<[&str; FIELDS]> {
        let text = std::str::from_utf8(&self.line).map_err(|_| self.error(&"not text (UTF-8)"))?;
        split_fields(text).map_err(|e| self.error(&e))
    }

    /// Parses `field`, that of column `i` (of [`Sample::COLUMNS`]) in the line last read.
    pub fn value(&self, i: usize, field: &str) -> anyhow::Result<f64> {
        parse_value(Sample::COLUMNS[i], field).map_err(|e| self.error(&e))
    }

    /// An error in the line last read, naming the file and the line.
    fn error(&self, why: &dyn fmt::Display) -> anyhow::Error {
        anyhow::anyhow!("{} line {}: {why}", self.path.display(), self.line_no)
    }
}
