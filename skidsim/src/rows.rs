//! The sample files of a run (samples.csv, samples.parquet, run.mcap), each written on a thread
//! of its own: formatting or encoding a row costs about what computing its step does
//! (docs/speed.md), so on two cores the writing overlaps the run instead of adding to it. Rows
//! travel in batches, shared by every file, through bounded channels, so memory stays bounded.

use std::io;
use std::sync::mpsc::{sync_channel, SyncSender};
use std::sync::Arc;
use std::thread::JoinHandle;

use skidsim_model::sample::Sample;

/// A step and its values, in [`Sample::COLUMNS`] order.
pub type Row = (u64, [f64; Sample::COLUMNS.len()]);

/// Rows per batch; batches in flight at most, per file.
const BATCH: usize = 1024;
const IN_FLIGHT: usize = 8;

/// One file of rows, written by the thread [`RowFiles`] gives it.
pub trait RowFile: Send + 'static {
    /// Writes rows that follow those written before.
    fn write(&mut self, rows: &[Row]) -> io::Result<()>;
    /// Completes the file after the last row.
    fn finish(self: Box<Self>) -> io::Result<()>;
}

/// A file's thread and the channel to it.
struct Writer {
    name: String,
    tx: Option<SyncSender<Arc<Vec<Row>>>>,
    thread: Option<JoinHandle<io::Result<()>>>,
}

impl Writer {
    fn spawn(name: String, mut file: Box<dyn RowFile>) -> io::Result<Writer> {
        let (tx, rx) = sync_channel::<Arc<Vec<Row>>>(IN_FLIGHT);
        let thread = std::thread::Builder::new()
            .name(name.clone())
            .spawn(move || {
                for batch in rx {
                    file.write(&batch)?;
                }
                file.finish()
            })?;
        Ok(Writer {
            name,
            tx: Some(tx),
            thread: Some(thread),
        })
    }

    /// Waits for the thread; its result is the file's, its error names the file.
    fn join(&mut self) -> io::Result<()> {
        self.tx = None;
        let result = match self.thread.take() {
            Some(thread) => thread
                .join()
                .unwrap_or_else(|_| Err(io::Error::other("its writer panicked"))),
            None => Ok(()),
        };
        result.map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", self.name)))
    }
}

/// The files a run's rows go to.
pub struct RowFiles {
    batch: Vec<Row>,
    writers: Vec<Writer>,
}

impl RowFiles {
    /// Starts a writer thread for each file, named by its file name.
    pub fn start(files: Vec<(String, Box<dyn RowFile>)>) -> io::Result<RowFiles> {
        let writers = files
            .into_iter()
            .map(|(name, file)| Writer::spawn(name, file))
            .collect::<io::Result<_>>()?;
        Ok(RowFiles {
            batch: Vec::with_capacity(BATCH),
            writers,
        })
    }

    pub fn push(&mut self, step: u64, values: &[f64; Sample::COLUMNS.len()]) -> io::Result<()> {
        if self.writers.is_empty() {
            return Ok(());
        }
        self.batch.push((step, *values));
        if self.batch.len() < BATCH {
            return Ok(());
        }
        self.send()
    }

    fn send(&mut self) -> io::Result<()> {
        let batch = Arc::new(std::mem::replace(
            &mut self.batch,
            Vec::with_capacity(BATCH),
        ));
        for i in 0..self.writers.len() {
            let sent = self.writers[i]
                .tx
                .as_ref()
                .is_some_and(|tx| tx.send(batch.clone()).is_ok());
            if !sent {
                // The writer stopped: its error says why.
                return Err(self.writers[i].join().err().unwrap_or_else(|| {
                    io::Error::other(format!("the {} writer stopped", self.writers[i].name))
                }));
            }
        }
        Ok(())
    }

    /// Sends the last rows and waits for every writer; the first error is the result.
    pub fn close(&mut self) -> io::Result<()> {
        let sent = match self.batch.is_empty() {
            true => Ok(()),
            false => self.send(),
        };
        let mut result = sent;
        for writer in &mut self.writers {
            let joined = writer.join();
            if result.is_ok() {
                result = joined;
            }
        }
        result
    }
}
