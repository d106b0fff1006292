//! samples.csv: one line per row, the shortest text of each value that parses back to its bits
//! (read back by [`crate::samples`]).
//!
//! The file holds whole rows only: a write that fails (a full disk) is cut back to the last
//! whole row, so what was recorded before it stays readable and resumable.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{self, BufRead, Write};
use std::path::Path;

use skidsim_model::sample::Sample;

use crate::rows::{Row, RowFile};

/// The header row of samples.csv: [`Sample::COLUMNS`], then `step` (read back by
/// [`crate::samples`]).
pub fn header() -> String {
    format!("{},step", Sample::COLUMNS.join(","))
}

/// Bytes of formatted rows gathered before a write.
const BUFFER: usize = 1 << 16;

pub struct CsvFile {
    file: File,
    /// Formatted rows not yet written.
    buffer: Vec<u8>,
    /// Bytes of whole rows in the file.
    whole: u64,
    line: String,
}

impl CsvFile {
    /// Creates the file with its header row: [`Sample::COLUMNS`], then `step`.
    pub fn create(path: &Path) -> io::Result<CsvFile> {
        let mut csv = CsvFile {
            file: File::create(path)?,
            buffer: Vec::with_capacity(BUFFER + 4096),
            whole: 0,
            line: String::with_capacity(1024),
        };
        writeln!(csv.buffer, "{}", header())?;
        csv.write_out()?;
        Ok(csv)
    }

    /// The file of a fork: its header and the rows of the steps before `until` copied from the
    /// base's samples.csv `base` (their text is the same whichever run wrote it).
    pub fn continuing(path: &Path, base: &Path, until: u64) -> io::Result<CsvFile> {
        let mut csv = CsvFile::create(path)?;
        let mut reader = io::BufReader::with_capacity(BUFFER, File::open(base)?);
        let ends = |what: String| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!("{}: {what}", base.display()),
            )
        };
        let mut line = Vec::with_capacity(4096);
        reader.read_until(b'\n', &mut line)?;
        if line.strip_suffix(b"\n") != Some(header().as_bytes()) {
            return Err(ends("its header is not that of samples.csv".into()));
        }
        for step in 0..until {
            line.clear();
            if reader.read_until(b'\n', &mut line)? == 0 || !line.ends_with(b"\n") {
                return Err(ends(format!("it ends before the row of step {step}")));
            }
            csv.buffer.extend_from_slice(&line);
            if csv.buffer.len() >= BUFFER {
                csv.write_out()?;
            }
        }
        // The rows were written in step order from step 0: the last one copied names its step.
        let last = format!(",{}\n", until.saturating_sub(1));
        if until > 0 && !line.ends_with(last.as_bytes()) {
            return Err(ends(format!(
                "line {} is not the row of step {}",
                until + 1,
                until - 1
            )));
        }
        csv.write_out()?;
        Ok(csv)
    }

    /// Writes the buffer out; if that fails, cuts the file back to its whole rows.
    fn write_out(&mut self) -> io::Result<()> {
        if let Err(e) = self.file.write_all(&self.buffer) {
            let _ = self.file.set_len(self.whole);
            return Err(e);
        }
        self.whole += self.buffer.len() as u64;
        self.buffer.clear();
        Ok(())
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
            self.buffer.extend_from_slice(self.line.as_bytes());
        }
        if self.buffer.len() >= BUFFER {
            self.write_out()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.write_out()
    }

    fn finish(mut self: Box<Self>) -> io::Result<()> {
        self.write_out()
    }
}
