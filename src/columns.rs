//! Results tables as Parquet: the same columns as the CSV, with typed values.
//!
//! The CSV rows are the one serialisation of the typed rows (`Outcome` and the columns a study
//! adds); a column's type comes from the field that writes it ([`kinds_of`]: serde's own view
//! of the row types, so a new field brings its column and type with it), and each text cell is
//! read back into that type. Integers (`variant`, `unmet_steps`, `engine_starts`, and the
//! whole-number parameters `n_series` and `n_parallel`, f64 in the model) are Int64, booleans
//! Boolean, names Utf8, every other number Float64; an empty cell (a figure the row does not
//! have) is null. A Parquet file read back gives the CSV's text to the byte ([`read_records`]),
//! so that merging Parquet shards writes what one unsharded run writes.
//!
//! [`ParquetSink`] writes rows as they come, in row groups of at most `rows_per_group` rows: it
//! holds one row group at a time, however many rows the file gets.

use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::error::{Error, Result};
use arrow_array::builder::{BooleanBuilder, Float64Builder, Int64Builder, StringBuilder};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float64Type, Int64Type};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

/// Rows per row group of the files a study writes.
pub const ROW_GROUP_ROWS: usize = 65_536;

/// The f64 columns that hold whole numbers (validated so), written as Int64.
pub const WHOLE_NUMBER_COLUMNS: &[&str] = &["n_series", "n_parallel"];

/// A column's type, with the text form its CSV cell has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// An integer field: Int64, text as the integer.
    Int,
    /// A whole-number f64 field ([`WHOLE_NUMBER_COLUMNS`]): Int64, text as serde writes an f64
    /// ("96.0").
    WholeFloat,
    /// An f64 field: Float64, text as serde writes it (shortest round trip, "NaN", "inf").
    Float,
    /// A swept parameter's own column (not a field): Float64, text as Rust's `Display`.
    Axis,
    Bool,
    Str,
}

impl Kind {
    pub fn data_type(self) -> DataType {
        match self {
            Kind::Int | Kind::WholeFloat => DataType::Int64,
            Kind::Float | Kind::Axis => DataType::Float64,
            Kind::Bool => DataType::Boolean,
            Kind::Str => DataType::Utf8,
        }
    }
}

/// The kind of each field of serialisable rows, by field name. A field that serialises to null
/// (an `Option` that is `None` in the probe) is a Float; pass probes with `Some` to type others.
pub fn kinds_of(probes: &[&dyn erased::Probe]) -> HashMap<String, Kind> {
    let mut out = HashMap::new();
    for p in probes {
        if let Ok(serde_json::Value::Object(m)) = p.value() {
            for (k, v) in m {
                let kind = match v {
                    serde_json::Value::Bool(_) => Kind::Bool,
                    serde_json::Value::String(_) => Kind::Str,
                    serde_json::Value::Number(n) if !n.is_f64() => Kind::Int,
                    _ if WHOLE_NUMBER_COLUMNS.contains(&k.as_str()) => Kind::WholeFloat,
                    _ => Kind::Float,
                };
                out.insert(k, kind);
            }
        }
    }
    out
}

/// Serialisable probes behind one object-safe type.
pub mod erased {
    pub trait Probe {
        fn value(&self) -> serde_json::Result<serde_json::Value>;
    }
    impl<T: serde::Serialize> Probe for T {
        fn value(&self) -> serde_json::Result<serde_json::Value> {
            serde_json::to_value(self)
        }
    }
}

/// The kinds of a header's columns: each field's, and [`Kind::Axis`] for a column no field has.
pub fn kinds_for(header: &csv::StringRecord, fields: &HashMap<String, Kind>) -> Vec<Kind> {
    header
        .iter()
        .map(|h| fields.get(h).copied().unwrap_or(Kind::Axis))
        .collect()
}

fn schema(header: &csv::StringRecord, kinds: &[Kind]) -> Arc<Schema> {
    Arc::new(Schema::new(
        header
            .iter()
            .zip(kinds)
            .map(|(h, k)| Field::new(h, k.data_type(), true))
            .collect::<Vec<_>>(),
    ))
}

