//! Sinks: where results go.

pub mod console;
pub mod jsonl;
pub mod mcap_logger;
