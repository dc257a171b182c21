//! CSV trace reader (stub until the CSV work lands).
use std::path::PathBuf;
pub enum Layout {
    Wide,
    Long,
}
pub struct Traces {
    pub path: PathBuf,
    pub angles_deg: Vec<f64>,
    pub step_deg: f64,
    pub columns: Vec<String>,
    pub cycles: Vec<TraceCycle>,
}
pub struct TraceCycle {
    pub number: u64,
    pub data: Vec<Vec<f64>>,
    pub line: usize,
}
#[derive(Debug, thiserror::Error)]
#[error("csv")]
pub struct CsvError;
pub fn read_file(_p: &std::path::Path, _l: Layout) -> Result<Traces, CsvError> {
    Err(CsvError)
}
