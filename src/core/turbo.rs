//! Turbocharger bearing friction: the analysis of a time-based bench (no crank angle).
//!
//! The bench records time-stamped scalar samples ([`ScalarSample`]) of five channels, by index
//! in [`CHANNELS`]: rotor speed n (rpm), drag torque M_f of the bearing-friction sensor (N mm),
//! oil inlet temperature (C), oil inlet pressure (bar) and thrust load (N). The analysis is
//! pure (no I/O, no clock):
//!
//! ```text
//!  samples ─► fixed windows of `turbo.window_s` (aligned to t = 0): mean n, M_f, oil T, p, F;
//!             P_f = 2 pi n M_f per window
//!          ─► steady: the last `turbo.steady_windows` window means of n and oil T each span
//!             at most `speed_band_rpm` / `temperature_band_c`
//!          ─► a point per run of steady windows: mean ± 95 % interval (Student t over the
//!             window means) of n, M_f, P_f, oil T
//! ```
//!
//! A run starts with the first window of the first steady group and ends with the last
//! steady window; a run shorter than `steady_windows` windows gives no point. Torque samples
//! at or beyond the sensor's range (`torque_range_nmm`) are counted per point
//! (`saturated_samples`) and left in (a saturated point is reported, not hidden).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::core::stats::student_t_975;
use crate::record::ScalarSample;

/// The channels of a turbo bench recording, by index.
pub const CHANNELS: [&str; 5] = [
    "rotor_speed_rpm",
    "drag_torque_nmm",
    "oil_inlet_temperature_c",
    "oil_inlet_pressure_bar",
    "thrust_load_n",
];
pub const CH_SPEED: u16 = 0;
pub const CH_TORQUE: u16 = 1;
pub const CH_OIL_T: u16 = 2;
pub const CH_OIL_P: u16 = 3;
pub const CH_THRUST: u16 = 4;

/// The index of a channel name of [`CHANNELS`].
pub fn channel_index(name: &str) -> Option<u16> {
    CHANNELS.iter().position(|c| *c == name).map(|i| i as u16)
}

/// `[turbo]`: the analysis of a turbocharger bearing-friction bench.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TurboSpec {
    /// Length of the averaging windows (s).
    #[serde(default = "default_window")]
    pub window_s: f64,
    /// Consecutive windows that must lie within the bands for the speed to count as steady.
    #[serde(default = "default_steady_windows")]
    pub steady_windows: u32,
    /// Widest span of the window-mean rotor speed over those windows (rpm).
    #[serde(default = "default_speed_band")]
    pub speed_band_rpm: f64,
    /// Widest span of the window-mean oil inlet temperature (C).
    #[serde(default = "default_temperature_band")]
    pub temperature_band_c: f64,
    /// Measuring range of the drag-torque sensor (N mm).
    #[serde(default = "default_range")]
    pub torque_range_nmm: f64,
}

fn default_window() -> f64 {
    1.0
}
fn default_steady_windows() -> u32 {
    5
}
fn default_speed_band() -> f64 {
    300.0
}
fn default_temperature_band() -> f64 {
    0.5
}
fn default_range() -> f64 {
    100.0
}

impl Default for TurboSpec {
    fn default() -> Self {
        TurboSpec {
            window_s: default_window(),
            steady_windows: default_steady_windows(),
            speed_band_rpm: default_speed_band(),
            temperature_band_c: default_temperature_band(),
            torque_range_nmm: default_range(),
        }
    }
}

/// Checks `[turbo]`; each problem as (key below `turbo.`, message).
pub fn validate(s: &TurboSpec) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut range = |key: &str, v: f64, lo: f64, hi: f64, unit: &str| {
        if !(v.is_finite() && v >= lo && v <= hi) {
            out.push((
                key.to_string(),
                format!("= {v} {unit}: must be between {lo} and {hi} {unit}"),
            ));
        }
    };
    range("window_s", s.window_s, 0.01, 600.0, "s");
    range("speed_band_rpm", s.speed_band_rpm, 0.0, 100_000.0, "rpm");
    range("temperature_band_c", s.temperature_band_c, 0.0, 50.0, "C");
    range(
        "torque_range_nmm",
        s.torque_range_nmm,
        1.0,
        10_000.0,
        "N mm",
    );
    if s.steady_windows < 2 {
        out.push((
            "steady_windows".into(),
            format!("= {}: at least 2 windows", s.steady_windows),
        ));
    }
    out
}

/// Friction power (W) of rotor speed `n_rpm` and drag torque `m_nmm`: P_f = 2 pi n M_f.
pub fn friction_power_w(n_rpm: f64, m_nmm: f64) -> f64 {
    2.0 * std::f64::consts::PI * n_rpm / 60.0 * m_nmm * 1e-3
}