/// One record batch of text rows, each cell read as its column's kind.
fn batch<'a>(
    schema: &Arc<Schema>,
    kinds: &[Kind],
    rows: &[&'a csv::StringRecord],
) -> std::result::Result<RecordBatch, String> {
    let mut cols: Vec<ArrayRef> = Vec::with_capacity(kinds.len());
    for (c, kind) in kinds.iter().enumerate() {
        let name = schema.field(c).name();
        let cell = |r: &'a csv::StringRecord| r.get(c).unwrap_or("");
        let bad = |v: &str| format!("column {name}: {v:?} is not a {kind:?} value");
        let arr: ArrayRef = match kind {
            Kind::Int | Kind::WholeFloat => {
                let mut b = Int64Builder::with_capacity(rows.len());
                for r in rows {
                    let v = cell(r);
                    if v.is_empty() {
                        b.append_null();
                    } else if *kind == Kind::Int {
                        b.append_value(v.parse::<i64>().map_err(|_| bad(v))?);
                    } else {
                        let x: f64 = v.parse().map_err(|_| bad(v))?;
                        if !(x.is_finite() && x.fract() == 0.0 && x.abs() < 9.0e15) {
                            return Err(bad(v));
                        }
                        b.append_value(x as i64);
                    }
                }
                Arc::new(b.finish())
            }
            Kind::Float | Kind::Axis => {
                let mut b = Float64Builder::with_capacity(rows.len());
                for r in rows {
                    let v = cell(r);
                    if v.is_empty() {
                        b.append_null();
                    } else {
                        b.append_value(v.parse::<f64>().map_err(|_| bad(v))?);
                    }
                }
                Arc::new(b.finish())
            }
            Kind::Bool => {
                let mut b = BooleanBuilder::with_capacity(rows.len());
                for r in rows {
                    match cell(r) {
                        "" => b.append_null(),
                        "true" => b.append_value(true),
                        "false" => b.append_value(false),
                        v => return Err(bad(v)),
                    }
                }
                Arc::new(b.finish())
            }
            Kind::Str => {
                let mut b = StringBuilder::with_capacity(rows.len(), 16 * rows.len());
                for r in rows {
                    b.append_value(cell(r));
                }
                Arc::new(b.finish())
            }
        };
        cols.push(arr);
    }
    RecordBatch::try_new(schema.clone(), cols).map_err(|e| e.to_string())
}

/// A Parquet file written as rows come, in row groups, then renamed into place on
/// [`ParquetSink::finish`] (dropped unfinished, it leaves nothing behind).
pub struct ParquetSink {
    path: PathBuf,
    tmp: tempfile::TempPath,
    writer: ArrowWriter<BufWriter<File>>,
    schema: Arc<Schema>,
    kinds: Vec<Kind>,
    rows: usize,
}

impl ParquetSink {
    /// A sink for rows with these columns and kinds ([`kinds_for`]), writing row groups of at
    /// most `rows_per_group` rows.
    pub fn create(
        path: &Path,
        header: &csv::StringRecord,
        kinds: &[Kind],
        rows_per_group: usize,
    ) -> Result<ParquetSink> {
        let out_err = |e: String| Error::output(path, e);
        if kinds.len() != header.len() {
            return Err(out_err(format!(
                "{} column kinds for {} columns",
                kinds.len(),
                header.len()
            )));
        }
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let tmp = tempfile::Builder::new()
            .prefix(crate::report::TMP_PREFIX)
            .tempfile_in(dir)
            .map_err(|e| out_err(e.to_string()))?;
        let (file, tmp) = tmp.into_parts();
        let schema = schema(header, kinds);
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_max_row_group_row_count(Some(rows_per_group.max(1)))
            .build();
        let writer = ArrowWriter::try_new(BufWriter::new(file), schema.clone(), Some(props))
            .map_err(|e| out_err(e.to_string()))?;
        Ok(ParquetSink {
            path: path.to_path_buf(),
            tmp,
            writer,
            schema,
            kinds: kinds.to_vec(),
            rows: 0,
        })
    }

