//! Flat tables of results for spreadsheets, pandas, DuckDB and MDF4 tools: CSV, Parquet or
//! MDF4, one writer.
//!
//! A table has a fixed list of typed columns, given when it is created, and is written row by
//! row, so a campaign of millions of cycles streams through in constant memory (Parquet rows
//! are buffered [`BATCH_ROWS`] at a time into one record batch each).
//!
//! ```text
//!  CycleTable::columns / ::row ─┐
//!  PointTable::columns / ::row ─┼─► TableWriter::create(path, columns) ─► write_row … ─► finish
//!  your own Vec<Column>, rows  ─┘        .csv → CSV, .parquet → Parquet
//! ```
//!
//! # API
//! - [`TableWriter::create`]`(path, columns)` picks the format from the file name (`.csv`,
//!   `.parquet`, `.mf4`; [`TableFormat::from_path`]); [`TableWriter::create_as`] takes it
//!   explicitly, [`TableWriter::create_described`] with an MDF4 header comment.
//!   [`TableWriter::write_row`] takes one [`Value`] per column, in column order
//!   ([`Value::Null`] fits any column; an [`Value::Int`] fits a float column; any other
//!   mismatch is [`TableError::Type`] naming the column). [`TableWriter::finish`] closes the
//!   file and returns the row count; a writer dropped without it leaves an incomplete file.
//! - [`CycleTable`] flattens [`CycleResult`]s, [`PointTable`] flattens [`OperatingPoint`]s;
//!   both are built from the cylinder count and temperature channel names (from the config,
//!   [`CycleTable::new`], or from the data, [`PointTable::for_points`]).
//!   Another table (a friction map) builds its own `Vec<Column>` and rows of `Value`s.
//!
//! # Formats
//! - **CSV**: a header row of column names, comma-separated, quoted where needed (RFC 4180);
//!   a null is an empty field, a float is Rust's shortest text that reads back to the same
//!   `f64`, a bool is `true`/`false`.
//! - **Parquet**: one column per column, nullable, `INT64`, `DOUBLE`, `BYTE_ARRAY` (UTF-8) or
//!   `BOOLEAN`, uncompressed (the `parquet` crate built without codecs, to keep the build small);
//!   a null is a Parquet null.
//! - **MDF4** ([`super::mdf4`]): one channel group with the master `time_s` (from `t_end_ns`);
//!   floats as doubles (null: NaN), integers and booleans as 64-bit integers with an
//!   invalidation bit for a null; text columns are left out and named in the group comment.
//!
//! # Flattening
//! Nested fields join their path with `_`: cylinder `k`'s fields are `cyl{k}_imep_net_bar`,
//! `cyl{k}_pmax_bar`, …; the rolling statistics `stats_fmep_mean_bar`, …; temperatures
//! `temp_<name>_c`. A point's mean-and-interval quantity `q` gives `q_mean`, `q_std`, `q_ci95`
//! and `q_n` (`fmep_bar_mean`, `fmep_bar_ci95`, …; a temperature `temp_<name>_c_mean`, …).
//! Flags are their JSON names joined by `|` (empty when there are none). A field that is
//! `null` in the JSON result is null in the table.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{BooleanBuilder, Float64Builder, Int64Builder, StringBuilder};
use arrow_array::{ArrayRef, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use thiserror::Error;

use super::mdf4::{Mdf4Error, Mdf4Header, Mdf4Table, Mdf4Type, Mdf4Value};
use crate::core::spec::{ChannelKind, CoreSpec};
use crate::result::{CycleResult, CylinderResult, Flag, MeanCi, OperatingPoint, PointTrigger};

/// Rows buffered per Parquet record batch.
pub const BATCH_ROWS: usize = 65_536;

/// The type of a column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColumnType {
    Int,
    Float,
    Text,
    Bool,
}

/// A named, typed column.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Column {
    pub name: String,
    pub ty: ColumnType,
}

impl Column {
    pub fn new(name: impl Into<String>, ty: ColumnType) -> Column {
        Column {
            name: name.into(),
            ty,
        }
    }
}

