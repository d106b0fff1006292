//! samples.parquet: the rows of samples.csv as typed, compressed columns of the same names
//! ([`Sample::COLUMNS`] as doubles, `faults` as an unsigned 32-bit integer, then `step` as a
//! 64-bit integer), written a row group at a time, and read back by forks, resumes and
//! `skidsim diff` (docs/formats.md).
//!
//! The values are stored as their bits (PLAIN/BYTE_STREAM_SPLIT doubles), so a reader gets the
//! very values the digest was computed over.

use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context};
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::column::reader::{ColumnReader, ColumnReaderImpl};
use parquet::column::writer::{ColumnCloseResult, ColumnWriter};
use parquet::data_type::DataType;
use parquet::file::metadata::ColumnChunkMetaData;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::file::serialized_reader::ReadOptionsBuilder;
use parquet::file::statistics::Statistics;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::{ColumnPath, Type};
use skidsim_model::sample::Sample;

use crate::rows::{Row, RowFile};
use crate::samples::Values;

const N: usize = Sample::COLUMNS.len();
const FAULTS: usize = crate::columns::column("faults");
/// Rows per row group: a few MB of columns in memory, and a unit a reader can skip.
const ROW_GROUP: usize = 16 * 1024;

/// The file's schema: [`Sample::COLUMNS`] then `step`, every column required.
fn schema() -> String {
    let columns: String = Sample::COLUMNS
        .iter()
        .enumerate()
        .map(|(i, name)| match i {
            FAULTS => format!("REQUIRED INT32 {name} (INTEGER(32,false));"),
            _ => format!("REQUIRED DOUBLE {name};"),
        })
        .collect();
    format!("message samples {{ {columns} REQUIRED INT64 step; }}")
}

fn to_io(e: parquet::errors::ParquetError) -> io::Error {
    io::Error::other(e)
}

pub struct ParquetFile {
    writer: SerializedFileWriter<File>,
    /// The rows of the row group being filled, a column each.
    columns: Vec<Vec<f64>>,
    steps: Vec<i64>,
}

