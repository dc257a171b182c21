//! `frictiond._native`: the Python bindings' native module.
//!
//! The Python package (`python/frictiond/`) is the interface users see: it takes a config as
//! a TOML path or a dict, overrides as a dict, and turns failures into its exception classes.
//! This module does the work with the GIL released ([`run`]), hands the results over as
//! Arrow tables through the C data interface ([`table`]), and reports a failure as one
//! `NativeError(kind, message, details_json)` ([`error`]).

mod error;
mod run;
mod table;

use std::path::PathBuf;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_pyarrow::IntoPyArrow;
use arrow_schema::Schema;
use frictiond::analyze::{CsvLayout, InputFiles, TraceOptions};
use frictiond::config::ConfigSource;
use pyo3::create_exception;
use pyo3::prelude::*;

use error::Failure;
use run::Output;

create_exception!(_native, NativeError, pyo3::exceptions::PyException);

/// The Python exception of a failure; the package raises its own class from it.
fn raise(f: Failure) -> PyErr {
    NativeError::new_err((f.kind, f.message, f.details.to_string()))
}

/// A config from a TOML file, or from TOML text (a dict) named `origin` in messages.
fn source(
    path: Option<PathBuf>,
    text: Option<String>,
    origin: Option<PathBuf>,
) -> Option<ConfigSource> {
    match (path, text) {
        (Some(p), _) => Some(ConfigSource::File(p)),
        (None, Some(text)) => Some(ConfigSource::Text {
            text,
            origin: origin.unwrap_or_else(|| PathBuf::from("<config>")),
        }),
        (None, None) => None,
    }
}

/// A table, or an empty one (no columns) when there was no row.
fn to_pyarrow(py: Python<'_>, batch: Option<RecordBatch>) -> PyResult<Bound<'_, PyAny>> {
    let (batches, schema) = match batch {
        Some(b) => (vec![b.clone()], b.schema()),
        None => (Vec::new(), Arc::new(Schema::empty())),
    };
    arrow_pyarrow::Table::try_new(batches, schema)
        .map_err(|e| raise(Failure::read(e)))?
        .into_pyarrow(py)
}

/// The Python value of an output: `(value, notes, stopped_by)`, `stopped_by` being `None` or
/// `(kind, message, details_json)`.
type PyOutput<'py> = (
    Bound<'py, PyAny>,
    Vec<String>,
    Option<(&'static str, String, String)>,
);

fn output<'py, T>(
    out: Output<T>,
    value: impl FnOnce(T) -> PyResult<Bound<'py, PyAny>>,
) -> PyResult<PyOutput<'py>> {
    Ok((
        value(out.value)?,
        out.notes,
        out.stopped_by
            .map(|f| (f.kind, f.message, f.details.to_string())),
    ))
}

#[pyfunction]
#[pyo3(signature = (csv, mdf4, config_path, config_text, config_origin, sets, layout, speed_rpm, torque_nm))]
#[allow(clippy::too_many_arguments)]
fn analyze(
    py: Python<'_>,
    csv: Option<PathBuf>,
    mdf4: Vec<PathBuf>,
    config_path: Option<PathBuf>,
    config_text: Option<String>,
    config_origin: Option<PathBuf>,
    sets: Vec<String>,
    layout: Option<String>,
    speed_rpm: Option<f64>,
    torque_nm: Option<f64>,
) -> PyResult<PyOutput<'_>> {
    let config = source(config_path, config_text, config_origin).ok_or_else(|| {
        raise(Failure::argument(
            "analyze needs a config: a TOML path or a dict",
        ))
    })?;
    let layout = match layout.as_deref() {
        None => None,
        Some("wide") => Some(CsvLayout::Wide),
        Some("long") => Some(CsvLayout::Long),
        Some("time") => Some(CsvLayout::Time),
        Some(other) => {
            return Err(raise(Failure::argument(format!(
                "layout={other:?}: give \"wide\", \"long\" or \"time\""
            ))))
        }
    };
    let files = InputFiles { csv, mdf4 };
    let options = TraceOptions {
        layout,
        speed_rpm,
        torque_nm,
    };
    let out = py
        .detach(|| run::analyze(&files, &config, &sets, &options))
        .map_err(raise)?;
    output(out, |b| to_pyarrow(py, b))
}