/// One cell.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Null,
    Int(i64),
    Float(f64),
    Text(String),
    Bool(bool),
}

impl From<Option<f64>> for Value {
    fn from(v: Option<f64>) -> Value {
        v.map_or(Value::Null, Value::Float)
    }
}

impl From<Option<String>> for Value {
    fn from(v: Option<String>) -> Value {
        v.map_or(Value::Null, Value::Text)
    }
}

/// The file format of a table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TableFormat {
    Csv,
    Parquet,
    /// ASAM MDF4 (`.mf4`, [`super::mdf4`]): one channel group; text columns left out.
    Mdf4,
}

impl TableFormat {
    /// The format a file name asks for: `.csv`, `.parquet` or `.mf4` (any case).
    pub fn from_path(path: &Path) -> Result<TableFormat, TableError> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("csv") => Ok(TableFormat::Csv),
            Some("parquet") => Ok(TableFormat::Parquet),
            Some("mf4") => Ok(TableFormat::Mdf4),
            _ => Err(TableError::Format {
                path: path.to_owned(),
            }),
        }
    }
}

#[derive(Debug, Error)]
pub enum TableError {
    #[error("{path}: the file name must end in .csv, .parquet or .mf4")]
    Format { path: PathBuf },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Write { path: PathBuf, message: String },
    #[error("{path}: a row has {got} values for {expected} columns")]
    RowLength {
        path: PathBuf,
        got: usize,
        expected: usize,
    },
    #[error("{path}: column {column}: a {got} value in a {expected:?} column")]
    Type {
        path: PathBuf,
        column: String,
        expected: ColumnType,
        got: &'static str,
    },
    #[error("{path}: column {column} appears twice")]
    DuplicateColumn { path: PathBuf, column: String },
    #[error(transparent)]
    Mdf4(#[from] Mdf4Error),
}

/// One column's buffered values (Parquet).
enum Builder {
    Int(Int64Builder),
    Float(Float64Builder),
    Text(StringBuilder),
    Bool(BooleanBuilder),
}

impl Builder {
    fn new(ty: ColumnType) -> Builder {
        match ty {
            ColumnType::Int => Builder::Int(Int64Builder::new()),
            ColumnType::Float => Builder::Float(Float64Builder::new()),
            ColumnType::Text => Builder::Text(StringBuilder::new()),
            ColumnType::Bool => Builder::Bool(BooleanBuilder::new()),
        }
    }

    fn finish(&mut self) -> ArrayRef {
        match self {
            Builder::Int(b) => Arc::new(b.finish()),
            Builder::Float(b) => Arc::new(b.finish()),
            Builder::Text(b) => Arc::new(b.finish()),
            Builder::Bool(b) => Arc::new(b.finish()),
        }
    }
}

enum Sink {
    Csv(csv::Writer<BufWriter<File>>),
    Parquet {
        writer: ArrowWriter<File>,
        schema: Arc<Schema>,
        builders: Vec<Builder>,
        buffered: usize,
    },
    /// Boxed: the crate's writer is large beside the others.
    Mdf4(Box<Mdf4Table>),
}

/// Writes one table, row by row, as CSV or Parquet.
pub struct TableWriter {
    path: PathBuf,
    columns: Vec<Column>,
    sink: Sink,
    rows: u64,
    /// The CSV fields of a row, reused.
    fields: Vec<String>,
}

impl TableWriter {
    /// Creates `path` (replacing it) with the format its name asks for.
    pub fn create(path: &Path, columns: Vec<Column>) -> Result<TableWriter, TableError> {
        TableWriter::create_as(path, TableFormat::from_path(path)?, columns)
    }

    /// Creates `path` (replacing it) as `format`.
    pub fn create_as(
        path: &Path,
        format: TableFormat,
        columns: Vec<Column>,
    ) -> Result<TableWriter, TableError> {
        TableWriter::create_described(path, format, columns, &Mdf4Header::default())
    }