    /// Appends rows (the CSV's fields); a full row group goes to the file.
    pub fn push<'a>(
        &mut self,
        rows: impl IntoIterator<Item = &'a csv::StringRecord>,
    ) -> Result<()> {
        let rows: Vec<&csv::StringRecord> = rows.into_iter().collect();
        if rows.is_empty() {
            return Ok(());
        }
        let b =
            batch(&self.schema, &self.kinds, &rows).map_err(|e| Error::output(&self.path, e))?;
        self.writer
            .write(&b)
            .map_err(|e| Error::output(&self.path, e.to_string()))?;
        self.rows += rows.len();
        Ok(())
    }

    /// Rows pushed so far.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Rows held in memory for the row group being filled (below `rows_per_group`), and their
    /// encoded bytes: what the sink holds, however many rows went to the file before.
    pub fn buffered(&self) -> (usize, usize) {
        (
            self.writer.in_progress_rows(),
            self.writer.in_progress_size(),
        )
    }

    /// Writes the last row group and the footer, and renames the file into place; returns the
    /// number of row groups.
    pub fn finish(self) -> Result<usize> {
        let err = |e: String| Error::output(&self.path, e);
        let meta = self.writer.close().map_err(|e| err(e.to_string()))?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&self.tmp, std::fs::Permissions::from_mode(0o644))
                .map_err(|e| err(e.to_string()))?;
        }
        self.tmp
            .persist(&self.path)
            .map_err(|e| err(e.error.to_string()))?;
        Ok(meta.num_row_groups())
    }
}

/// Rows per chunk handed to the Parquet writer ([`write`], and a study's results as they are
/// recorded): a file's bytes follow from its rows and this chunking.
pub const WRITE_CHUNK_ROWS: usize = 8192;

/// Writes rows as a Parquet file (atomically), `ROW_GROUP_ROWS` to a row group.
pub fn write<'a>(
    path: &Path,
    header: &csv::StringRecord,
    kinds: &[Kind],
    rows: impl IntoIterator<Item = &'a csv::StringRecord>,
) -> Result<()> {
    let mut sink = ParquetSink::create(path, header, kinds, ROW_GROUP_ROWS)?;
    let mut chunk: Vec<&csv::StringRecord> = Vec::with_capacity(WRITE_CHUNK_ROWS);
    for r in rows {
        chunk.push(r);
        if chunk.len() == WRITE_CHUNK_ROWS {
            sink.push(chunk.drain(..))?;
        }
    }
    sink.push(chunk)?;
    sink.finish()?;
    Ok(())
}

/// Text rows as one Arrow record batch, each cell read as its column's kind (what a Parquet file
/// of the rows holds).
pub fn record_batch<'a>(
    header: &csv::StringRecord,
    kinds: &[Kind],
    rows: impl IntoIterator<Item = &'a csv::StringRecord>,
) -> Result<RecordBatch> {
    if kinds.len() != header.len() {
        return Err(Error::Usage(format!(
            "{} column kinds for {} columns",
            kinds.len(),
            header.len()
        )));
    }
    let rows: Vec<&csv::StringRecord> = rows.into_iter().collect();
    batch(&schema(header, kinds), kinds, &rows).map_err(Error::Usage)
}

/// The text of one typed cell as the CSV has it.
fn text(arr: &dyn Array, kind: Kind, i: usize) -> String {
    if arr.is_null(i) {
        return String::new();
    }
    match kind {
        Kind::Int => arr.as_primitive::<Int64Type>().value(i).to_string(),
        Kind::WholeFloat => {
            let x = arr.as_primitive::<Int64Type>().value(i) as f64;
            ryu::Buffer::new().format(x).to_string()
        }
        Kind::Float => ryu::Buffer::new()
            .format(arr.as_primitive::<Float64Type>().value(i))
            .to_string(),
        Kind::Axis => format!("{}", arr.as_primitive::<Float64Type>().value(i)),
        Kind::Bool => arr.as_boolean().value(i).to_string(),
        Kind::Str => arr.as_string::<i32>().value(i).to_string(),
    }
}

/// A Parquet results file read back as the CSV's header and rows (the same text to the byte),
/// with the number of row groups. `fields` types the columns as for writing; a column whose
/// Parquet type is not its kind's is refused.
pub fn read_records(
    path: &Path,
    fields: &HashMap<String, Kind>,
) -> Result<(csv::StringRecord, Vec<csv::StringRecord>, usize)> {
    let bad = |e: String| Error::input(path, format!("not a results table: {e}"));
    let file = File::open(path).map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| bad(e.to_string()))?;
    let groups = builder.metadata().num_row_groups();
    let schema = builder.schema().clone();
    let header: csv::StringRecord = schema.fields().iter().map(|f| f.name().as_str()).collect();
    let kinds = kinds_for(&header, fields);
    for (f, k) in schema.fields().iter().zip(&kinds) {
        if f.data_type() != &k.data_type() {
            return Err(bad(format!(
                "column {} is {}, where {} was expected",
                f.name(),
                f.data_type(),
                k.data_type()
            )));
        }
    }
    let reader = builder.build().map_err(|e| bad(e.to_string()))?;
    let mut rows = Vec::new();
    for b in reader {
        let b = b.map_err(|e| bad(e.to_string()))?;
        for i in 0..b.num_rows() {
            let rec: csv::StringRecord = (0..b.num_columns())
                .map(|c| text(b.column(c).as_ref(), kinds[c], i))
                .collect();
            rows.push(rec);
        }
    }
    Ok((header, rows, groups))
}

