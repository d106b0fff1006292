//! samples.csv, formatted and written on a thread of its own: printing a row's floats costs more
//! than computing its step (docs/speed.md), so on two cores the writing overlaps the run instead
//! of adding to it. Rows travel in batches through a bounded channel, so memory stays bounded.
//!
//! The file holds whole rows only: a write that fails (a full disk) is cut back to the last
//! whole row, so what was recorded before it stays readable and resumable.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{self, Write};
use std::path::Path;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::thread::JoinHandle;

use skidsim_model::sample::Sample;

type Row = (u64, [f64; Sample::COLUMNS.len()]);

/// Rows per message; batches in flight at most.
const BATCH: usize = 1024;
const IN_FLIGHT: usize = 8;
/// Bytes of formatted rows gathered before a write.
const BUFFER: usize = 1 << 16;

/// What the writer thread is sent: rows, or a request to write out every row sent before it
/// and say how that went.
enum ToWriter {
    Rows(Vec<Row>),
    Flush(SyncSender<io::Result<()>>),
}

/// The file and the formatted rows not yet written to it.
struct RowFile {
    file: File,
    buffer: Vec<u8>,
    /// Bytes of whole rows in the file.
    whole: u64,
}

impl RowFile {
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

    /// Formats and writes the rows of `rx` until it closes.
    fn write_rows(mut self, rx: Receiver<ToWriter>) -> io::Result<()> {
        let mut line = String::with_capacity(1024);
        for message in rx {
            match message {
                ToWriter::Rows(batch) => {
                    for (step, values) in batch {
                        line.clear();
                        // `{}` of f64 is the shortest text that parses back to the same bits.
                        for v in values {
                            let _ = write!(line, "{v},");
                        }
                        let _ = writeln!(line, "{step}");
                        self.buffer.extend_from_slice(line.as_bytes());
                    }
                    if self.buffer.len() >= BUFFER {
                        self.write_out()?;
                    }
                }
                ToWriter::Flush(done) => {
                    let written = self.write_out();
                    let failed = written
                        .as_ref()
                        .err()
                        .map(|e| io::Error::new(e.kind(), e.to_string()));
                    let _ = done.send(written);
                    if let Some(e) = failed {
                        return Err(e);
                    }
                }
            }
        }
        self.write_out()
    }
}

/// The header row of samples.csv: [`Sample::COLUMNS`], then `step` (read back by
/// [`crate::samples`]).
pub fn header() -> String {
    format!("{},step", Sample::COLUMNS.join(","))
}

pub struct CsvWriter {
    batch: Vec<Row>,
    tx: Option<SyncSender<ToWriter>>,
    thread: Option<JoinHandle<io::Result<()>>>,
}

impl CsvWriter {
    /// Creates the file with its header row: [`Sample::COLUMNS`], then `step`.
    pub fn create(path: &Path) -> io::Result<CsvWriter> {
        let mut out = RowFile {
            file: File::create(path)?,
            buffer: Vec::with_capacity(BUFFER + 4096),
            whole: 0,
        };
        writeln!(out.buffer, "{}", header())?;
        out.write_out()?;
        let (tx, rx) = sync_channel::<ToWriter>(IN_FLIGHT);
        let thread = std::thread::Builder::new()
            .name("samples.csv".into())
            .spawn(move || out.write_rows(rx))?;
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
        self.send(ToWriter::Rows(batch))
    }

    /// Writes every row pushed so far to the file (not necessarily to the disk: a crash of this
    /// process loses none of them, a crash of the machine may), so that a checkpoint saved
    /// after it finds its rows in the file.
    pub fn flush(&mut self) -> io::Result<()> {
        let batch = std::mem::replace(&mut self.batch, Vec::with_capacity(BATCH));
        self.send(ToWriter::Rows(batch))?;
        let (done, written) = sync_channel(1);
        self.send(ToWriter::Flush(done))?;
        match written.recv() {
            Ok(result) => result,
            Err(_) => Err(self.stopped()),
        }
    }

    fn send(&mut self, message: ToWriter) -> io::Result<()> {
        match self.tx.as_ref().map(|tx| tx.send(message)) {
            Some(Ok(())) => Ok(()),
            _ => Err(self.stopped()),
        }
    }

    /// The writer stopped: its error says why.
    fn stopped(&mut self) -> io::Error {
        self.close()
            .err()
            .unwrap_or_else(|| io::Error::other("the samples.csv writer stopped"))
    }

    /// Sends the last rows and waits for the writer; its result is the file's.
    pub fn close(&mut self) -> io::Result<()> {
        if let Some(tx) = self.tx.take() {
            // A failed send means the writer has stopped; joining it gives the reason.
            let _ = tx.send(ToWriter::Rows(std::mem::take(&mut self.batch)));
        }
        match self.thread.take() {
            Some(thread) => thread
                .join()
                .unwrap_or_else(|_| Err(io::Error::other("the samples.csv writer panicked"))),
            None => Ok(()),
        }
    }
}
