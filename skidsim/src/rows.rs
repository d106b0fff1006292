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
    /// Puts every row written so far into the file, as far as its format can before its end
    /// (a checkpoint waits for it: [`RowFiles::flush`]).
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
    /// Completes the file after the last row.
    fn finish(self: Box<Self>) -> io::Result<()>;
}

/// What a writer thread is sent: rows, or a request to flush what it was sent before and say
/// how that went.
enum ToWriter {
    Rows(Arc<Vec<Row>>),
    Flush(SyncSender<io::Result<()>>),
}

/// A file's thread and the channel to it.
struct Writer {
    /// The file's path, for errors.
    name: String,
    tx: Option<SyncSender<ToWriter>>,
    thread: Option<JoinHandle<io::Result<()>>>,
}

impl Writer {
    fn spawn(name: String, mut file: Box<dyn RowFile>) -> io::Result<Writer> {
        let (tx, rx) = sync_channel::<ToWriter>(IN_FLIGHT);
        let thread_name = std::path::Path::new(&name)
            .file_name()
            .map_or_else(|| name.clone(), |n| n.to_string_lossy().into_owned());
        let thread = std::thread::Builder::new()
            .name(thread_name)
            .spawn(move || {
                for message in rx {
                    match message {
                        ToWriter::Rows(batch) => file.write(&batch)?,
                        ToWriter::Flush(done) => {
                            let flushed = file.flush();
                            let failed = flushed
                                .as_ref()
                                .err()
                                .map(|e| io::Error::new(e.kind(), e.to_string()));
                            let _ = done.send(flushed);
                            if let Some(e) = failed {
                                return Err(e);
                            }
                        }
                    }
                }
                file.finish()
            })?;
        Ok(Writer {
            name,
            tx: Some(tx),
            thread: Some(thread),
        })
    }

    /// Sends a message; a writer that stopped gives its error.
    fn send(&mut self, message: ToWriter) -> io::Result<()> {
        let sent = self.tx.as_ref().is_some_and(|tx| tx.send(message).is_ok());
        if sent {
            return Ok(());
        }
        Err(self.join().err().unwrap_or_else(|| {
            io::Error::other(format!("cannot write {}: its writer stopped", self.name))
        }))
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
        result.map_err(|e| io::Error::new(e.kind(), format!("cannot write {}: {e}", self.name)))
    }
}

/// The files a run's rows go to.
pub struct RowFiles {
    batch: Vec<Row>,
    writers: Vec<Writer>,
}

impl RowFiles {
    /// Starts a writer thread for each file, given with its path.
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
        for writer in &mut self.writers {
            writer.send(ToWriter::Rows(batch.clone()))?;
        }
        Ok(())
    }

    /// Writes every row pushed so far to the files (not necessarily to the disk: a crash of this
    /// process loses none of them, a crash of the machine may), so that a checkpoint saved
    /// after it finds its rows there.
    pub fn flush(&mut self) -> io::Result<()> {
        if !self.batch.is_empty() {
            self.send()?;
        }
        for writer in &mut self.writers {
            let (done, flushed) = sync_channel(1);
            writer.send(ToWriter::Flush(done))?;
            match flushed.recv() {
                Ok(result) => result.map_err(|e| {
                    io::Error::new(e.kind(), format!("cannot write {}: {e}", writer.name))
                })?,
                Err(_) => {
                    return Err(writer
                        .join()
                        .err()
                        .unwrap_or_else(|| io::Error::other("stopped")))
                }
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
