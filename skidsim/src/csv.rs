//! samples.csv, formatted and written on a thread of its own: printing a row's floats costs more
//! than computing its step (docs/speed.md), so on two cores the writing overlaps the run instead
//! of adding to it. Rows travel in batches through a bounded channel, so memory stays bounded.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;
use std::sync::mpsc::{sync_channel, SyncSender};
use std::thread::JoinHandle;

use skidsim_model::sample::Sample;

type Row = (u64, [f64; Sample::COLUMNS.len()]);

/// Rows per message; batches in flight at most.
const BATCH: usize = 1024;
const IN_FLIGHT: usize = 8;

/// The header row of samples.csv: [`Sample::COLUMNS`], then `step` (read back by
/// [`crate::samples`]).
pub fn header() -> String {
    format!("{},step", Sample::COLUMNS.join(","))
}

pub struct CsvWriter {
    batch: Vec<Row>,
    tx: Option<SyncSender<Vec<Row>>>,
    thread: Option<JoinHandle<io::Result<()>>>,
}

impl CsvWriter {
    /// Creates the file with its header row: [`Sample::COLUMNS`], then `step`.
    pub fn create(path: &Path) -> io::Result<CsvWriter> {
        let mut out = BufWriter::with_capacity(1 << 16, File::create(path)?);
        writeln!(out, "{}", header())?;
        let (tx, rx) = sync_channel::<Vec<Row>>(IN_FLIGHT);
        let thread = std::thread::Builder::new()
            .name("samples.csv".into())
            .spawn(move || {
                let mut line = String::with_capacity(1024);
                for batch in rx {
                    for (step, values) in batch {
                        line.clear();
                        // `{}` of f64 is the shortest text that parses back to the same bits.
                        for v in values {
                            let _ = write!(line, "{v},");
                        }
                        let _ = writeln!(line, "{step}");
                        out.write_all(line.as_bytes())?;
                    }
                }
                out.flush()
            })?;
        Ok(CsvWriter {
            batch: Vec::with_capacity(BATCH),
            tx: Some(tx),
            thread: Some(thread),
        })
    }

    pub fn push(&mut self, step: u64, values: &[f64; Sample::COLUMNS.len()]) -> io::Result<()> {
        self.batch.push((step, *values));
        if self.batch.len() < BATCH {
            return Ok(());
        }
        let batch = std::mem::replace(&mut self.batch, Vec::with_capacity(BATCH));
        match self.tx.as_ref().map(|tx| tx.send(batch)) {
            Some(Ok(())) => Ok(()),
            // The writer stopped: its error says why.
            _ => Err(self
                .close()
                .err()
                .unwrap_or_else(|| io::Error::other("the samples.csv writer stopped"))),
        }
    }

    /// Sends the last rows and waits for the writer; its result is the file's.
    pub fn close(&mut self) -> io::Result<()> {
        if let Some(tx) = self.tx.take() {
            // A failed send means the writer has stopped; joining it gives the reason.
            let _ = tx.send(std::mem::take(&mut self.batch));
        }
        match self.thread.take() {
            Some(thread) => thread
                .join()
                .unwrap_or_else(|_| Err(io::Error::other("the samples.csv writer panicked"))),
            None => Ok(()),
        }
    }
}