impl ParquetFile {
    pub fn create(path: &Path) -> io::Result<ParquetFile> {
        let schema =
            Arc::new(parquet::schema::parser::parse_message_type(&schema()).map_err(to_io)?);
        // zstd at its fastest level, over the doubles split into byte streams (the exponent
        // bytes of a slowly changing signal compress well, the mantissas hardly); no
        // dictionaries: almost every value of a signal is new.
        let mut properties = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::try_new(1).map_err(to_io)?))
            .set_dictionary_enabled(false)
            .set_statistics_enabled(EnabledStatistics::Chunk)
            .set_max_row_group_row_count(Some(ROW_GROUP))
            .set_created_by(format!("skidsim {}", env!("CARGO_PKG_VERSION")));
        for (_, name) in Sample::COLUMNS
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != FAULTS)
        {
            properties = properties
                .set_column_encoding(ColumnPath::from(*name), Encoding::BYTE_STREAM_SPLIT);
        }
        let writer =
            SerializedFileWriter::new(File::create(path)?, schema, Arc::new(properties.build()))
                .map_err(to_io)?;
        Ok(ParquetFile {
            writer,
            columns: (0..N).map(|_| Vec::with_capacity(ROW_GROUP)).collect(),
            steps: Vec::with_capacity(ROW_GROUP),
        })
    }

    /// The file of a fork: the rows of the steps before `until` from the base's samples.parquet
    /// `base`, its whole row groups copied as they are (their encoded pages, not decoded and
    /// encoded again) and the rows of the group it ends in decoded into the group being filled,
    /// so that the file is laid out as the case's run from step 0 lays it out.
    pub fn continuing(path: &Path, base: &Path, until: u64) -> anyhow::Result<ParquetFile> {
        let mut file = ParquetFile::create(path)?;
        let source = File::open(base).with_context(|| format!("cannot read {}", base.display()))?;
        // The page index and the pages' encoding statistics as they are, for the copied chunks'
        // metadata to be what the writer gave them.
        let options = ReadOptionsBuilder::new()
            .with_page_index()
            .with_encoding_stats_as_mask(false)
            .build();
        let reader = SerializedFileReader::new_with_options(source.try_clone()?, options)
            .with_context(|| format!("cannot read {}", base.display()))?;
        check_schema(base, &reader)?;
        let metadata = reader.metadata();
        let whole = (until / ROW_GROUP as u64) as usize;
        for g in 0..whole {
            let group = metadata.row_group(g);
            let first = (g * ROW_GROUP) as i64;
            let steps = match group.column(N).statistics() {
                Some(Statistics::Int64(s)) => s.min_opt().zip(s.max_opt()),
                _ => None,
            };
            if group.num_rows() != ROW_GROUP as i64
                || steps != Some((&first, &(first + ROW_GROUP as i64 - 1)))
            {
                bail!(
                    "{}: row group {g} is not the rows of steps {first} to {}",
                    base.display(),
                    first + ROW_GROUP as i64 - 1
                );
            }
            let mut out = file.writer.next_row_group()?;
            for (i, column) in group.columns().iter().enumerate() {
                let index = metadata.page_index();
                out.append_column(
                    &source,
                    ColumnCloseResult {
                        bytes_written: column.compressed_size() as u64,
                        rows_written: group.num_rows() as u64,
                        metadata: as_written(column)?,
                        bloom_filter: None,
                        column_index: index.and_then(|p| p.column_index(g, i)).cloned(),
                        offset_index: index.and_then(|p| p.offset_index(g, i)).cloned(),
                    },
                )?;
            }
            out.close()?;
        }
        let mut rows = ParquetRows::with_reader(base, reader, whole);
        let mut values = [0.0; N];
        for step in (whole * ROW_GROUP) as u64..until {
            match rows.next_row(&mut values)? {
                Some(s) if s == step => {}
                found => bail!(
                    "{} row {}: {} where the row of step {step} was expected",
                    base.display(),
                    rows.rows(),
                    found.map_or("the end".to_string(), |s| format!("the row of step {s}"))
                ),
            }
            for (column, v) in file.columns.iter_mut().zip(&values) {
                column.push(*v);
            }
            file.steps.push(step as i64);
        }
        Ok(file)
    }

    fn write_row_group(&mut self) -> parquet::errors::Result<()> {
        let mut group = self.writer.next_row_group()?;
        let mut i = 0;
        while let Some(mut column) = group.next_column()? {
            match column.untyped() {
                ColumnWriter::DoubleColumnWriter(w) => {
                    w.write_batch(&self.columns[i], None, None)?;
                }
                // The faults are flags below 2^14, stored as f64 in a sample.
                ColumnWriter::Int32ColumnWriter(w) => {
                    let flags: Vec<i32> =
                        self.columns[i].iter().map(|&v| v as u32 as i32).collect();
                    w.write_batch(&flags, None, None)?;
                }
                ColumnWriter::Int64ColumnWriter(w) => {
                    w.write_batch(&self.steps, None, None)?;
                }
                _ => unreachable!("the schema has doubles and integers only"),
            }
            column.close()?;
            i += 1;
        }
        group.close()?;
        self.columns.iter_mut().for_each(Vec::clear);
        self.steps.clear();
        Ok(())
    }
}

