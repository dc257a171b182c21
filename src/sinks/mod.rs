//! Sinks: where results go.
