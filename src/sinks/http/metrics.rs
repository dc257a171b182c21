//! `/metrics` in the Prometheus text format (version 0.0.4). Units are in the names; a value
//! whose input is missing (a `null` in the result) is left out rather than written as 0.

use std::fmt::Write;

use super::StreamCounts;
use crate::result::{CycleResult, CylinderResult};
use crate::status::LiveStatus;

/// What the metrics are made of.
pub(super) struct Inputs<'a> {
    pub uptime_s: f64,
    pub latest: Option<&'a CycleResult>,
    pub run: Option<&'a LiveStatus>,
    pub stream: StreamCounts,
}

/// One metric family being written.
struct Out(String);

impl Out {
    fn family(&mut self, name: &str, kind: &str, help: &str) {
        let _ = writeln!(self.0, "# HELP {name} {help}");
        let _ = writeln!(self.0, "# TYPE {name} {kind}");
    }

    fn sample(&mut self, name: &str, labels: &str, value: f64) {
        if labels.is_empty() {
            let _ = writeln!(self.0, "{name} {value}");
        } else {
            let _ = writeln!(self.0, "{name}{{{labels}}} {value}");
        }
    }

    fn one(&mut self, name: &str, kind: &str, help: &str, value: Option<f64>) {
        self.family(name, kind, help);
        if let Some(v) = value.filter(|v| v.is_finite()) {
            self.sample(name, "", v);
        }
    }
}

