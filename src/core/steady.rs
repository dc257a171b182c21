//! Whether the operating point is steady: speed, peak pressure and the temperatures have
//! each stayed within a band over the last cycles.
//!
//! A band is the full width (highest minus lowest) that a quantity may span over the window
//! of `steady.cycles` cycles. A cycle without a value for a quantity (no speed, no pmax, a
//! temperature channel missing) makes the window unsteady until it has left the window, so a
//! sensor dropout never passes for a steady point. An invalid cycle does the same: a window
//! that holds one is not steady, so the page never shows STEADY over numbers that the core
//! does not vouch for, and no steady point is taken from them. The intake pressure is looked at when the
//! engine has an intake (manifold) pressure channel, that is when a cycle in the window has it:
//! on a strip-down stage without pistons, where the peak pressure is the crankcase's, it is
//! what tells load steps apart.

use std::collections::VecDeque;

use crate::result::CycleResult;

/// The bands of `[steady]`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SteadyBands {
    /// Cycles in the window.
    #[serde(default = "default_cycles")]
    pub cycles: u32,
    /// Widest span of the cycle-mean speed over the window (rpm).
    #[serde(default = "default_speed_band")]
    pub speed_band_rpm: f64,
    /// Widest span of the cycle's peak pressure over the window (bar).
    #[serde(default = "default_pmax_band")]
    pub pmax_band_bar: f64,
    /// Widest span of the cycle-mean intake pressure over the window (bar).
    #[serde(default = "default_intake_band")]
    pub intake_pressure_band_bar: f64,
    /// Widest span of each temperature channel over the window (C).
    #[serde(default = "default_temperature_band")]
    pub temperature_band_c: f64,
}

fn default_cycles() -> u32 {
    50
}
fn default_speed_band() -> f64 {
    10.0
}
fn default_pmax_band() -> f64 {
    2.0
}
fn default_intake_band() -> f64 {
    0.05
}
fn default_temperature_band() -> f64 {
    1.0
}

impl Default for SteadyBands {
    fn default() -> Self {
        SteadyBands {
            cycles: default_cycles(),
            speed_band_rpm: default_speed_band(),
            pmax_band_bar: default_pmax_band(),
            intake_pressure_band_bar: default_intake_band(),
            temperature_band_c: default_temperature_band(),
        }
    }
}

/// The verdict over the current window.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Steadiness {
    pub steady: bool,
    /// Cycles in the window so far (at most `steady.cycles`).
    pub cycles: u32,
    /// Span of each quantity over the window; `null` when a cycle lacked it.
    pub speed_span_rpm: Option<f64>,
    pub pmax_span_bar: Option<f64>,
    /// `null` also when the engine has no intake pressure channel.
    #[serde(default)]
    pub intake_pressure_span_bar: Option<f64>,
    /// The widest span over the temperature channels (C).
    pub temperature_span_c: Option<f64>,
    /// Why the point is not steady, in words; empty when it is.
    pub reasons: Vec<String>,
}

/// The quantities of one cycle that steadiness looks at.
#[derive(Debug, Clone)]
struct Point {
    valid: bool,
    speed_rpm: Option<f64>,
    pmax_bar: Option<f64>,
    intake_pressure_bar: Option<f64>,
    /// (index into `SteadyDetector::names`, value), in the order of the names.
    temperatures_c: Vec<(usize, f64)>,
}

impl Point {
    fn temperature(&self, name: usize) -> Option<f64> {
        self.temperatures_c
            .iter()
            .find(|&&(n, _)| n == name)
            .map(|&(_, v)| v)
    }
}

/// The window of the last cycles and the verdict over it.
#[derive(Debug, Clone)]
pub struct SteadyDetector {
    bands: SteadyBands,
    window: VecDeque<Point>,
    /// Every temperature channel name seen, each once: a cycle refers to them by index, so
    /// that a cycle in the window costs no string of its own.
    names: Vec<String>,
}

impl SteadyDetector {
    pub fn new(bands: SteadyBands) -> Self {
        SteadyDetector {
            window: VecDeque::with_capacity(bands.cycles as usize + 1),
            bands,
            names: Vec::new(),
        }
    }