    /// Creates `path` (replacing it) as `format`; an MDF4 file's header comment says
    /// `header` (the other formats have no place for it).
    pub fn create_described(
        path: &Path,
        format: TableFormat,
        columns: Vec<Column>,
        header: &Mdf4Header,
    ) -> Result<TableWriter, TableError> {
        for (i, c) in columns.iter().enumerate() {
            if columns[..i].iter().any(|d| d.name == c.name) {
                return Err(TableError::DuplicateColumn {
                    path: path.to_owned(),
                    column: c.name.clone(),
                });
            }
        }
        let io = |source| TableError::Io {
            path: path.to_owned(),
            source,
        };
        let file = File::create(path).map_err(io)?;
        let sink = match format {
            TableFormat::Csv => {
                let mut w = csv::Writer::from_writer(BufWriter::new(file));
                w.write_record(columns.iter().map(|c| c.name.as_str()))
                    .map_err(|e| csv_error(path, e))?;
                Sink::Csv(w)
            }
            TableFormat::Parquet => {
                let schema = Arc::new(Schema::new(
                    columns
                        .iter()
                        .map(|c| {
                            let ty = match c.ty {
                                ColumnType::Int => DataType::Int64,
                                ColumnType::Float => DataType::Float64,
                                ColumnType::Text => DataType::Utf8,
                                ColumnType::Bool => DataType::Boolean,
                            };
                            Field::new(&c.name, ty, true)
                        })
                        .collect::<Vec<_>>(),
                ));
                let writer = ArrowWriter::try_new(file, schema.clone(), None)
                    .map_err(|e| parquet_error(path, e))?;
                Sink::Parquet {
                    writer,
                    schema,
                    builders: columns.iter().map(|c| Builder::new(c.ty)).collect(),
                    buffered: 0,
                }
            }
            TableFormat::Mdf4 => {
                drop(file);
                let group = if header.group.is_empty() {
                    path.file_stem()
                        .map_or("table".into(), |s| s.to_string_lossy().into_owned())
                } else {
                    header.group.clone()
                };
                let channels: Vec<(String, Mdf4Type)> = columns
                    .iter()
                    .filter_map(|c| {
                        let ty = match c.ty {
                            ColumnType::Int => Mdf4Type::Int,
                            ColumnType::Float => Mdf4Type::Float,
                            ColumnType::Bool => Mdf4Type::Bool,
                            ColumnType::Text => return None,
                        };
                        Some((c.name.clone(), ty))
                    })
                    .collect();
                let skipped: Vec<String> = columns
                    .iter()
                    .filter(|c| c.ty == ColumnType::Text)
                    .map(|c| c.name.clone())
                    .collect();
                Sink::Mdf4(Box::new(Mdf4Table::create(
                    path, &group, &channels, &skipped, header,
                )?))
            }
        };
        Ok(TableWriter {
            path: path.to_owned(),
            columns,
            sink,
            rows: 0,
            fields: Vec::new(),
        })
    }

    pub fn columns(&self) -> &[Column] {
        &self.columns
    }

