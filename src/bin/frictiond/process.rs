//! The process around a command: signals and log lines.

use std::io;

use anyhow::Context;
use frictiond::daemon::Shutdown;

use crate::failure::{runtime, Failure};

/// A shutdown signal that SIGINT and SIGTERM trigger.
pub fn shutdown_on_signals() -> Result<Shutdown, Failure> {
    let shutdown = Shutdown::new();
    let s = shutdown.clone();
    ctrlc::set_handler(move || s.trigger())
        .context("cannot install the SIGINT/SIGTERM handler")
        .map_err(runtime)?;
    Ok(shutdown)
}

/// Log lines (`tracing`) to stderr; `RUST_LOG` chooses the level (default: info).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(io::stderr)
        .try_init();
}
