//! The sink fan-out of a live run (`frictiond run`, `frictiond demo`): one [`Observer`] that
//! hands every record, result, trace, point and status to the sinks that are on.

use std::collections::BTreeMap;
use std::io::{self, Write};
use std::time::{Duration, Instant};

use super::Observer;
use crate::result::{CycleResult, OperatingPoint, ProcessedTrace};
use crate::sequencer::Sequenced;
use crate::sinks::http::alarms::{Alarm, AlarmTracker};
use crate::sinks::{console, foxglove, http, jsonl::JsonlSink, mqtt};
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
    /// The MQTT sink's feed, when `[mqtt]` is on.
    pub mqtt: Option<MqttOut>,
}

/// What goes to the MQTT sink: every result (the sink rate-limits them), every point, the
/// status once a second, and each alarm when it is raised and when it clears.
pub struct MqttOut {
    feed: mqtt::MqttFeed,
    alarms: AlarmTracker,
    on: BTreeMap<&'static str, Alarm>,
    last_status: Option<Instant>,
}

/// An alarm's change of state on `<prefix>/alarm`.
#[derive(serde::Serialize)]
struct AlarmChange<'a> {
    state: &'static str,
    #[serde(flatten)]
    alarm: &'a Alarm,
}

impl MqttOut {
    pub fn new(feed: mqtt::MqttFeed) -> MqttOut {
        MqttOut {
            feed,
            alarms: AlarmTracker::default(),
            on: BTreeMap::new(),
            last_status: None,
        }
    }

    fn status(&mut self, status: &LiveStatus, now: Instant) {
        self.alarms.status(status, now);
        if self
            .last_status
            .is_some_and(|t| now.saturating_duration_since(t) < Duration::from_secs(1))
        {
            return;
        }
        self.last_status = Some(now);
        self.feed.status(status);
        let alarms = self.alarms.alarms(now, None, 0);
        for a in &alarms {
            if !self.on.contains_key(a.code) {
                self.feed.alarm(&AlarmChange {
                    state: "raised",
                    alarm: a,
                });
            }
        }
        let cleared: Vec<&'static str> = self
            .on
            .keys()
            .filter(|c| !alarms.iter().any(|a| a.code == **c))
            .copied()
            .collect();
        for code in cleared {
            if let Some(a) = self.on.remove(code) {
                self.feed.alarm(&AlarmChange {
                    state: "cleared",
                    alarm: &a,
                });
            }
        }
        for a in alarms {
            self.on.insert(a.code, a);
        }
    }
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
            mqtt: None,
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
        if let Some(m) = &mut self.mqtt {
            m.status(status, Instant::now());
        }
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
        if let Some(m) = &self.mqtt {
            m.feed.point(p);
        }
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

    fn result(&mut self, r: &CycleResult, completed: Instant) {
        self.summary.add(r);
        if let Some(m) = &mut self.mqtt {
            m.alarms.result(r, completed);
            m.feed.cycle(r);
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn cycle(n: u64) -> CycleResult {
        let mut r: CycleResult = serde_json::from_str(
            r#"{"cycle":0,"t_end_ns":0,"speed_rpm":1000.0,"speed_min_rpm":null,
            "speed_max_rpm":null,"valid":true,"flags":[],"imep_net_bar":1.5,
            "imep_gross_bar":null,"pmep_bar":null,"bmep_bar":-1.0,"fmep_bar":2.5,
            "torque_nm":null,"friction_torque_nm":null,"friction_power_kw":null,
            "pmax_bar":null,"tdc_sensitivity_bar_per_deg":null,"cylinders":[],
            "temperatures_c":{},"stats":null}"#,
        )
        .unwrap();
        r.cycle = n;
        r
    }

    /// A writer shared with the test, failing with `fail` once `fail_after` bytes are in.
    #[derive(Clone)]
    struct Shared {
        bytes: std::sync::Arc<std::sync::Mutex<Vec<u8>>>,
        fail_after: usize,
        fail: io::ErrorKind,
    }

    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> io::Result<usize> {
            let mut v = self.bytes.lock().unwrap();
            if v.len() >= self.fail_after {
                return Err(io::Error::from(self.fail));
            }
            v.extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    fn fanout(out: &Shared) -> SinkFanout<impl FnMut()> {
        let sink: Box<dyn Write + Send> = Box::new(out.clone());
        SinkFanout::new(Some(JsonlSink::new(sink)), true, || {})
    }

    #[test]
    fn results_reach_the_json_lines_and_the_summary() {
        let out = Shared {
            bytes: Default::default(),
            fail_after: usize::MAX,
            fail: io::ErrorKind::Other,
        };
        let mut f = fanout(&out);
        for n in 0..3 {
            f.result(&cycle(n), Instant::now());
        }
        let summary = f.finish().unwrap();
        let text = String::from_utf8(out.bytes.lock().unwrap().clone()).unwrap();
        let cycles: Vec<u64> = text
            .lines()
            .map(|l| serde_json::from_str::<CycleResult>(l).unwrap().cycle)
            .collect();
        assert_eq!(cycles, [0, 1, 2]);
        assert!(
            summary.render().contains("3 cycles"),
            "{}",
            summary.render()
        );
    }

    #[test]
    fn a_closed_pipe_ends_the_results_quietly_and_a_full_disk_does_not() {
        for (kind, fails) in [
            (io::ErrorKind::BrokenPipe, false),
            (io::ErrorKind::StorageFull, true),
        ] {
            let out = Shared {
                bytes: Default::default(),
                fail_after: 1,
                fail: kind,
            };
            let mut f = fanout(&out);
            for n in 0..3 {
                f.result(&cycle(n), Instant::now());
            }
            assert_eq!(f.finish().is_err(), fails, "{kind:?}");
        }
    }
}