    /// Writes one row: one value per column, in column order.
    pub fn write_row(&mut self, row: &[Value]) -> Result<(), TableError> {
        if row.len() != self.columns.len() {
            return Err(TableError::RowLength {
                path: self.path.clone(),
                got: row.len(),
                expected: self.columns.len(),
            });
        }
        for (c, v) in self.columns.iter().zip(row) {
            let fits = matches!(
                (c.ty, v),
                (_, Value::Null)
                    | (ColumnType::Int, Value::Int(_))
                    | (ColumnType::Float, Value::Float(_) | Value::Int(_))
                    | (ColumnType::Text, Value::Text(_))
                    | (ColumnType::Bool, Value::Bool(_))
            );
            if !fits {
                return Err(TableError::Type {
                    path: self.path.clone(),
                    column: c.name.clone(),
                    expected: c.ty,
                    got: match v {
                        Value::Null => "null",
                        Value::Int(_) => "integer",
                        Value::Float(_) => "float",
                        Value::Text(_) => "text",
                        Value::Bool(_) => "bool",
                    },
                });
            }
        }
        match &mut self.sink {
            Sink::Csv(w) => {
                self.fields.clear();
                self.fields.extend(row.iter().map(|v| match v {
                    Value::Null => String::new(),
                    Value::Int(i) => i.to_string(),
                    Value::Float(f) => f.to_string(),
                    Value::Text(t) => t.clone(),
                    Value::Bool(b) => b.to_string(),
                }));
                w.write_record(&self.fields)
                    .map_err(|e| csv_error(&self.path, e))?;
            }
            Sink::Parquet {
                builders, buffered, ..
            } => {
                for (b, v) in builders.iter_mut().zip(row) {
                    match (b, v) {
                        (Builder::Int(b), Value::Int(i)) => b.append_value(*i),
                        (Builder::Int(b), _) => b.append_null(),
                        (Builder::Float(b), Value::Float(f)) => b.append_value(*f),
                        (Builder::Float(b), Value::Int(i)) => b.append_value(*i as f64),
                        (Builder::Float(b), _) => b.append_null(),
                        (Builder::Text(b), Value::Text(t)) => b.append_value(t),
                        (Builder::Text(b), _) => b.append_null(),
                        (Builder::Bool(b), Value::Bool(x)) => b.append_value(*x),
                        (Builder::Bool(b), _) => b.append_null(),
                    }
                }
                *buffered += 1;
                if *buffered >= BATCH_ROWS {
                    self.flush_batch()?;
                }
            }
            Sink::Mdf4(t) => {
                let values: Vec<Mdf4Value> = self
                    .columns
                    .iter()
                    .zip(row)
                    .filter(|(c, _)| c.ty != ColumnType::Text)
                    .map(|(_, v)| match v {
                        Value::Int(i) => Mdf4Value::Int(*i),
                        Value::Float(f) => Mdf4Value::Float(*f),
                        Value::Bool(b) => Mdf4Value::Bool(*b),
                        Value::Null | Value::Text(_) => Mdf4Value::Null,
                    })
                    .collect();
                t.row(&values)?;
            }
        }
        self.rows += 1;
        Ok(())
    }

    /// Writes the buffered Parquet rows as one record batch.
    fn flush_batch(&mut self) -> Result<(), TableError> {
        let Sink::Parquet {
            writer,
            schema,
            builders,
            buffered,
        } = &mut self.sink
        else {
            return Ok(());
        };
        if *buffered == 0 {
            return Ok(());
        }
        let arrays: Vec<ArrayRef> = builders.iter_mut().map(Builder::finish).collect();
        let batch =
            RecordBatch::try_new(schema.clone(), arrays).map_err(|e| TableError::Write {
                path: self.path.clone(),
                message: e.to_string(),
            })?;
        writer
            .write(&batch)
            .map_err(|e| parquet_error(&self.path, e))?;
        *buffered = 0;
        Ok(())
    }

