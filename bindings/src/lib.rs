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
use pyo3::marker::Ungil;
use run::Output;

create_exception!(_native, NativeError, pyo3::exceptions::PyException);

/// The Python exception of a failure; the package raises its own class from it.
fn raise(f: Failure) -> PyErr {
    NativeError::new_err((f.kind, f.message, f.details.to_string()))
}

/// The config as Python passes it: `(path, text, origin)`: a TOML file, TOML text (a dict)
/// that `origin` names in messages, or neither.
#[derive(FromPyObject)]
struct ConfigArg(Option<PathBuf>, Option<String>, Option<PathBuf>);

impl ConfigArg {
    fn source(self) -> Option<ConfigSource> {
        match self {
            ConfigArg(Some(path), _, _) => Some(ConfigSource::File(path)),
            ConfigArg(None, Some(text), origin) => Some(ConfigSource::Text {
                text,
                origin: origin.unwrap_or_else(|| PathBuf::from("<config>")),
            }),
            ConfigArg(None, None, _) => None,
        }
    }

    fn required(self, what: &str) -> PyResult<ConfigSource> {
        self.source().ok_or_else(|| {
            raise(Failure::argument(format!(
                "{what} needs a config: a TOML path or a dict"
            )))
        })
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

/// Runs `work` with the GIL released and hands its output to Python, the value by `value`.
fn detached<'py, T: Send>(
    py: Python<'py>,
    work: impl Ungil + FnOnce() -> Result<Output<T>, Failure>,
    value: impl FnOnce(T) -> PyResult<Bound<'py, PyAny>>,
) -> PyResult<PyOutput<'py>> {
    let out = py.detach(work).map_err(raise)?;
    Ok((
        value(out.value)?,
        out.notes,
        out.stopped_by
            .map(|f| (f.kind, f.message, f.details.to_string())),
    ))
}

#[pyfunction]
#[pyo3(signature = (csv, mdf4, config, sets, layout, speed_rpm, torque_nm))]
#[allow(clippy::too_many_arguments)]
fn analyze(
    py: Python<'_>,
    csv: Option<PathBuf>,
    mdf4: Vec<PathBuf>,
    config: ConfigArg,
    sets: Vec<String>,
    layout: Option<String>,
    speed_rpm: Option<f64>,
    torque_nm: Option<f64>,
) -> PyResult<PyOutput<'_>> {
    let config = config.required("analyze")?;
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
    detached(
        py,
        || run::analyze(&files, &config, &sets, &options),
        |b| to_pyarrow(py, b),
    )
}

#[pyfunction]
fn replay(
    py: Python<'_>,
    recordings: Vec<PathBuf>,
    config: ConfigArg,
    sets: Vec<String>,
) -> PyResult<PyOutput<'_>> {
    let config = config.source();
    detached(
        py,
        || run::replay(&recordings, config.as_ref(), &sets),
        |b| to_pyarrow(py, b),
    )
}

#[pyfunction]
#[pyo3(signature = (recordings, config, sets, cylinder, cycles))]
fn traces(
    py: Python<'_>,
    recordings: Vec<PathBuf>,
    config: ConfigArg,
    sets: Vec<String>,
    cylinder: Option<u32>,
    cycles: Option<Vec<u64>>,
) -> PyResult<PyOutput<'_>> {
    let config = config.source();
    detached(
        py,
        || {
            run::traces(
                &recordings,
                config.as_ref(),
                &sets,
                cylinder,
                cycles.as_deref(),
            )
        },
        |b| to_pyarrow(py, Some(b)),
    )
}

#[pyfunction]
fn points(
    py: Python<'_>,
    recordings: Vec<PathBuf>,
    config: ConfigArg,
    sets: Vec<String>,
    recorded: bool,
) -> PyResult<PyOutput<'_>> {
    let config = config.source();
    detached(
        py,
        || run::points(&recordings, config.as_ref(), &sets, recorded),
        |b| to_pyarrow(py, b),
    )
}

/// Returns what a valid config describes, as JSON text.
#[pyfunction]
fn validate(py: Python<'_>, config: ConfigArg, sets: Vec<String>) -> PyResult<String> {
    let config = config.required("validate")?;
    py.detach(|| run::validate(&config, &sets))
        .map(|v| v.to_string())
        .map_err(raise)
}

/// Returns `(summary_json, notes, stopped_by)`.
#[pyfunction]
fn export_dataset(
    py: Python<'_>,
    recordings: Vec<PathBuf>,
    root: PathBuf,
    config: ConfigArg,
    sets: Vec<String>,
) -> PyResult<PyOutput<'_>> {
    let config = config.source();
    detached(
        py,
        || run::export_dataset(&recordings, &root, config.as_ref(), &sets),
        |v| Ok(pyo3::types::PyString::new(py, &v.to_string()).into_any()),
    )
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
