//! The sink fan-out of a live run (`frictiond run`, `frictiond demo`): one [`Observer`] that
//! hands every record, result, trace, point and status to the sinks that are on.

use std::io::{self, Write};
use std::time::{Duration, Instant};

use super::Observer;
use crate::result::{CycleResult, OperatingPoint, ProcessedTrace};
use crate::sequencer::Sequenced;
use crate::sinks::{console, foxglove, http, jsonl::JsonlSink};
use crate::status::LiveStatus;

/// The sinks of a live run behind one [`Observer`]: a console line a second and the summary
/// at the end, the JSON Lines results, the HTTP and Foxglove feeds, systemd's watchdog, and
/// whatever runs when the sources are up.
pub struct SinkFanout<F: FnMut()> {
    pub summary: console::ResultsSummary,
    pub last_print: Instant,
    pub lines: bool,
    pub jsonl: Option<JsonlSink<Box<dyn Write + Send>>>,
    pub write_error: Option<io::Error>,
    pub on_ready: F,
    /// systemd's watchdog, pinged from the core's loop.
    pub watchdog: Option<crate::systemd::Watchdog>,
    /// The HTTP server's feed, when it runs.
    pub http: Option<http::HttpFeed>,
    /// The Foxglove server's feed, when it runs.
    pub foxglove: Option<foxglove::FoxgloveFeed>,
}

impl<F: FnMut()> SinkFanout<F> {
    pub fn new(
        jsonl: Option<JsonlSink<Box<dyn Write + Send>>>,
        to_stdout: bool,
        on_ready: F,
    ) -> Self {
        SinkFanout {
            summary: console::ResultsSummary::default(),
            last_print: Instant::now() - Duration::from_secs(2),
            lines: !to_stdout,
            jsonl,
            write_error: None,
            on_ready,
            watchdog: None,
            http: None,
            foxglove: None,
        }
    }

    /// Flushes the JSON Lines and returns the run's summary, or the first error writing the
    /// results (a closed pipe, `frictiond demo | head`, is no error).
    pub fn finish(mut self) -> io::Result<console::ResultsSummary> {
        if let Some(s) = &mut self.jsonl {
            if let Err(e) = s.flush() {
                self.write_error.get_or_insert(e);
            }
        }
        match self.write_error {
            Some(e) if e.kind() != io::ErrorKind::BrokenPipe => Err(e),
            _ => Ok(self.summary),
        }
    }
}

impl<F: FnMut()> Observer for SinkFanout<F> {
    fn ready(&mut self) {
        (self.on_ready)();
    }

    fn tick(&mut self, now: Instant) {
        if let Some(w) = &mut self.watchdog {
            if let Err(e) = w.tick(now) {
                tracing::warn!(error = %e, "systemd watchdog ping failed");
            }
        }
    }

    fn status(&mut self, status: &LiveStatus) {
        if let Some(h) = &self.http {
            h.status(status);
        }
    }

    fn record(&mut self, s: &Sequenced) {
        if let Some(f) = &mut self.foxglove {
            f.record(s);
        }
    }

    fn trace(&mut self, t: &ProcessedTrace) {
        if let Some(h) = &self.http {
            h.trace(t);
        }
        if let Some(f) = &mut self.foxglove {
            f.trace(t);
        }
    }

    fn point(&mut self, p: &OperatingPoint) {
        if let Some(f) = &mut self.foxglove {
            f.point(p);
        }
        if let Some(h) = &self.http {
            h.point(p);
        }
        // Every point gets its line (they come minutes apart); a closed stdout ends them.
        if self.lines && writeln!(io::stdout(), "{}", console::point_line(p)).is_err() {
            self.lines = false;
        }
    }

    fn result(&mut self, r: &CycleResult, _completed: Instant) {
        self.summary.add(r);
        if let Some(f) = &mut self.foxglove {
            f.result(r);
        }
        if let Some(h) = &self.http {
            h.result(r);
        }
        if let Some(s) = &mut self.jsonl {
            if self.write_error.is_none() {
                if let Err(e) = s.write(r) {
                    self.write_error = Some(e);
                }
            }
        }
        if self.lines && self.last_print.elapsed() >= Duration::from_secs(1) {
            // A closed stdout (`frictiond demo | head`) only ends the lines.
            if writeln!(io::stdout(), "{}", console::cycle_line(r)).is_err() {
                self.lines = false;
            }
            self.last_print = Instant::now();
        }
    }
}
