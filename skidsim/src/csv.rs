//! samples.csv: one line per row, the shortest text of each value that parses back to its bits
//! (read back by [`crate::samples`]).

use std::fmt::Write as _;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

use skidsim_model::sample::Sample;

use crate::rows::{Row, RowFile};

/// The header row of samples.csv: [`Sample::COLUMNS`], then `step` (read back by
/// [`crate::samples`]).
pub fn header() -> String {
    format!("{},step", Sample::COLUMNS.join(","))
}

pub struct CsvFile {
    out: BufWriter<File>,
    line: String,
}

impl CsvFile {
    /// Creates the file with its header row: [`Sample::COLUMNS`], then `step`.
    pub fn create(path: &Path) -> io::Result<CsvFile> {
        let mut out = BufWriter::with_capacity(1 << 16, File::create(path)?);
        writeln!(out, "{}", header())?;
        Ok(CsvFile {
            out,
            line: String::with_capacity(1024),
        })
    }
}

impl RowFile for CsvFile {
    fn write(&mut self, rows: &[Row]) -> io::Result<()> {
        for (step, values) in rows {
            self.line.clear();
            // `{}` of f64 is the shortest text that parses back to the same bits.
            for v in values {
                let _ = write!(self.line, "{v},");
            }
            let _ = writeln!(self.line, "{step}");
            self.out.write_all(self.line.as_bytes())?;
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> io::Result<()> {
        self.out.flush()
    }
}