impl RowFile for ParquetFile {
    fn write(&mut self, rows: &[Row]) -> io::Result<()> {
        for (step, values) in rows {
            for (column, v) in self.columns.iter_mut().zip(values) {
                column.push(*v);
            }
            self.steps.push(*step as i64);
            if self.steps.len() == ROW_GROUP {
                self.write_row_group().map_err(to_io)?;
            }
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> io::Result<()> {
        if !self.steps.is_empty() {
            self.write_row_group().map_err(to_io)?;
        }
        self.writer.close().map_err(to_io)?;
        Ok(())
    }
}

/// A samples.parquet read a row group at a time.
pub struct ParquetRows {
    path: PathBuf,
    reader: SerializedFileReader<File>,
    /// The next row group to load.
    next_group: usize,
    /// The loaded row group, a column each, and the row of it to hand out next.
    columns: Vec<Vec<f64>>,
    steps: Vec<i64>,
    at: usize,
    /// Rows handed out.
    rows: u64,
}

impl ParquetRows {
    /// Opens the file and checks its columns against those [`ParquetFile`] writes.
    pub fn open(path: &Path) -> anyhow::Result<ParquetRows> {
        let file = File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
        let reader = SerializedFileReader::new(file).with_context(|| {
            format!(
                "{} is not a Parquet file, or an incomplete one (its run was killed while \
                 recording?)",
                path.display()
            )
        })?;
        check_schema(path, &reader)?;
        Ok(ParquetRows::with_reader(path, reader, 0))
    }

    /// The rows of `reader`'s file (its schema checked) from its row group `group` on.
    fn with_reader(path: &Path, reader: SerializedFileReader<File>, group: usize) -> ParquetRows {
        ParquetRows {
            path: path.to_path_buf(),
            reader,
            next_group: group,
            columns: vec![Vec::new(); N],
            steps: Vec::new(),
            at: 0,
            rows: (group * ROW_GROUP) as u64,
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Rows handed out so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// The next row, if any.
    pub fn next_row(&mut self, values: &mut Values) -> anyhow::Result<Option<u64>> {
        while self.at == self.steps.len() {
            if self.next_group == self.reader.num_row_groups() {
                return Ok(None);
            }
            self.load_group()
                .with_context(|| format!("cannot read {}", self.path.display()))?;
        }
        for (v, column) in values.iter_mut().zip(&self.columns) {
            *v = column[self.at];
        }
        let step = self.steps[self.at];
        self.at += 1;
        self.rows += 1;
        u64::try_from(step).map(Some).map_err(|_| {
            anyhow::anyhow!(
                "{} row {}: step {step} is negative",
                self.path.display(),
                self.rows
            )
        })
    }

    fn load_group(&mut self) -> parquet::errors::Result<()> {
        let group = self.reader.get_row_group(self.next_group)?;
        let rows = group.metadata().num_rows().max(0) as usize;
        self.next_group += 1;
        self.at = 0;
        self.steps.clear();
        for i in 0..=N {
            let read = match group.get_column_reader(i)? {
                ColumnReader::DoubleColumnReader(r) => {
                    self.columns[i].clear();
                    read_column(r, rows, &mut self.columns[i])?
                }
                ColumnReader::Int32ColumnReader(r) => {
                    let mut flags = Vec::with_capacity(rows);
                    let read = read_column(r, rows, &mut flags)?;
                    self.columns[i] = flags.iter().map(|&f| f64::from(f as u32)).collect();
                    read
                }
                ColumnReader::Int64ColumnReader(r) => read_column(r, rows, &mut self.steps)?,
                _ => unreachable!("the schema was checked at open"),
            };
            if read != rows {
                return Err(parquet::errors::ParquetError::General(format!(
                    "row group {} has {read} values in column {} where it has {rows} rows",
                    self.next_group - 1,
                    i + 1
                )));
            }
        }
        Ok(())
    }
}

/// A column chunk's metadata as read back, with its statistics as the writer gives them: the
/// reader does not say whether the deprecated min and max fields were there, which the writer
/// fills in for a column of signed order.
fn as_written(column: &ColumnChunkMetaData) -> parquet::errors::Result<ColumnChunkMetaData> {
    let signed = column.column_descr().sort_order().is_signed();
    let statistics = match column.statistics().cloned() {
        Some(Statistics::Double(s)) => s.with_backwards_compatible_min_max(signed).into(),
        Some(Statistics::Int32(s)) => s.with_backwards_compatible_min_max(signed).into(),
        Some(Statistics::Int64(s)) => s.with_backwards_compatible_min_max(signed).into(),
        _ => return Ok(column.clone()),
    };
    column
        .clone()
        .into_builder()
        .set_statistics(statistics)
        .build()
}

/// Checks the columns of the file `path` that `reader` reads against those [`ParquetFile`]
/// writes.
fn check_schema(path: &Path, reader: &SerializedFileReader<File>) -> anyhow::Result<()> {
    let found: Vec<String> = reader
        .metadata()
        .file_metadata()
        .schema_descr()
        .columns()
        .iter()
        .map(|c| format!("{} {}", c.name(), c.physical_type()))
        .collect();
    let expected = parquet::schema::parser::parse_message_type(&schema())
        .map(|t| columns_of(&t))
        .context("the schema of samples.parquet")?;
    if found != expected {
        let why = match found.iter().zip(&expected).position(|(f, e)| f != e) {
            Some(i) => format!(
                "column {} is `{}` where `{}` was expected",
                i + 1,
                found[i],
                expected[i]
            ),
            None => format!(
                "{} columns where samples.parquet has {}",
                found.len(),
                expected.len()
            ),
        };
        bail!(
            "{}: not a samples.parquet of skidsim ({why})",
            path.display()
        );
    }
    Ok(())
}

/// Reads up to `rows` values of a column chunk into `out`; returns how many it read.
fn read_column<T: DataType>(
    mut reader: ColumnReaderImpl<T>,
    rows: usize,
    out: &mut Vec<T::T>,
) -> parquet::errors::Result<usize> {
    let mut read = 0;
    while read < rows {
        let (n, _, _) = reader.read_records(rows - read, None, None, out)?;
        if n == 0 {
            break;
        }
        read += n;
    }
    Ok(read)
}

fn columns_of(schema: &Type) -> Vec<String> {
    schema
        .get_fields()
        .iter()
        .map(|f| format!("{} {}", f.name(), f.get_physical_type()))
        .collect()
}