/// Escapes a label value (backslash, quote and newline).
fn label(value: &str) -> String {
    value
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// Invalid cycles by flag. A cycle with two flags counts under each, so these need not sum to
/// the total.
fn invalid_by_flag(o: &mut Out, run: Option<&LiveStatus>) {
    let name = "frictiond_invalid_cycles_by_flag_total";
    o.family(
        name,
        "counter",
        "Engine cycles flagged as not valid, by flag (a cycle counts under each of its flags).",
    );
    for (flag, n) in run.iter().flat_map(|r| &r.counters.invalid_by_flag) {
        let flag = crate::sinks::console::flag_names(&[*flag]);
        o.sample(name, &format!("flag=\"{}\"", label(&flag)), *n as f64);
    }
}

pub(super) fn render(i: &Inputs) -> String {
    let mut o = Out(String::with_capacity(4096));
    run_families(&mut o, i);
    can_families(&mut o, i.run);
    logger_families(&mut o, i.run);
    stream_families(&mut o, i);
    latest_families(&mut o, i.latest);
    combustion_families(&mut o, i.latest);
    o.0
}

/// The server and the run: uptime, cycles, records, drops, shared memory.
fn run_families(o: &mut Out, i: &Inputs) {
    let run = i.run;
    let c = |f: fn(&LiveStatus) -> u64| run.map(|r| f(r) as f64);
    o.one(
        "frictiond_uptime_seconds",
        "gauge",
        "Seconds since the HTTP server started.",
        Some(i.uptime_s),
    );
    o.one(
        "frictiond_cycles_total",
        "counter",
        "Engine cycles whose result has left the core.",
        c(|r| r.cycles),
    );
    o.one(
        "frictiond_invalid_cycles_total",
        "counter",
        "Engine cycles flagged as not valid.",
        c(|r| r.counters.invalid_cycles),
    );
    invalid_by_flag(o, run);
    o.one(
        "frictiond_records_total",
        "counter",
        "Raw records the core has taken in.",
        c(|r| r.records),
    );
    o.one(
        "frictiond_dropped_records_total",
        "counter",
        "Records the sources could not queue because the core's queue was full.",
        c(|r| r.dropped),
    );
    let shm = run.and_then(|r| r.shm);
    o.one(
        "frictiond_shm_blocks_total",
        "counter",
        "Valid shared-memory blocks received.",
        shm.map(|s| s.blocks as f64),
    );
    o.one(
        "frictiond_shm_seq_gaps_total",
        "counter",
        "Times a shared-memory stream's sequence number jumped forward by more than one.",
        shm.map(|s| s.seq_gaps as f64),
    );
    o.one(
        "frictiond_shm_missed_blocks_total",
        "counter",
        "Shared-memory blocks missing in those gaps.",
        shm.map(|s| s.missed_blocks as f64),
    );
}

/// The CAN sources, by interface.
fn can_families(o: &mut Out, run: Option<&LiveStatus>) {
    let can: &[crate::status::CanStatus] = run.map(|r| r.can.as_slice()).unwrap_or(&[]);
    type CanField = fn(&crate::sources::can::CanCountsSnapshot) -> u64;
    let can_families: [(&str, &str, CanField); 4] = [
        (
            "frictiond_can_frames_total",
            "CAN frames received, by interface.",
            |n| n.frames,
        ),
        (
            "frictiond_can_error_frames_total",
            "CAN error frames received, by interface.",
            |n| n.error_frames,
        ),
        (
            "frictiond_can_bus_off_total",
            "Times the CAN controller went bus-off, by interface.",
            |n| n.bus_off,
        ),
        (
            "frictiond_can_rx_overflow_total",
            "CAN frames the kernel dropped, by interface.",
            |n| n.rx_overflow,
        ),
    ];
    for (name, help, field) in can_families {
        o.family(name, "counter", help);
        for s in can {
            let labels = format!("interface=\"{}\"", label(&s.interface));
            o.sample(name, &labels, field(&s.counters) as f64);
        }
    }
}

/// The MCAP logger.
fn logger_families(o: &mut Out, run: Option<&LiveStatus>) {
    let logger = run.and_then(|r| r.logger.as_ref());
    o.one(
        "frictiond_logger_written_total",
        "counter",
        "Messages the MCAP logger has written.",
        logger.map(|l| l.written as f64),
    );
    o.one(
        "frictiond_logger_overflow_total",
        "counter",
        "Items the MCAP logger dropped because its queue was full.",
        logger.map(|l| l.overflow as f64),
    );
    o.one(
        "frictiond_logger_not_logged_total",
        "counter",
        "Items not written because the recording was failing and its backlog was full.",
        logger.map(|l| l.not_logged as f64),
    );
    o.one(
        "frictiond_logger_write_failures_total",
        "counter",
        "Write errors of the MCAP logger, each of which cut a file.",
        logger.map(|l| l.write_failures as f64),
    );
    o.one(
        "frictiond_logger_resumed_total",
        "counter",
        "Times the recording started a new file after a write error.",
        logger.map(|l| l.resumed as f64),
    );
    o.one(
        "frictiond_logger_requeued_messages_total",
        "counter",
        "Messages of the failed chunks of files cut by a write error, held again for the next file.",
        logger.map(|l| l.requeued_messages as f64),
    );
    o.one(
        "frictiond_logger_backlog_items",
        "gauge",
        "Items the logger holds in memory while the disk fails.",
        logger.map(|l| l.backlog_items as f64),
    );
    o.one(
        "frictiond_logger_failing",
        "gauge",
        "1 while the recording fails and retries, else 0.",
        logger.map(|l| if l.error.is_some() { 1.0 } else { 0.0 }),
    );
}

/// The WebSocket stream.
fn stream_families(o: &mut Out, i: &Inputs) {
    let s = &i.stream;
    o.one(
        "frictiond_results_published_total",
        "counter",
        "Results handed to the HTTP server.",
        Some(s.published as f64),
    );
    o.one(
        "frictiond_stream_clients",
        "gauge",
        "WebSocket stream clients connected now.",
        Some(s.clients_connected as f64),
    );
    o.one(
        "frictiond_stream_updates_skipped_total",
        "counter",
        "Results a stream client did not get because a newer one came first.",
        Some(s.updates_skipped as f64),
    );
    o.one(
        "frictiond_stream_clients_dropped_total",
        "counter",
        "Stream clients dropped because a send took longer than the send timeout.",
        Some(s.clients_dropped_slow as f64),
    );
}

/// The latest cycle and its rolling statistics.
fn latest_families(o: &mut Out, latest: Option<&CycleResult>) {
    let l = latest;
    let stats = l.and_then(|r| r.stats.as_ref());
    o.one(
        "frictiond_latest_cycle",
        "gauge",
        "Number of the latest cycle.",
        l.map(|r| r.cycle as f64),
    );
    o.one(
        "frictiond_latest_valid",
        "gauge",
        "1 when the latest cycle is valid, else 0.",
        l.map(|r| if r.valid { 1.0 } else { 0.0 }),
    );
    o.one(
        "frictiond_latest_speed_rpm",
        "gauge",
        "Mean speed over the latest cycle (rpm).",
        l.and_then(|r| r.speed_rpm),
    );
    o.one(
        "frictiond_latest_fmep_bar",
        "gauge",
        "FMEP of the latest cycle (bar).",
        l.and_then(|r| r.fmep_bar),
    );
    o.one(
        "frictiond_latest_imep_net_bar",
        "gauge",
        "Net IMEP of the latest cycle (bar).",
        l.and_then(|r| r.imep_net_bar),
    );
    o.one(
        "frictiond_latest_bmep_bar",
        "gauge",
        "BMEP of the latest cycle (bar).",
        l.and_then(|r| r.bmep_bar),
    );
    o.one(
        "frictiond_latest_friction_torque_newton_metres",
        "gauge",
        "Friction torque of the latest cycle (N m).",
        l.and_then(|r| r.friction_torque_nm),
    );
    o.one(
        "frictiond_fmep_mean_bar",
        "gauge",
        "Rolling mean FMEP over the valid cycles of the window (bar).",
        stats.map(|s| s.fmep_mean_bar),
    );
    o.one(
        "frictiond_fmep_ci95_bar",
        "gauge",
        "Half-width of the 95 % confidence interval of the rolling mean FMEP (bar).",
        stats.map(|s| s.fmep_ci95_bar),
    );
    o.one(
        "frictiond_friction_torque_mean_newton_metres",
        "gauge",
        "Rolling mean friction torque (N m).",
        stats.map(|s| s.friction_torque_mean_nm),
    );
}

/// A fired engine's latest burn, per cylinder, and the stability of its IMEP. A motored
/// engine's results have none of these, so its page of metrics lacks the families.
fn combustion_families(o: &mut Out, latest: Option<&CycleResult>) {
    let fired = |r: &&CycleResult| {
        r.imep_net_cov_pct.is_some() || r.cylinders.iter().any(|c| c.heat_release_j.is_some())
    };
    let Some(r) = latest.filter(fired) else {
        return;
    };
    type Get = fn(&CylinderResult) -> Option<f64>;
    let per_cylinder: [(&str, &str, Get); 4] = [
        (
            "frictiond_latest_mfb50_deg",
            "Crank angle of 50 % mass fraction burnt in the latest cycle (deg after firing TDC); absent for a misfire.",
            |c| c.mfb50_deg,
        ),
        (
            "frictiond_latest_burn_10_90_deg",
            "Burn duration from 10 to 90 % mass fraction burnt in the latest cycle (deg).",
            |c| c.burn_10_90_deg,
        ),
        (
            "frictiond_latest_heat_release_joules",
            "Net apparent heat released in the latest cycle (J).",
            |c| c.heat_release_j,
        ),
        (
            "frictiond_latest_dpdtheta_max_bar_per_deg",
            "Peak pressure rise rate in the latest cycle (bar/deg).",
            |c| c.dpdtheta_max_bar_per_deg,
        ),
    ];
    for (name, help, get) in per_cylinder {
        o.family(name, "gauge", help);
        for c in &r.cylinders {
            if let Some(v) = get(c).filter(|v| v.is_finite()) {
                o.sample(name, &format!("cylinder=\"{}\"", c.cylinder), v);
            }
        }
    }
    o.one(
        "frictiond_imep_net_cov_percent",
        "gauge",
        "Coefficient of variation of the engine IMEPn over the combustion window (%).",
        r.imep_net_cov_pct,
    );
    o.one(
        "frictiond_imep_net_lnv_percent",
        "gauge",
        "Lowest normalized value of the engine IMEPn over the combustion window (%).",
        r.imep_net_lnv_pct,
    );
}