    /// Adds a cycle; the oldest leaves the window once it is full.
    pub fn push(&mut self, r: &CycleResult) {
        let mut temperatures_c = Vec::with_capacity(r.temperatures_c.len());
        for (name, &v) in &r.temperatures_c {
            let i = match self.names.iter().position(|n| n == name) {
                Some(i) => i,
                None => {
                    self.names.push(name.clone());
                    self.names.len() - 1
                }
            };
            temperatures_c.push((i, v));
        }
        let point = Point {
            valid: r.valid,
            speed_rpm: r.speed_rpm,
            pmax_bar: r.pmax_bar,
            intake_pressure_bar: r.intake_pressure_bar,
            temperatures_c,
        };
        if self.window.len() >= self.bands.cycles.max(1) as usize {
            // The leaving cycle's storage is reused for the new one.
            self.window.pop_front();
        }
        self.window.push_back(point);
    }

    /// The temperature channels of the cycles in the window, in the order of their names.
    fn window_names(&self) -> Vec<usize> {
        let mut ids: Vec<usize> = Vec::new();
        for p in &self.window {
            for &(i, _) in &p.temperatures_c {
                if !ids.contains(&i) {
                    ids.push(i);
                }
            }
        }
        ids.sort_by(|&a, &b| self.names[a].cmp(&self.names[b]));
        ids
    }

    /// The spans over the window, the cycles in it and how many of them are invalid.
    fn spans(&self) -> Spans<'_> {
        let mut temperature: Option<f64> = Some(0.0);
        let mut widest = "";
        for id in self.window_names() {
            let name = self.names[id].as_str();
            let s = span(self.window.iter().map(|p| p.temperature(id)));
            // The first channel missing in the window is the one named; otherwise the widest.
            temperature = match (temperature, s) {
                (Some(t), Some(s)) if s > t => {
                    widest = name;
                    Some(s)
                }
                (Some(t), Some(_)) => Some(t),
                (Some(_), None) => {
                    widest = name;
                    None
                }
                (None, _) => None,
            };
        }
        Spans {
            cycles: self.window.len() as u32,
            invalid: self.window.iter().filter(|p| !p.valid).count(),
            speed: span(self.window.iter().map(|p| p.speed_rpm)),
            pmax: span(self.window.iter().map(|p| p.pmax_bar)),
            has_intake: self.window.iter().any(|p| p.intake_pressure_bar.is_some()),
            intake: span(self.window.iter().map(|p| p.intake_pressure_bar)),
            temperature,
            widest,
        }
    }

    /// Whether the window is steady: [`SteadyDetector::steadiness`]'s `steady`, without its
    /// words (the operating-point detector asks every cycle).
    pub fn is_steady(&self) -> bool {
        let b = &self.bands;
        let s = self.spans();
        let within = |s: Option<f64>, band: f64| matches!(s, Some(s) if s <= band);
        s.cycles >= b.cycles
            && s.invalid == 0
            && within(s.speed, b.speed_band_rpm)
            && within(s.pmax, b.pmax_band_bar)
            && (!s.has_intake || within(s.intake, b.intake_pressure_band_bar))
            && within(s.temperature, b.temperature_band_c)
    }

    /// The verdict over the window now.
    pub fn steadiness(&self) -> Steadiness {
        let b = &self.bands;
        let s = self.spans();
        let n = s.cycles;
        let mut reasons = Vec::new();
        if n < b.cycles {
            reasons.push(format!("{n} of {} cycles seen", b.cycles));
        }
        if s.invalid > 0 {
            reasons.push(format!("{} invalid cycles in the window", s.invalid));
        }
        check(&mut reasons, "speed", s.speed, b.speed_band_rpm, "rpm");
        check(
            &mut reasons,
            "peak pressure",
            s.pmax,
            b.pmax_band_bar,
            "bar",
        );
        if s.has_intake {
            check(
                &mut reasons,
                "intake pressure",
                s.intake,
                b.intake_pressure_band_bar,
                "bar",
            );
        }
        let what = if s.widest.is_empty() {
            "temperature".to_string()
        } else {
            format!("temperature {}", s.widest)
        };
        check(
            &mut reasons,
            &what,
            s.temperature,
            b.temperature_band_c,
            "C",
        );
        Steadiness {
            steady: reasons.is_empty(),
            cycles: n,
            speed_span_rpm: s.speed,
            pmax_span_bar: s.pmax,
            intake_pressure_span_bar: s.intake,
            temperature_span_c: s.temperature,
            reasons,
        }
    }
}

