//! `analyze`: per-cycle results from angle-resolved trace files.

use std::path::Path;
use std::time::Instant;

use frictiond::core::Core;
use frictiond::sinks::console;

use crate::args::{ConfigArgs, TraceArgs};
use crate::failure::{usage, Failure};
use crate::outputs::write_results;
use crate::trace_input::load_trace_input;

pub fn analyze(
    cfg: &ConfigArgs,
    path: &Path,
    trace: &TraceArgs,
    results_to: &str,
) -> Result<(), Failure> {
    let started = Instant::now();
    let input = load_trace_input(cfg, path, trace, &[])?;
    let (mut records, mapping) = input.records()?;
    if !mapping.ignored.is_empty() {
        eprintln!(
            "note: {}: columns without a channel of that name are ignored: {}",
            path.display(),
            mapping.ignored.join(", ")
        );
    }
    let mut core = Core::new(&input.config.core).map_err(usage)?;
    let mut results = Vec::new();
    // One revolution of records at a time: the file's samples are never held twice.
    while let Some(record) = records.next_record() {
        core.push(record, &mut results);
    }
    core.finish(&mut results);
    write_results(results_to, &results)?;
    let traces = &input.traces;
    let samples: usize = traces
        .cycles
        .iter()
        .map(|c| c.data.len() * traces.angles_deg.len())
        .sum();
    eprint!("{}: {}", path.display(), console::summary(&results));
    if let Some(line) = console::counters_line(&core.counters()) {
        eprintln!("  {line}");
    }
    eprintln!(
        "  {} samples in {:.1} ms",
        samples,
        started.elapsed().as_secs_f64() * 1e3
    );
    Ok(())
}
