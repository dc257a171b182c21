//! Errors as Python sees them: a kind, the message the command line would print, and the
//! details a caller may act on (the file, line and key of a config problem, every problem
//! with its key path). The Python package turns them into its exception classes.

use std::path::Path;

use frictiond::analyze::AnalyzeError;
use frictiond::config::LoadError;
use frictiond::replay::ReplayError;
use frictiond::sinks::dataset::DatasetError;
use serde_json::{json, Value};

/// What went wrong, for the Python exception of its kind.
#[derive(Debug)]
pub struct Failure {
    /// `config`, `input`, `read`, `exists` or `argument`.
    pub kind: &'static str,
    pub message: String,
    pub details: Value,
}

impl Failure {
    pub fn argument(message: impl Into<String>) -> Failure {
        Failure {
            kind: "argument",
            message: message.into(),
            details: json!({}),
        }
    }

    pub fn input(message: impl ToString) -> Failure {
        Failure {
            kind: "input",
            message: message.to_string(),
            details: json!({}),
        }
    }

    pub fn read(message: impl ToString) -> Failure {
        Failure {
            kind: "read",
            message: message.to_string(),
            details: json!({}),
        }
    }
}

fn path_text(p: &Path) -> String {
    p.display().to_string()
}

impl From<LoadError> for Failure {
    fn from(e: LoadError) -> Failure {
        let details = match &e {
            LoadError::Io { path, .. } => json!({ "path": path_text(path) }),
            LoadError::Syntax {
                path, line, column, ..
            } => json!({ "path": path_text(path), "line": line, "column": column }),
            LoadError::Key {
                path,
                line,
                key,
                message,
            } => json!({
                "path": path_text(path), "line": line, "key": key,
                "problems": [[key, message]],
            }),
            LoadError::Override { arg, message } => json!({
                "override": arg,
                "key": arg.split('=').next().unwrap_or(arg).trim(),
                "problems": [[arg, message]],
            }),
            LoadError::Invalid { path, problems } => json!({
                "path": path_text(path),
                "key": problems.0.first().map(|p| p.key.clone()),
                "problems": problems.0.iter().map(|p| [p.key.clone(), p.message.clone()]).collect::<Vec<_>>(),
            }),
        };
        Failure {
            kind: "config",
            message: e.to_string(),
            details,
        }
    }
}

impl From<AnalyzeError> for Failure {
    fn from(e: AnalyzeError) -> Failure {
        match e {
            AnalyzeError::Config(c) => c.into(),
            e if e.is_damage() => Failure::read(e),
            e => Failure::input(e),
        }
    }
}

impl From<ReplayError> for Failure {
    fn from(e: ReplayError) -> Failure {
        match e {
            ReplayError::Config(c) => c.into(),
            e @ (ReplayError::Read(_) | ReplayError::Recording(_)) => Failure::read(e),
            e => Failure::input(e),
        }
    }
}

impl From<DatasetError> for Failure {
    fn from(e: DatasetError) -> Failure {
        match &e {
            DatasetError::Exists { path } => Failure {
                kind: "exists",
                details: json!({ "path": path_text(path) }),
                message: e.to_string(),
            },
            DatasetError::BadName { .. } => Failure::input(e),
            _ => Failure::read(e),
        }
    }
}
