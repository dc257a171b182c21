//! The files and streams the commands write results to: JSON Lines (a file or stdout),
//! operating points and the run summary.

use std::io::{self, Write};
use std::path::Path;

use anyhow::{anyhow, Context};
use frictiond::result::CycleResult;
use frictiond::sinks::jsonl::JsonlSink;

use crate::failure::{runtime, Failure};

pub fn write_results(to: &str, results: &[CycleResult]) -> Result<(), Failure> {
    let write_all = |w: &mut dyn Write| -> io::Result<()> {
        // The lines of each block of results are made in two halves side by side and written
        // in order (formatting the numbers is most of the cost).
        for block in results.chunks(RESULTS_PER_BLOCK) {
            let (first, second) = block.split_at(block.len() / 2);
            let (first, second) = std::thread::scope(|scope| {
                let first = scope.spawn(|| jsonl_lines(first));
                let second = jsonl_lines(second);
                (
                    first.join().expect("formatting results does not panic"),
                    second,
                )
            });
            w.write_all(&first?)?;
            w.write_all(&second?)?;
        }
        w.flush()
    };
    if to == "-" {
        let stdout = io::stdout();
        let mut lock = io::BufWriter::new(stdout.lock());
        match write_all(&mut lock) {
            Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Ok(()),
            other => other.map_err(runtime),
        }
    } else {
        let file = std::fs::File::create(to)
            .with_context(|| format!("{to}: cannot create the results file"))
            .map_err(runtime)?;
        write_all(&mut io::BufWriter::new(file))
            .with_context(|| format!("{to}: cannot write"))
            .map_err(runtime)
    }
}

/// Results formatted at a time by [`write_results`]: a few megabytes of text.
const RESULTS_PER_BLOCK: usize = 4096;

/// The JSON Lines of `results`.
fn jsonl_lines(results: &[CycleResult]) -> io::Result<Vec<u8>> {
    let mut lines = Vec::new();
    let mut sink = JsonlSink::new(&mut lines);
    for r in results {
        sink.write(r)?;
    }
    drop(sink);
    Ok(lines)
}

/// A JSON Lines results file (`-`: stdout).
pub fn results_sink(to: Option<&str>) -> Result<Option<JsonlSink<Box<dyn Write + Send>>>, Failure> {
    Ok(match to {
        None => None,
        Some("-") => Some(JsonlSink::new(Box::new(io::BufWriter::new(io::stdout())))),
        Some(path) => Some(JsonlSink::new(Box::new(io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("{path}: cannot create the results file"))
                .map_err(runtime)?,
        )))),
    })
}

/// Writes operating points as JSON Lines to a file or (`-`) stdout.
pub fn write_points_jsonl(
    to: &str,
    points: &[frictiond::result::OperatingPoint],
) -> Result<(), Failure> {
    let mut out: Box<dyn Write> = match to {
        "-" => Box::new(io::BufWriter::new(io::stdout())),
        path => Box::new(io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("{path}: cannot create the points file"))
                .map_err(runtime)?,
        )),
    };
    let written = points.iter().try_for_each(|p| {
        let line = serde_json::to_string(p).map_err(io::Error::other)?;
        writeln!(out, "{line}")
    });
    match written.and_then(|()| out.flush()) {
        Err(e) if e.kind() != io::ErrorKind::BrokenPipe => Err(runtime(
            anyhow!(e).context(format!("{to}: cannot write the operating points")),
        )),
        _ => Ok(()),
    }
}

pub fn write_summary_json(
    path: Option<&Path>,
    s: &frictiond::daemon::RunSummary,
) -> Result<(), Failure> {
    let Some(path) = path else { return Ok(()) };
    let json = serde_json::to_string_pretty(s).map_err(runtime)?;
    std::fs::write(path, json)
        .with_context(|| format!("{}: cannot write the summary", path.display()))
        .map_err(runtime)
}