    /// Writes what is buffered and closes the file; returns the rows written.
    pub fn finish(mut self) -> Result<u64, TableError> {
        self.flush_batch()?;
        match self.sink {
            Sink::Csv(mut w) => w.flush().map_err(|source| TableError::Io {
                path: self.path.clone(),
                source,
            })?,
            Sink::Parquet { writer, .. } => {
                writer.close().map_err(|e| parquet_error(&self.path, e))?;
            }
            Sink::Mdf4(t) => {
                t.finish()?;
            }
        }
        Ok(self.rows)
    }
}

fn csv_error(path: &Path, e: csv::Error) -> TableError {
    match e.into_kind() {
        csv::ErrorKind::Io(source) => TableError::Io {
            path: path.to_owned(),
            source,
        },
        other => TableError::Write {
            path: path.to_owned(),
            message: format!("{other:?}"),
        },
    }
}

fn parquet_error(path: &Path, e: parquet::errors::ParquetError) -> TableError {
    TableError::Write {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

/// Flags by their JSON names, joined by `|`.
pub fn join_flags(flags: &[Flag]) -> String {
    crate::sinks::console::flag_names(flags).replace(',', "|")
}

/// The temperature channels of a spec, by name, in channel order.
fn temperature_names(spec: &CoreSpec) -> Vec<String> {
    spec.channels
        .iter()
        .filter(|c| c.kind == ChannelKind::Temperature)
        .map(|c| c.name.clone())
        .collect()
}

/// Flattens per-cycle results into rows of fixed columns.
#[derive(Debug, Clone, PartialEq)]
pub struct CycleTable {
    pub cylinders: u32,
    pub temperatures: Vec<String>,
    /// A fired engine (`[combustion]`): the burn columns of the cycle and of each cylinder.
    pub fired: bool,
}

/// The cylinder fields, after `cyl{k}_`.
const CYLINDER_FIELDS: [(&str, ColumnType); 14] = [
    ("imep_net_bar", ColumnType::Float),
    ("imep_gross_bar", ColumnType::Float),
    ("pmep_bar", ColumnType::Float),
    ("pmax_bar", ColumnType::Float),
    ("pmax_deg", ColumnType::Float),
    ("n_comp", ColumnType::Float),
    ("n_exp", ColumnType::Float),
    ("tdc_offset_deg", ColumnType::Float),
    ("tdc_offset_std_deg", ColumnType::Float),
    ("tdc_sensitivity_bar_per_deg", ColumnType::Float),
    ("peg_offset_bar", ColumnType::Float),
    ("peg_u_bar", ColumnType::Float),
    ("valid", ColumnType::Bool),
    ("flags", ColumnType::Text),
];

/// A fired engine's cylinder fields, after the others of `cyl{k}_`, with their values.
type BurnField = (&'static str, fn(&CylinderResult) -> Option<f64>);
const BURN_FIELDS: [BurnField; 9] = [
    ("soc_deg", |c| c.soc_deg),
    ("mfb5_deg", |c| c.mfb5_deg),
    ("mfb10_deg", |c| c.mfb10_deg),
    ("mfb50_deg", |c| c.mfb50_deg),
    ("mfb90_deg", |c| c.mfb90_deg),
    ("burn_10_90_deg", |c| c.burn_10_90_deg),
    ("heat_release_j", |c| c.heat_release_j),
    ("dpdtheta_max_bar_per_deg", |c| c.dpdtheta_max_bar_per_deg),
    ("dpdtheta_max_deg", |c| c.dpdtheta_max_deg),
];

/// A fired engine's cycle fields, after the engine-level ones.
const STABILITY_FIELDS: [&str; 2] = ["imep_net_cov_pct", "imep_net_lnv_pct"];

/// The engine-level fields of a cycle, in order.
const CYCLE_FIELDS: [(&str, ColumnType); 22] = [
    ("cycle", ColumnType::Int),
    ("t_end_ns", ColumnType::Int),
    ("speed_rpm", ColumnType::Float),
    ("speed_min_rpm", ColumnType::Float),
    ("speed_max_rpm", ColumnType::Float),
    ("valid", ColumnType::Bool),
    ("flags", ColumnType::Text),
    ("imep_net_bar", ColumnType::Float),
    ("imep_gross_bar", ColumnType::Float),
    ("pmep_bar", ColumnType::Float),
    ("bmep_bar", ColumnType::Float),
    ("fmep_bar", ColumnType::Float),
    ("torque_nm", ColumnType::Float),
    ("friction_torque_nm", ColumnType::Float),
    ("friction_power_kw", ColumnType::Float),
    ("pmax_bar", ColumnType::Float),
    ("intake_pressure_bar", ColumnType::Float),
    ("oil_pressure_bar", ColumnType::Float),
    ("cam_torque_mean_nm", ColumnType::Float),
    ("cam_torque_event_mean_nm", ColumnType::Float),
    ("cam_drive_fmep_bar", ColumnType::Float),
    ("tdc_sensitivity_bar_per_deg", ColumnType::Float),
];

/// The rolling statistics, after `stats_`.
const STATS_FIELDS: [(&str, ColumnType); 12] = [
    ("cycles", ColumnType::Int),
    ("fmep_mean_bar", ColumnType::Float),
    ("fmep_std_bar", ColumnType::Float),
    ("fmep_cov_pct", ColumnType::Float),
    ("fmep_ci95_bar", ColumnType::Float),
    ("friction_torque_mean_nm", ColumnType::Float),
    ("friction_torque_std_nm", ColumnType::Float),
    ("friction_torque_ci95_nm", ColumnType::Float),
    ("imep_net_mean_bar", ColumnType::Float),
    ("bmep_mean_bar", ColumnType::Float),
    ("fmep_uncertainty_bar", ColumnType::Float),
    ("friction_torque_uncertainty_nm", ColumnType::Float),
];

impl CycleTable {
    /// The cylinders and temperature channels of the spec.
    pub fn new(spec: &CoreSpec) -> CycleTable {
        CycleTable {
            cylinders: spec.engine.cylinders,
            temperatures: temperature_names(spec),
            fired: spec.combustion.is_some(),
        }
    }

    /// The columns: the engine fields, `stats_*`, `cyl{k}_*` per cylinder, `temp_<name>_c`;
    /// a fired engine's burn fields after the engine's and each cylinder's own.
    pub fn columns(&self) -> Vec<Column> {
        let mut c: Vec<Column> = CYCLE_FIELDS
            .iter()
            .map(|(n, t)| Column::new(*n, *t))
            .collect();
        if self.fired {
            c.extend(STABILITY_FIELDS.map(|n| Column::new(n, ColumnType::Float)));
        }
        c.extend(
            STATS_FIELDS
                .iter()
                .map(|(n, t)| Column::new(format!("stats_{n}"), *t)),
        );
        for k in 1..=self.cylinders {
            c.extend(
                CYLINDER_FIELDS
                    .iter()
                    .map(|(n, t)| Column::new(format!("cyl{k}_{n}"), *t)),
            );
            if self.fired {
                c.extend(
                    BURN_FIELDS.map(|(n, _)| Column::new(format!("cyl{k}_{n}"), ColumnType::Float)),
                );
            }
        }
        c.extend(
            self.temperatures
                .iter()
                .map(|n| Column::new(format!("temp_{n}_c"), ColumnType::Float)),
        );
        c
    }

    /// One cycle's row, in the order of [`CycleTable::columns`]. A cylinder or temperature
    /// the result lacks is null; one the table lacks is left out.
    pub fn row(&self, r: &CycleResult) -> Vec<Value> {
        let mut v = vec![
            Value::Int(r.cycle as i64),
            Value::Int(r.t_end_ns),
            r.speed_rpm.into(),
            r.speed_min_rpm.into(),
            r.speed_max_rpm.into(),
            Value::Bool(r.valid),
            Value::Text(join_flags(&r.flags)),
            r.imep_net_bar.into(),
            r.imep_gross_bar.into(),
            r.pmep_bar.into(),
            r.bmep_bar.into(),
            r.fmep_bar.into(),
            r.torque_nm.into(),
            r.friction_torque_nm.into(),
            r.friction_power_kw.into(),
            r.pmax_bar.into(),
            r.intake_pressure_bar.into(),
            r.oil_pressure_bar.into(),
            r.cam_torque_mean_nm.into(),
            r.cam_torque_event_mean_nm.into(),
            r.cam_drive_fmep_bar.into(),
            r.tdc_sensitivity_bar_per_deg.into(),
        ];
        if self.fired {
            v.extend([r.imep_net_cov_pct.into(), r.imep_net_lnv_pct.into()]);
        }
        match &r.stats {
            Some(s) => v.extend([
                Value::Int(i64::from(s.cycles)),
                Value::Float(s.fmep_mean_bar),
                Value::Float(s.fmep_std_bar),
                Value::Float(s.fmep_cov_pct),
                Value::Float(s.fmep_ci95_bar),
                Value::Float(s.friction_torque_mean_nm),
                Value::Float(s.friction_torque_std_nm),
                Value::Float(s.friction_torque_ci95_nm),
                Value::Float(s.imep_net_mean_bar),
                Value::Float(s.bmep_mean_bar),
                Value::Float(s.fmep_uncertainty_bar),
                Value::Float(s.friction_torque_uncertainty_nm),
            ]),
            None => v.extend(std::iter::repeat_n(Value::Null, STATS_FIELDS.len())),
        }
        for k in 1..=self.cylinders {
            let cylinder = r.cylinders.iter().find(|c| c.cylinder == k);
            match cylinder {
                Some(c) => v.extend([
                    c.imep_net_bar.into(),
                    c.imep_gross_bar.into(),
                    c.pmep_bar.into(),
                    c.pmax_bar.into(),
                    c.pmax_deg.into(),
                    c.n_comp.into(),
                    c.n_exp.into(),
                    Value::Float(c.tdc_offset_deg),
                    Value::Float(c.tdc_offset_std_deg),
                    c.tdc_sensitivity_bar_per_deg.into(),
                    c.peg_offset_bar.into(),
                    c.peg_u_bar.into(),
                    Value::Bool(c.valid),
                    Value::Text(join_flags(&c.flags)),
                ]),
                None => v.extend(std::iter::repeat_n(Value::Null, CYLINDER_FIELDS.len())),
            }
            if self.fired {
                v.extend(BURN_FIELDS.map(|(_, get)| cylinder.and_then(get).into()));
            }
        }
        v.extend(
            self.temperatures
                .iter()
                .map(|n| r.temperatures_c.get(n).copied().into()),
        );
        v
    }
}

/// Flattens operating points into rows of fixed columns.
#[derive(Debug, Clone, PartialEq)]
pub struct PointTable {
    pub temperatures: Vec<String>,
}

/// The mean-and-interval quantities of a point, in order.
const POINT_QUANTITIES: [&str; 13] = [
    "speed_rpm",
    "fmep_bar",
    "friction_torque_nm",
    "friction_power_kw",
    "imep_net_bar",
    "bmep_bar",
    "torque_nm",
    "pmax_bar",
    "intake_pressure_bar",
    "oil_pressure_bar",
    "cam_torque_mean_nm",
    "cam_torque_event_mean_nm",
    "cam_drive_fmep_bar",
];

impl PointTable {
    /// The temperature channels of the spec.
    pub fn new(spec: &CoreSpec) -> PointTable {
        PointTable {
            temperatures: temperature_names(spec),
        }
    }

    /// The temperature channels of the spec and any other the points have, in that order.
    pub fn for_points(spec: &CoreSpec, points: &[OperatingPoint]) -> PointTable {
        let mut temperatures = temperature_names(spec);
        for p in points {
            for k in p.temperatures_c.keys() {
                if !temperatures.contains(k) {
                    temperatures.push(k.clone());
                }
            }
        }
        PointTable { temperatures }
    }

    /// The columns: `point`, `trigger`, `label`, `stage`, the cycle range and times,
    /// `cycles`, `invalid_cycles`, then `q_mean`, `q_std`, `q_ci95`, `q_n` for every quantity
    /// (`fmep_uncertainty_bar` after FMEP's) and for `temp_<name>_c`.
    pub fn columns(&self) -> Vec<Column> {
        let mut c = vec![
            Column::new("point", ColumnType::Int),
            Column::new("trigger", ColumnType::Text),
            Column::new("label", ColumnType::Text),
            Column::new("stage", ColumnType::Text),
            Column::new("first_cycle", ColumnType::Int),
            Column::new("last_cycle", ColumnType::Int),
            Column::new("t_start_ns", ColumnType::Int),
            Column::new("t_end_ns", ColumnType::Int),
            Column::new("cycles", ColumnType::Int),
            Column::new("invalid_cycles", ColumnType::Int),
        ];
        let mean_ci = |c: &mut Vec<Column>, q: &str| {
            for (s, t) in [
                ("mean", ColumnType::Float),
                ("std", ColumnType::Float),
                ("ci95", ColumnType::Float),
                ("n", ColumnType::Int),
            ] {
                c.push(Column::new(format!("{q}_{s}"), t));
            }
        };
        for q in POINT_QUANTITIES {
            mean_ci(&mut c, q);
            if q == "fmep_bar" {
                c.push(Column::new("fmep_uncertainty_bar", ColumnType::Float));
            }
        }
        for n in &self.temperatures {
            mean_ci(&mut c, &format!("temp_{n}_c"));
        }
        c
    }

    /// One point's row, in the order of [`PointTable::columns`].
    pub fn row(&self, p: &OperatingPoint) -> Vec<Value> {
        let mut v = vec![
            Value::Int(i64::from(p.point)),
            Value::Text(
                match p.trigger {
                    PointTrigger::Steady => "steady",
                    PointTrigger::Mark => "mark",
                }
                .into(),
            ),
            p.label.clone().into(),
            p.stage.clone().into(),
            Value::Int(p.first_cycle as i64),
            Value::Int(p.last_cycle as i64),
            Value::Int(p.t_start_ns),
            Value::Int(p.t_end_ns),
            Value::Int(i64::from(p.cycles)),
            Value::Int(i64::from(p.invalid_cycles)),
        ];
        let mean_ci = |v: &mut Vec<Value>, m: Option<&MeanCi>| match m {
            Some(m) => v.extend([
                Value::Float(m.mean),
                Value::Float(m.std),
                Value::Float(m.ci95),
                Value::Int(i64::from(m.n)),
            ]),
            None => v.extend(std::iter::repeat_n(Value::Null, 4)),
        };
        for m in [&p.speed_rpm, &p.fmep_bar] {
            mean_ci(&mut v, m.as_ref());
        }
        v.push(p.fmep_uncertainty_bar.into());
        for m in [
            &p.friction_torque_nm,
            &p.friction_power_kw,
            &p.imep_net_bar,
            &p.bmep_bar,
            &p.torque_nm,
            &p.pmax_bar,
            &p.intake_pressure_bar,
            &p.oil_pressure_bar,
            &p.cam_torque_mean_nm,
            &p.cam_torque_event_mean_nm,
            &p.cam_drive_fmep_bar,
        ] {
            mean_ci(&mut v, m.as_ref());
        }
        for n in &self.temperatures {
            mean_ci(&mut v, p.temperatures_c.get(n));
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_format_comes_from_the_name() {
        assert_eq!(
            TableFormat::from_path(Path::new("a/b.CSV")).unwrap(),
            TableFormat::Csv
        );
        assert_eq!(
            TableFormat::from_path(Path::new("b.parquet")).unwrap(),
            TableFormat::Parquet
        );
        assert!(TableFormat::from_path(Path::new("b.xlsx")).is_err());
    }

    #[test]
    fn csv_quotes_text_writes_nulls_empty_and_checks_types() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        let cols = vec![
            Column::new("n", ColumnType::Int),
            Column::new("x", ColumnType::Float),
            Column::new("s", ColumnType::Text),
            Column::new("ok", ColumnType::Bool),
        ];
        let mut w = TableWriter::create(&path, cols).unwrap();
        w.write_row(&[
            Value::Int(1),
            Value::Float(0.1),
            Value::Text("a, \"b\"".into()),
            Value::Bool(true),
        ])
        .unwrap();
        w.write_row(&[Value::Int(2), Value::Int(3), Value::Null, Value::Null])
            .unwrap();
        let e = w
            .write_row(&[Value::Float(1.0), Value::Null, Value::Null, Value::Null])
            .unwrap_err();
        assert!(e.to_string().contains("column n"), "{e}");
        assert!(w.write_row(&[Value::Null]).is_err());
        assert_eq!(w.finish().unwrap(), 2);
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "n,x,s,ok\n1,0.1,\"a, \"\"b\"\"\",true\n2,3,,\n"
        );
    }

    #[test]
    fn duplicate_columns_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let cols = vec![
            Column::new("a", ColumnType::Int),
            Column::new("a", ColumnType::Float),
        ];
        assert!(TableWriter::create(&dir.path().join("t.parquet"), cols).is_err());
    }

    #[test]
    fn parquet_starts_and_ends_with_its_magic() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.parquet");
        let mut w = TableWriter::create(&path, vec![Column::new("x", ColumnType::Float)]).unwrap();
        for i in 0..(BATCH_ROWS + 3) {
            w.write_row(&[if i % 2 == 0 {
                Value::Float(i as f64)
            } else {
                Value::Null
            }])
            .unwrap();
        }
        assert_eq!(w.finish().unwrap(), BATCH_ROWS as u64 + 3);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..4], b"PAR1");
        assert_eq!(&bytes[bytes.len() - 4..], b"PAR1");
    }
}
