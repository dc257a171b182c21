//! `analyze`: per-cycle results from trace files (CSV or MDF4).

use std::time::Instant;

use frictiond::core::Core;
use frictiond::sinks::console;

use crate::args::{ConfigArgs, InputArgs, TraceArgs};
use crate::failure::{usage, Failure};
use crate::outputs::write_results;
use crate::trace_input::{stopped, Input};

pub fn analyze(
    cfg: &ConfigArgs,
    input: &InputArgs,
    trace: &TraceArgs,
    results_to: &str,
) -> Result<(), Failure> {
    let started = Instant::now();
    let mut input = Input::open(cfg, input, trace, &[])?;
    for note in &input.notes {
        eprintln!("note: {note}");
    }
    let mut core = Core::new(&input.config.core).map_err(usage)?;
    let mut results = Vec::new();
    let read = input.each_record(|record| core.push(record, &mut results))?;
    // What was read before a damaged part of the file is still evaluated and written.
    core.finish(&mut results);
    write_results(results_to, &results)?;
    eprint!("{}: {}", input.path.display(), console::summary(&results));
    if let Some(line) = console::counters_line(&core.counters()) {
        eprintln!("  {line}");
    }
    let summary = stopped(read)?;
    if let Some(report) = &summary.signals {
        eprintln!("{report}");
    }
    eprintln!(
        "  {} samples in {:.1} ms",
        summary.samples,
        started.elapsed().as_secs_f64() * 1e3
    );
    Ok(())
}
