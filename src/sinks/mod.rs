//! Sinks: where results go.

pub mod can_results;
pub mod console;
pub mod dataset;
pub mod foxglove;
pub mod http;
pub mod jsonl;
pub mod mcap_logger;
pub mod mdf4;
pub mod mqtt;
pub mod table;