/// One averaging window.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TurboWindow {
    pub t_start_ns: i64,
    pub speed_rpm: f64,
    pub drag_torque_nmm: f64,
    pub friction_power_w: f64,
    pub oil_temperature_c: f64,
    pub oil_pressure_bar: Option<f64>,
    pub thrust_load_n: Option<f64>,
    /// Torque samples at or beyond the sensor range.
    pub saturated: u32,
    /// Whether this window completes a steady group.
    pub steady: bool,
}

/// Mean, 95 % interval of the mean (Student t) and count.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Mci {
    pub mean: f64,
    pub ci95: f64,
    pub n: u32,
}

fn mci(values: impl Iterator<Item = f64>) -> Mci {
    let v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    let n = v.len();
    if n == 0 {
        return Mci {
            mean: f64::NAN,
            ci95: f64::NAN,
            n: 0,
        };
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    let ci95 = if n > 1 {
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        student_t_975(n - 1) * var.sqrt() / (n as f64).sqrt()
    } else {
        f64::NAN
    };
    Mci {
        mean,
        ci95,
        n: n as u32,
    }
}

/// A steady speed step averaged.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TurboPoint {
    pub point: u32,
    pub t_start_ns: i64,
    pub t_end_ns: i64,
    pub windows: u32,
    pub speed_rpm: Mci,
    pub drag_torque_nmm: Mci,
    pub friction_power_w: Mci,
    pub oil_temperature_c: Mci,
    pub oil_pressure_bar: Option<f64>,
    pub thrust_load_n: Option<f64>,
    pub saturated_samples: u32,
}

/// The windows and points of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TurboAnalysis {
    pub windows: Vec<TurboWindow>,
    pub points: Vec<TurboPoint>,
}

#[derive(Default)]
struct WinAcc {
    sums: [f64; 5],
    counts: [u32; 5],
    saturated: u32,
}