#[pyfunction]
#[pyo3(signature = (recordings, config_path, config_text, config_origin, sets))]
fn replay(
    py: Python<'_>,
    recordings: Vec<PathBuf>,
    config_path: Option<PathBuf>,
    config_text: Option<String>,
    config_origin: Option<PathBuf>,
    sets: Vec<String>,
) -> PyResult<PyOutput<'_>> {
    let config = source(config_path, config_text, config_origin);
    let out = py
        .detach(|| run::replay(&recordings, config.as_ref(), &sets))
        .map_err(raise)?;
    output(out, |b| to_pyarrow(py, b))
}

#[pyfunction]
#[pyo3(signature = (recordings, config_path, config_text, config_origin, sets, cylinder, cycles))]
#[allow(clippy::too_many_arguments)]
fn traces(
    py: Python<'_>,
    recordings: Vec<PathBuf>,
    config_path: Option<PathBuf>,
    config_text: Option<String>,
    config_origin: Option<PathBuf>,
    sets: Vec<String>,
    cylinder: Option<u32>,
    cycles: Option<Vec<u64>>,
) -> PyResult<PyOutput<'_>> {
    let config = source(config_path, config_text, config_origin);
    let out = py
        .detach(|| {
            run::traces(
                &recordings,
                config.as_ref(),
                &sets,
                cylinder,
                cycles.as_deref(),
            )
        })
        .map_err(raise)?;
    output(out, |b| to_pyarrow(py, Some(b)))
}

#[pyfunction]
#[pyo3(signature = (recordings, config_path, config_text, config_origin, sets, recorded))]
fn points(
    py: Python<'_>,
    recordings: Vec<PathBuf>,
    config_path: Option<PathBuf>,
    config_text: Option<String>,
    config_origin: Option<PathBuf>,
    sets: Vec<String>,
    recorded: bool,
) -> PyResult<PyOutput<'_>> {
    let config = source(config_path, config_text, config_origin);
    let out = py
        .detach(|| run::points(&recordings, config.as_ref(), &sets, recorded))
        .map_err(raise)?;
    output(out, |b| to_pyarrow(py, b))
}

/// Returns what a valid config describes, as JSON text.
#[pyfunction]
#[pyo3(signature = (config_path, config_text, config_origin, sets))]
fn validate(
    py: Python<'_>,
    config_path: Option<PathBuf>,
    config_text: Option<String>,
    config_origin: Option<PathBuf>,
    sets: Vec<String>,
) -> PyResult<String> {
    let config = source(config_path, config_text, config_origin).ok_or_else(|| {
        raise(Failure::argument(
            "validate needs a config: a TOML path or a dict",
        ))
    })?;
    py.detach(|| run::validate(&config, &sets))
        .map(|v| v.to_string())
        .map_err(raise)
}

/// Returns `(summary_json, notes, stopped_by)`.
#[pyfunction]
#[pyo3(signature = (recordings, root, config_path, config_text, config_origin, sets))]
fn export_dataset(
    py: Python<'_>,
    recordings: Vec<PathBuf>,
    root: PathBuf,
    config_path: Option<PathBuf>,
    config_text: Option<String>,
    config_origin: Option<PathBuf>,
    sets: Vec<String>,
) -> PyResult<PyOutput<'_>> {
    let config = source(config_path, config_text, config_origin);
    let out = py
        .detach(|| run::export_dataset(&recordings, &root, config.as_ref(), &sets))
        .map_err(raise)?;
    output(out, |v| {
        Ok(pyo3::types::PyString::new(py, &v.to_string()).into_any())
    })
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("NativeError", m.py().get_type::<NativeError>())?;
    m.add("VERSION", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(analyze, m)?)?;
    m.add_function(wrap_pyfunction!(replay, m)?)?;
    m.add_function(wrap_pyfunction!(traces, m)?)?;
    m.add_function(wrap_pyfunction!(points, m)?)?;
    m.add_function(wrap_pyfunction!(validate, m)?)?;
    m.add_function(wrap_pyfunction!(export_dataset, m)?)?;
    Ok(())
}
