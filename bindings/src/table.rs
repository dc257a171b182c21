//! Results as Arrow record batches.
//!
//! Cycle results and operating points go through their serde form, the one their JSON Lines
//! contract is written from, with `serde_arrow`: the table holds the same fields with the
//! same values as `frictiond analyze` or `replay --results` print, in the same order, nested
//! objects as structs (a map such as `temperatures_c` too, its keys being the config's
//! channels) and arrays as lists. The schema is traced from the rows themselves, so a field
//! is typed by the rows that have it and is null where the JSON has null or leaves it out.
//! Processed traces are built as columns directly.

use std::sync::Arc;

use arrow_array::builder::{Float32Builder, ListBuilder};
use arrow_array::{ArrayRef, Float64Array, Int64Array, RecordBatch, UInt32Array, UInt64Array};
use arrow_schema::{ArrowError, DataType, Field, FieldRef, Schema};
use frictiond::result::ProcessedTrace;
use serde::Serialize;
use serde_arrow::schema::{SchemaLike, TracingOptions};

/// `rows` as one record batch; `None` when there is no row.
pub fn from_rows<T: Serialize>(rows: &[T]) -> Result<Option<RecordBatch>, serde_arrow::Error> {
    if rows.is_empty() {
        return Ok(None);
    }
    let options = TracingOptions::default()
        .allow_null_fields(true)
        .map_as_struct(true)
        .enums_without_data_as_strings(true);
    let fields: Vec<FieldRef> = Vec::<FieldRef>::from_samples(rows, options)?
        .iter()
        .map(unit_enums_as_strings)
        .collect();
    serde_arrow::to_record_batch(&fields, &rows).map(Some)
}

/// The field with every union (an enum without data, which the tracer leaves a union of
/// nulls when the enum is optional) as nullable text: the variant's name, as in the JSON.
fn unit_enums_as_strings(field: &FieldRef) -> FieldRef {
    let ty = match field.data_type() {
        DataType::Union(..) => return Arc::new(Field::new(field.name(), DataType::Utf8, true)),
        DataType::Struct(fields) => {
            DataType::Struct(fields.iter().map(unit_enums_as_strings).collect())
        }
        DataType::List(item) => DataType::List(unit_enums_as_strings(item)),
        DataType::LargeList(item) => DataType::LargeList(unit_enums_as_strings(item)),
        other => other.clone(),
    };
    Arc::new(field.as_ref().clone().with_data_type(ty))
}

/// The schema of [`traces_batch`].
pub fn traces_schema() -> Arc<Schema> {
    let list = |name: &str| {
        Field::new(
            name,
            DataType::List(Arc::new(Field::new("item", DataType::Float32, true))),
            false,
        )
    };
    Arc::new(Schema::new(vec![
        Field::new("cycle", DataType::UInt64, false),
        Field::new("cylinder", DataType::UInt32, false),
        Field::new("t_end_ns", DataType::Int64, false),
        Field::new("angle_start_deg", DataType::Float64, false),
        Field::new("angle_step_deg", DataType::Float64, false),
        list("pressure_bar"),
        list("volume_cm3"),
    ]))
}

/// Processed traces as one record batch, a row per cylinder and cycle.
pub fn traces_batch(traces: &[ProcessedTrace]) -> Result<RecordBatch, ArrowError> {
    let list = |values: fn(&ProcessedTrace) -> &[f32]| {
        let mut b = ListBuilder::new(Float32Builder::new());
        for t in traces {
            b.values().append_slice(values(t));
            b.append(true);
        }
        Arc::new(b.finish()) as ArrayRef
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from_iter_values(
            traces.iter().map(|t| t.cycle),
        )),
        Arc::new(UInt32Array::from_iter_values(
            traces.iter().map(|t| t.cylinder),
        )),
        Arc::new(Int64Array::from_iter_values(
            traces.iter().map(|t| t.t_end_ns),
        )),
        Arc::new(Float64Array::from_iter_values(
            traces.iter().map(|t| t.angle_start_deg),
        )),
        Arc::new(Float64Array::from_iter_values(
            traces.iter().map(|t| t.angle_step_deg),
        )),
        list(|t| &t.pressure_bar),
        list(|t| &t.volume_cm3),
    ];
    RecordBatch::try_new(traces_schema(), columns)
}