/// Analyses the samples of one or more recordings of a bench (any order).
pub fn analyze(samples: &[ScalarSample], spec: &TurboSpec) -> TurboAnalysis {
    let window_ns = (spec.window_s * 1e9).round().max(1.0) as i64;
    let mut acc: BTreeMap<i64, WinAcc> = BTreeMap::new();
    for s in samples {
        let ch = s.channel as usize;
        if ch >= CHANNELS.len() || !s.value.is_finite() {
            continue;
        }
        let w = acc.entry(s.t_ns.div_euclid(window_ns)).or_default();
        w.sums[ch] += s.value;
        w.counts[ch] += 1;
        if s.channel == CH_TORQUE && s.value.abs() >= spec.torque_range_nmm {
            w.saturated += 1;
        }
    }
    let mean = |w: &WinAcc, ch: u16| {
        let c = w.counts[ch as usize];
        (c > 0).then(|| w.sums[ch as usize] / c as f64)
    };
    let mut windows: Vec<TurboWindow> = Vec::new();
    for (k, w) in &acc {
        let (Some(n), Some(m), Some(t)) =
            (mean(w, CH_SPEED), mean(w, CH_TORQUE), mean(w, CH_OIL_T))
        else {
            continue;
        };
        windows.push(TurboWindow {
            t_start_ns: k * window_ns,
            speed_rpm: n,
            drag_torque_nmm: m,
            friction_power_w: friction_power_w(n, m),
            oil_temperature_c: t,
            oil_pressure_bar: mean(w, CH_OIL_P),
            thrust_load_n: mean(w, CH_THRUST),
            saturated: w.saturated,
            steady: false,
        });
    }
    let k = spec.steady_windows.max(2) as usize;
    let span = |v: &[TurboWindow], f: fn(&TurboWindow) -> f64| {
        let hi = v.iter().map(f).fold(f64::MIN, f64::max);
        let lo = v.iter().map(f).fold(f64::MAX, f64::min);
        hi - lo
    };
    for i in (k - 1)..windows.len() {
        let g = &windows[i + 1 - k..=i];
        // The windows of a group must follow each other without a gap.
        let contiguous = g[k - 1].t_start_ns - g[0].t_start_ns == (k as i64 - 1) * window_ns;
        windows[i].steady = contiguous
            && span(g, |w| w.speed_rpm) <= spec.speed_band_rpm
            && span(g, |w| w.oil_temperature_c) <= spec.temperature_band_c;
    }
    let mut points = Vec::new();
    let mut i = 0;
    while i < windows.len() {
        if !windows[i].steady {
            i += 1;
            continue;
        }
        let mut j = i;
        while j + 1 < windows.len()
            && windows[j + 1].steady
            && windows[j + 1].t_start_ns == windows[j].t_start_ns + window_ns
        {
            j += 1;
        }
        let run = &windows[i + 1 - k..=j];
        let opt_mean = |f: fn(&TurboWindow) -> Option<f64>| {
            let v: Vec<f64> = run.iter().filter_map(f).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        points.push(TurboPoint {
            point: points.len() as u32,
            t_start_ns: run[0].t_start_ns,
            t_end_ns: run[run.len() - 1].t_start_ns + window_ns,
            windows: run.len() as u32,
            speed_rpm: mci(run.iter().map(|w| w.speed_rpm)),
            drag_torque_nmm: mci(run.iter().map(|w| w.drag_torque_nmm)),
            friction_power_w: mci(run.iter().map(|w| w.friction_power_w)),
            oil_temperature_c: mci(run.iter().map(|w| w.oil_temperature_c)),
            oil_pressure_bar: opt_mean(|w| w.oil_pressure_bar),
            thrust_load_n: opt_mean(|w| w.thrust_load_n),
            saturated_samples: run.iter().map(|w| w.saturated).sum(),
        });
        i = j + 1;
    }
    TurboAnalysis { windows, points }
}

/// The header of [`table_csv`].
pub const TABLE_HEADER: &str = "oil_temperature_c,speed_rpm,speed_ci95_rpm,drag_torque_nmm,drag_torque_ci95_nmm,friction_power_w,friction_power_ci95_w,oil_temperature_ci95_c,oil_pressure_bar,thrust_load_n,windows,saturated_samples";

/// P_f over speed per oil temperature: one row per point, sorted by the oil temperature
/// (rounded to 1 C) and then by speed.
pub fn table_csv(points: &[TurboPoint]) -> String {
    let mut sorted: Vec<&TurboPoint> = points.iter().collect();
    sorted.sort_by(|a, b| {
        let ta = a.oil_temperature_c.mean.round() as i64;
        let tb = b.oil_temperature_c.mean.round() as i64;
        ta.cmp(&tb)
            .then(a.speed_rpm.mean.total_cmp(&b.speed_rpm.mean))
    });
    let opt = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or_default();
    let mut out = String::from(TABLE_HEADER);
    out.push('\n');
    for p in sorted {
        out.push_str(&format!(
            "{:.2},{:.1},{:.1},{:.4},{:.4},{:.3},{:.3},{:.3},{},{},{},{}\n",
            p.oil_temperature_c.mean,
            p.speed_rpm.mean,
            p.speed_rpm.ci95,
            p.drag_torque_nmm.mean,
            p.drag_torque_nmm.ci95,
            p.friction_power_w.mean,
            p.friction_power_w.ci95,
            p.oil_temperature_c.ci95,
            opt(p.oil_pressure_bar),
            opt(p.thrust_load_n),
            p.windows,
            p.saturated_samples
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(t_ms: i64, ch: u16, v: f64) -> ScalarSample {
        ScalarSample {
            t_ns: t_ms * 1_000_000,
            channel: ch,
            value: v,
        }
    }

    #[test]
    fn two_steps_two_points_none_on_the_ramp() {
        let mut v = Vec::new();
        for ms in (0..40_000).step_by(10) {
            let n = if ms < 15_000 {
                50_000.0
            } else if ms < 20_000 {
                50_000.0 + 10.0 * (ms - 15_000) as f64
            } else {
                100_000.0
            };
            let wiggle = if (ms / 10) % 2 == 0 { 1.0 } else { -1.0 };
            v.push(s(ms, CH_SPEED, n + 20.0 * wiggle));
            v.push(s(ms, CH_TORQUE, n * 1e-4 + 0.1 * wiggle));
            v.push(s(ms, CH_OIL_T, 90.0));
        }
        let a = analyze(&v, &TurboSpec::default());
        assert_eq!(a.points.len(), 2, "{:#?}", a.points);
        let p = &a.points[0];
        assert_eq!((p.t_start_ns, p.windows), (0, 15));
        assert!((p.speed_rpm.mean - 50_000.0).abs() < 1e-6);
        assert!((p.drag_torque_nmm.mean - 5.0).abs() < 1e-9);
        let pf = friction_power_w(50_000.0, 5.0);
        assert!((p.friction_power_w.mean - pf).abs() < 1e-6);
        assert_eq!(a.points[1].t_start_ns, 20_000_000_000);
        let csv = table_csv(&a.points);
        assert!(csv.starts_with(TABLE_HEADER));
        assert_eq!(csv.lines().count(), 3);
    }
}