/// What a run writes its tables as (`--format`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Format {
    /// results.csv (and pareto.csv).
    #[default]
    Csv,
    /// results.parquet (and pareto.parquet).
    Parquet,
    /// Both.
    Both,
}

impl Format {
    pub fn csv(self) -> bool {
        self != Format::Parquet
    }

    pub fn parquet(self) -> bool {
        self != Format::Csv
    }

    /// The format whose tables these are ("results.csv", "results.parquet" among them).
    pub fn of_files<'a>(names: impl IntoIterator<Item = &'a str>) -> Option<Format> {
        let (mut c, mut p) = (false, false);
        for n in names {
            c |= n == "results.csv";
            p |= n == "results.parquet";
        }
        match (c, p) {
            (true, false) => Some(Format::Csv),
            (false, true) => Some(Format::Parquet),
            (true, true) => Some(Format::Both),
            (false, false) => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Serialize;

    #[derive(Serialize, Default)]
    struct Row {
        variant: usize,
        name: String,
        n_series: f64,
        x: f64,
        flag: Option<bool>,
        count: u32,
    }

    #[test]
    fn kinds_come_from_the_fields() {
        let probe = Row {
            flag: Some(false),
            ..Row::default()
        };
        let k = kinds_of(&[&probe]);
        assert_eq!(k["variant"], Kind::Int);
        assert_eq!(k["name"], Kind::Str);
        assert_eq!(k["n_series"], Kind::WholeFloat);
        assert_eq!(k["x"], Kind::Float);
        assert_eq!(k["flag"], Kind::Bool);
        assert_eq!(k["count"], Kind::Int);
        let header = csv::StringRecord::from(vec!["variant", "ecms.s_price"]);
        assert_eq!(kinds_for(&header, &k), vec![Kind::Int, Kind::Axis]);
    }

    #[test]
    fn cells_round_trip_to_the_byte_and_bad_cells_are_refused() {
        let k = kinds_of(&[&Row {
            flag: Some(true),
            ..Row::default()
        }]);
        let header = csv::StringRecord::from(vec![
            "variant", "name", "n_series", "x", "flag", "count", "axis.key",
        ]);
        let kinds = kinds_for(&header, &k);
        let rows = vec![
            csv::StringRecord::from(vec!["0", "a,\"b\"", "96.0", "0.1", "", "3", "0.0000001"]),
            csv::StringRecord::from(vec!["7", "", "1.0", "NaN", "true", "0", "96"]),
            csv::StringRecord::from(vec!["9", "z", "2.0", "inf", "false", "4", "-inf"]),
            csv::StringRecord::from(vec!["12", "y", "3.0", "1e300", "true", "1", "2.5"]),
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.parquet");
        let mut sink = ParquetSink::create(&path, &header, &kinds, 2).unwrap();
        sink.push(&rows[..1]).unwrap();
        sink.push(&rows[1..]).unwrap();
        assert_eq!(sink.finish().unwrap(), 2);
        let (h, back, groups) = read_records(&path, &k).unwrap();
        assert_eq!((h, groups), (header.clone(), 2));
        assert_eq!(back, rows);

        let bad = [csv::StringRecord::from(vec![
            "0", "a", "96.5", "0.1", "", "3", "1",
        ])];
        let mut sink = ParquetSink::create(&path, &header, &kinds, 2).unwrap();
        let e = sink.push(&bad).unwrap_err().to_string();
        assert!(e.contains("n_series") && e.contains("96.5"), "{e}");
        // The column types are checked on reading.
        let other = kinds_of(&[&Row::default()]);
        let mut wrong = other.clone();
        wrong.insert("x".into(), Kind::Int);
        let e = read_records(&path, &wrong).unwrap_err().to_string();
        assert!(e.contains("column x"), "{e}");
    }
}