/// What the verdict is made of: the window's spans and counts.
struct Spans<'a> {
    cycles: u32,
    invalid: usize,
    speed: Option<f64>,
    pmax: Option<f64>,
    has_intake: bool,
    intake: Option<f64>,
    /// The widest temperature span, or None when a channel is missing in the window.
    temperature: Option<f64>,
    /// The channel `temperature` names: the widest, or the first one missing.
    widest: &'a str,
}

/// Highest minus lowest; `None` if any value is missing or there are none.
fn span(values: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let (mut lo, mut hi, mut any) = (f64::INFINITY, f64::NEG_INFINITY, false);
    for v in values {
        let v = v.filter(|v| v.is_finite())?;
        lo = lo.min(v);
        hi = hi.max(v);
        any = true;
    }
    any.then_some(hi - lo)
}

fn check(reasons: &mut Vec<String>, what: &str, span: Option<f64>, band: f64, unit: &str) {
    match span {
        None => reasons.push(format!("{what} missing in the window")),
        Some(s) if s > band => reasons.push(format!(
            "{what} moved {s:.2} {unit} (band {band:.2} {unit})"
        )),
        Some(_) => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cycle(speed: f64, pmax: Option<f64>, oil: f64) -> CycleResult {
        let mut r: CycleResult = serde_json::from_str(
            r#"{"cycle":0,"t_end_ns":0,"speed_rpm":null,"speed_min_rpm":null,"speed_max_rpm":null,
            "valid":true,"flags":[],"imep_net_bar":null,"imep_gross_bar":null,"pmep_bar":null,
            "bmep_bar":null,"fmep_bar":null,"torque_nm":null,"friction_torque_nm":null,
            "friction_power_kw":null,"pmax_bar":null,"tdc_sensitivity_bar_per_deg":null,
            "cylinders":[],"temperatures_c":{},"stats":null}"#,
        )
        .unwrap();
        r.speed_rpm = Some(speed);
        r.pmax_bar = pmax;
        r.temperatures_c.insert("oil_supply".into(), oil);
        r
    }

    fn bands() -> SteadyBands {
        SteadyBands {
            cycles: 10,
            ..SteadyBands::default()
        }
    }

    #[test]
    fn the_quick_verdict_is_the_worded_one() {
        let mut d = SteadyDetector::new(bands());
        let mut state = 7u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) % 100
        };
        let (mut steady, mut unsteady) = (0, 0);
        for i in 0..2000 {
            let mut c = cycle(2000.0 + (next() % 4) as f64, Some(40.0), 90.0);
            match next() {
                0..=2 => c.valid = false,
                3..=5 => c.pmax_bar = None,
                6..=8 => c.speed_rpm = Some(2100.0),
                9..=11 => c.intake_pressure_bar = Some(1.0 + (next() % 2) as f64 * 0.1),
                12..=14 => {
                    c.temperatures_c.remove("oil_supply");
                }
                15..=17 => {
                    c.temperatures_c
                        .insert(format!("coolant_{}", i % 3), 80.0 + (next() % 3) as f64);
                }
                18 => {
                    c.temperatures_c.insert("oil_supply".into(), f64::NAN);
                }
                _ => {}
            }
            d.push(&c);
            let worded = d.steadiness().steady;
            assert_eq!(d.is_steady(), worded, "cycle {i}: {:?}", d.steadiness());
            if worded {
                steady += 1
            } else {
                unsteady += 1
            }
        }
        assert!(
            steady > 50 && unsteady > 50,
            "{steady} steady, {unsteady} not"
        );
    }

    #[test]
    fn steady_after_a_full_window_inside_the_bands() {
        let mut d = SteadyDetector::new(bands());
        for i in 0..9 {
            d.push(&cycle(2000.0 + (i % 3) as f64, Some(40.0), 90.0));
            assert!(!d.steadiness().steady, "only {} cycles", i + 1);
        }
        d.push(&cycle(2000.0, Some(40.5), 90.2));
        let s = d.steadiness();
        assert!(s.steady, "{s:?}");
        assert_eq!(s.cycles, 10);
        assert_eq!(s.speed_span_rpm, Some(2.0));
        assert!((s.temperature_span_c.unwrap() - 0.2).abs() < 1e-9);
    }

    #[test]
    fn a_ramp_or_a_missing_value_is_unsteady_until_it_leaves_the_window() {
        let mut d = SteadyDetector::new(bands());
        for i in 0..10 {
            d.push(&cycle(1500.0 + 5.0 * i as f64, Some(40.0), 90.0));
        }
        let s = d.steadiness();
        assert!(!s.steady);
        assert_eq!(s.reasons, vec!["speed moved 45.00 rpm (band 10.00 rpm)"]);
        d.push(&cycle(1545.0, None, 90.0));
        for _ in 0..9 {
            d.push(&cycle(1545.0, Some(40.0), 90.0));
        }
        assert!(d
            .steadiness()
            .reasons
            .contains(&"peak pressure missing in the window".to_string()));
        d.push(&cycle(1545.0, Some(40.0), 90.0));
        assert!(d.steadiness().steady, "{:?}", d.steadiness());
        // A second thermocouple that only the last cycle has, while the oil moves a little:
        // the reason names the missing channel, not the widest one.
        let mut r = cycle(1545.0, Some(40.0), 90.3);
        r.temperatures_c.insert("zz_exhaust".into(), 300.0);
        d.push(&r);
        assert_eq!(
            d.steadiness().reasons,
            vec!["temperature zz_exhaust missing in the window"]
        );
        for _ in 0..10 {
            d.push(&cycle(1545.0, Some(40.0), 90.0));
        }
        // The oil warms up by 3 C over the window: unsteady, and the reason names it.
        for i in 0..10 {
            d.push(&cycle(1545.0, Some(40.0), 90.0 + 0.3 * i as f64));
        }
        let s = d.steadiness();
        assert_eq!(
            s.reasons,
            vec!["temperature oil_supply moved 2.70 C (band 1.00 C)"]
        );
    }

    #[test]
    fn an_intake_pressure_step_is_unsteady_and_no_intake_channel_is_no_reason() {
        let mut d = SteadyDetector::new(bands());
        for _ in 0..10 {
            d.push(&cycle(2000.0, Some(2.0), 90.0));
        }
        let s = d.steadiness();
        assert!(s.steady && s.intake_pressure_span_bar.is_none(), "{s:?}");
        // Stage 0: the peak pressure is the crankcase's, the intake pressure steps.
        for i in 0..10 {
            let mut r = cycle(2000.0, Some(2.0), 90.0);
            r.intake_pressure_bar = Some(if i < 5 { 1.5 } else { 2.5 });
            d.push(&r);
        }
        let s = d.steadiness();
        assert_eq!(
            s.reasons,
            vec!["intake pressure moved 1.00 bar (band 0.05 bar)"]
        );
        for _ in 0..10 {
            let mut r = cycle(2000.0, Some(2.0), 90.0);
            r.intake_pressure_bar = Some(2.52);
            d.push(&r);
        }
        assert!(d.steadiness().steady, "{:?}", d.steadiness());
    }

    #[test]
    fn an_invalid_cycle_is_unsteady_until_it_leaves_the_window() {
        let mut d = SteadyDetector::new(bands());
        for _ in 0..10 {
            d.push(&cycle(2000.0, Some(40.0), 90.0));
        }
        assert!(d.steadiness().steady);
        // Values inside every band, but the core does not vouch for them.
        let mut r = cycle(2000.0, Some(40.0), 90.0);
        r.valid = false;
        d.push(&r);
        for i in 0..10 {
            let s = d.steadiness();
            assert_eq!(s.reasons, vec!["1 invalid cycles in the window"], "{i}");
            d.push(&cycle(2000.0, Some(40.0), 90.0));
        }
        assert!(d.steadiness().steady, "{:?}", d.steadiness());
    }
}
