//! TDC from a capacitive TDC probe (`tdc.method = "probe"`, a channel of kind `tdc_probe`).
//!
//! A capacitive TDC sensor (such as Kistler 2629) sits in a glow-plug or injector bore; its
//! signal is a function of the piston's distance to the sensor face alone. As the piston passes
//! top dead centre it approaches and recedes through the same positions, so the signal crosses
//! every level near its peak twice, at two crank angles of equal piston position. Without a
//! piston-pin offset those two angles lie symmetrically about TDC; with one, the slider-crank
//! geometry says exactly where the midpoint of an equal-position pair of a given width lies, and
//! the estimator corrects for it. No model of the sensor's transfer curve is needed: any
//! signal that is a monotone function of the piston position on each side of TDC gives the same
//! crossings.
//!
//! # Sign conventions
//! - `tdc_offset_deg` (the result) is added to the recorded crank angle to give the true one:
//!   `theta_true = theta_recorded + tdc_offset_deg`.
//! - `tdc.probe_offset_deg` is the probe's angle offset from its calibration sheet: the true TDC
//!   lies `probe_offset_deg` after the TDC the probe indicates, `theta_tdc = theta_probe +
//!   probe_offset_deg` (both in the same angle scale). A probe whose signal peaks 0.1 deg before
//!   the true TDC has `probe_offset_deg = +0.1`.
//!
//! So when the probe's symmetry axis lies at recorded angle `theta_s`, the true TDC lies at
//! recorded `theta_s + probe_offset_deg` and `tdc_offset_deg = -(theta_s + probe_offset_deg)`.
//!
//! # Per cycle
//! The signal's peak is searched within +/-[`SEARCH_HALF_DEG`] of where the prior (static)
//! offset puts TDC; at each of the levels [`LEVELS`] (fractions of the peak over the lowest
//! sample within +/-[`ANALYSIS_HALF_DEG`] of the peak) the rising and the falling crossing are
//! located by a straight-line least-squares fit over +/-[`CROSSING_FIT_HALF_DEG`] around the
//! bracketing samples; each level gives an offset, and the cycle's offset is their mean. The
//! signal repeats at the gas-exchange TDC, so the TDC nearest the middle of the cycle window is
//! used (the firing TDC for the default window start of -360 deg).

use super::kinematics::Geometry;
use super::spec::{ChannelKind, CoreSpec, TdcSpec};
use super::tdc::{TdcCycle, TdcEstimate, TdcEstimator, TdcRefusal};

/// Half-width (deg) of the region around the expected TDC searched for the probe's peak.
pub const SEARCH_HALF_DEG: f64 = 30.0;

/// Half-width (deg) around the peak that the crossings and the signal's low level are taken
/// from.
pub const ANALYSIS_HALF_DEG: f64 = 40.0;

/// Half-width (deg) of the straight-line fit that locates one crossing. Both crossings of a
/// level are fitted over the same span, so the curvature's bias of the line moves them by the
/// same angle in opposite directions and leaves their midpoint alone.
pub const CROSSING_FIT_HALF_DEG: f64 = 1.0;

/// The levels, as fractions of the signal's rise from its low level to its peak. They stay
/// clear of the flat top (where noise moves a crossing most) and of the slow tails.
pub const LEVELS: [f64; 13] = [
    0.25, 0.30, 0.35, 0.40, 0.45, 0.50, 0.55, 0.60, 0.65, 0.70, 0.75, 0.80, 0.85,
];

/// Fewest levels with both crossings for a cycle to give an estimate.
const MIN_LEVELS: usize = 5;

/// The peak must stand this many noise standard deviations above the low level.
const MIN_SNR: f64 = 20.0;

/// Largest standard deviation (deg) of the offsets of the single levels: a signal that is not a
/// function of the piston position (interference, a loose connector) is refused.
const MAX_LEVEL_SPREAD_DEG: f64 = 0.5;

/// One cycle window of a probe channel on the recorded angle grid: sample j lies at recorded
/// angle `theta0_deg + j * step_deg` in the probe cylinder's frame.
#[derive(Debug, Clone, Copy)]
pub struct ProbeWindow<'a> {
    pub theta0_deg: f64,
    pub step_deg: f64,
    pub signal_v: &'a [f64],
}

/// Why a probe cycle gave no estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ProbeRefusal {
    #[error("the probe window has non-finite or missing samples")]
    NonFinite,
    #[error("the probe window does not reach +/-{ANALYSIS_HALF_DEG} deg around a TDC")]
    Window,
    #[error("the probe signal's maximum lies at the edge of the search range")]
    PeakAtEdge,
    #[error("the probe signal has no peak above its noise")]
    NoSignal,
    #[error("too few levels crossed on both sides of the probe's peak")]
    TooFewCrossings,
    #[error("the probe signal is not symmetric about one angle (the levels disagree)")]
    Asymmetric,
}

/// The probe's reasons among the reasons a TDC method refuses a cycle, so that every method's
/// refusals are counted alike.
impl From<ProbeRefusal> for TdcRefusal {
    fn from(r: ProbeRefusal) -> TdcRefusal {
        match r {
            ProbeRefusal::NonFinite => TdcRefusal::NonFinite,
            ProbeRefusal::Window => TdcRefusal::TooFewSamples,
            ProbeRefusal::PeakAtEdge => TdcRefusal::PeakAtEdge,
            ProbeRefusal::NoSignal => TdcRefusal::NoPeak,
            ProbeRefusal::TooFewCrossings => TdcRefusal::ProbeTooFewCrossings,
            ProbeRefusal::Asymmetric => TdcRefusal::ProbeAsymmetric,
        }
    }
}

/// The TDC offset (deg, `theta_true = theta_recorded + offset`) that one cycle of the probe
/// signal gives; `prior_deg` (the static offset) says where to search, `probe_offset_deg` is
/// the calibration sheet's offset.
pub fn probe_tdc_offset_deg(
    w: &ProbeWindow,
    geometry: &Geometry,
    prior_deg: f64,
    probe_offset_deg: f64,
) -> Result<f64, ProbeRefusal> {
    let step = w.step_deg;
    let s = w.signal_v;
    if !(step.is_finite() && step > 0.0 && step <= 2.0 && w.theta0_deg.is_finite()) {
        return Err(ProbeRefusal::Window);
    }
    let len = s.len();
    if len < 3 {
        return Err(ProbeRefusal::Window);
    }
    let angle = |j: usize| w.theta0_deg + j as f64 * step;
    let index = |theta: f64| (theta - w.theta0_deg) / step;
    // The TDC nearest the middle of the window; the signal repeats every 360 deg.
    let mid = angle(0) + 0.5 * (len - 1) as f64 * step;
    let tdc_rec = 360.0 * (mid / 360.0).round();
    let expected = tdc_rec - prior_deg;
    let lo_f = index(expected - SEARCH_HALF_DEG - ANALYSIS_HALF_DEG).ceil();
    let hi_f = index(expected + SEARCH_HALF_DEG + ANALYSIS_HALF_DEG).floor();
    if lo_f < 0.0 || hi_f > (len - 1) as f64 {
        return Err(ProbeRefusal::Window);
    }
    let (lo, hi) = (lo_f as usize, hi_f as usize);
    if s[lo..=hi].iter().any(|x| !x.is_finite()) {
        return Err(ProbeRefusal::NonFinite);
    }
    // The peak of a three-sample mean, so that one noisy sample does not decide it.
    let a = index(expected - SEARCH_HALF_DEG).ceil() as usize;
    let b = index(expected + SEARCH_HALF_DEG).floor() as usize;
    let smooth = |j: usize| (s[j - 1] + s[j] + s[j + 1]) / 3.0;
    let peak = (a.max(lo + 1)..=b.min(hi - 1))
        .max_by(|&x, &y| smooth(x).total_cmp(&smooth(y)))
        .ok_or(ProbeRefusal::Window)?;
    let half = (ANALYSIS_HALF_DEG / step).floor() as usize;
    let (wa, wb) = (peak - half.min(peak - lo), (peak + half).min(hi));
    let top = smooth(peak);
    let low = s[wa..=wb].iter().copied().fold(f64::INFINITY, f64::min);
    let rise = top - low;
    // Noise from the second differences: for white noise their variance is 6 sigma^2, and
    // the signal's own curvature at these resolutions adds little.
    let d2: Vec<f64> = (wa + 1..wb)
        .map(|j| s[j - 1] - 2.0 * s[j] + s[j + 1])
        .collect();
    let sigma = median_abs(&d2) * 1.4826 / 6f64.sqrt();
    if !(rise > 0.0 && rise > MIN_SNR * sigma) {
        return Err(ProbeRefusal::NoSignal);
    }
    if peak <= a || peak >= b {
        return Err(ProbeRefusal::PeakAtEdge);
    }
    let fit_half = ((CROSSING_FIT_HALF_DEG / step).round() as usize).max(1);
    let mut offsets = Vec::with_capacity(LEVELS.len());
    for f in LEVELS {
        let level = low + f * rise;
        // Walk outwards from the peak to the first sample below the level on each side.
        let Some(jl) = (wa..peak).rev().find(|&j| s[j] < level) else {
            continue;
        };
        let Some(jr) = (peak + 1..=wb).find(|&j| s[j] < level) else {
            continue;
        };
        // Rising: between jl and jl + 1; falling: between jr - 1 and jr.
        let (Some(x1), Some(x2)) = (
            crossing(s, jl, fit_half, level, wa, wb),
            crossing(s, jr - 1, fit_half, level, wa, wb),
        ) else {
            continue;
        };
        let (t1, t2) = (w.theta0_deg + x1 * step, w.theta0_deg + x2 * step);
        let width = t2 - t1;
        if width.is_nan() || width <= 0.0 {
            continue;
        }
        // Recorded midpoint m; true angles t + d; the probe's angle t + d + probe offset; the
        // pair is then an equal-position pair whose midpoint lies at `pin_bias`.
        let m = 0.5 * (t1 + t2) - tdc_rec;
        offsets.push(pin_bias_deg(geometry, width) - m - probe_offset_deg);
    }
    if offsets.len() < MIN_LEVELS {
        return Err(ProbeRefusal::TooFewCrossings);
    }
    let n = offsets.len() as f64;
    let mean = offsets.iter().sum::<f64>() / n;
    let spread = (offsets.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    if spread.is_nan() || spread > MAX_LEVEL_SPREAD_DEG {
        return Err(ProbeRefusal::Asymmetric);
    }
    Ok(mean)
}

/// The median of the absolute values (0 for none).
fn median_abs(x: &[f64]) -> f64 {
    let mut v: Vec<f64> = x.iter().map(|a| a.abs()).collect();
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

/// The fractional sample index where the signal crosses `level` between samples `j` and
/// `j + 1`: a least-squares line over `half` samples either side of the bracket (within
/// `[lo, hi]`), solved for the level.
fn crossing(s: &[f64], j: usize, half: usize, level: f64, lo: usize, hi: usize) -> Option<f64> {
    let a = j.checked_sub(half - 1)?.max(lo);
    let b = (j + half).min(hi);
    if b <= a {
        return None;
    }
    // Centred abscissa for a well-conditioned fit.
    let c = 0.5 * (a + b) as f64;
    let (mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0);
    let n = (b - a + 1) as f64;
    for (k, &y) in s.iter().enumerate().take(b + 1).skip(a) {
        let x = k as f64 - c;
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
    }
    let den = n * sxx - sx * sx;
    if den.abs() < 1e-12 {
        return None;
    }
    let slope = (n * sxy - sx * sy) / den;
    let icept = (sy - slope * sx) / n;
    if slope == 0.0 {
        return None;
    }
    let x = c + (level - icept) / slope;
    // A crossing that the line puts outside the fitted span is noise, not a crossing.
    (x >= a as f64 - 0.5 && x <= b as f64 + 0.5 && x.is_finite()).then_some(x)
}

/// True crank angle (deg from TDC) of the midpoint of the two angles `width_deg` apart at
/// which the piston stands at the same position: 0 without a piston-pin offset.
pub fn pin_bias_deg(geometry: &Geometry, width_deg: f64) -> f64 {
    if geometry.pin_offset_m() == 0.0 {
        return 0.0;
    }
    // The left angle a in [-width, 0] with V(a) = V(a + width); V falls towards TDC and rises
    // after it, so V(a) - V(a + width) goes from positive to negative.
    let h = |a: f64| geometry.volume_m3(a) - geometry.volume_m3(a + width_deg);
    let (mut lo, mut hi) = (-width_deg, 0.0);
    if !(h(lo) > 0.0 && h(hi) < 0.0) {
        return 0.0;
    }
    for _ in 0..60 {
        let m = 0.5 * (lo + hi);
        if h(m) > 0.0 {
            lo = m;
        } else {
            hi = m;
        }
    }
    0.5 * (lo + hi) + 0.5 * width_deg
}

/// One probe: its cylinder (index), its channel and the rolling window of its estimates.
#[derive(Debug, Clone)]
struct Probe {
    cylinder: usize,
    channel: usize,
    estimator: TdcEstimator,
}

/// The probe method's state in the core: one estimator per probe cylinder.
///
/// A cylinder with its own probe uses its own estimate. Every other cylinder follows the
/// lowest-numbered probe cylinder: the encoder's error is the same for the whole crankshaft,
/// so its offset is the probe cylinder's plus the difference of their static offsets
/// (`tdc.offset_deg[k] - tdc.offset_deg[probe]`), which is zero for a scalar static offset and
/// carries a measured throw-to-throw deviation when the offsets are given per cylinder.
#[derive(Debug, Clone)]
pub struct ProbeTdc {
    probes: Vec<Probe>,
}

impl ProbeTdc {
    /// The probes of `config` (its `tdc_probe` channels, in cylinder order); None when there is
    /// none (validation refuses `tdc.method = "probe"` then).
    pub fn new(spec: &CoreSpec) -> Option<ProbeTdc> {
        let mut probes: Vec<Probe> = (1..=spec.engine.cylinders)
            .filter_map(|k| {
                spec.channel_of(ChannelKind::TdcProbe, Some(k))
                    .map(|ch| Probe {
                        cylinder: k as usize - 1,
                        channel: ch as usize,
                        estimator: TdcEstimator::new(spec.tdc.window_cycles as usize),
                    })
            })
            .collect();
        probes.sort_by_key(|p| p.cylinder);
        (!probes.is_empty()).then_some(ProbeTdc { probes })
    }

    /// The probe channels and their cylinders (index), for the core to gather windows.
    pub fn channels(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.probes.iter().map(|p| (p.cylinder, p.channel))
    }

    /// Adds one cycle of the probe of cylinder `k` (index); returns why it gave no estimate.
    pub fn push(
        &mut self,
        k: usize,
        w: &ProbeWindow,
        geometry: &Geometry,
        tdc: &TdcSpec,
    ) -> Result<(), ProbeRefusal> {
        let Some(p) = self.probes.iter_mut().find(|p| p.cylinder == k) else {
            return Ok(());
        };
        let r = probe_tdc_offset_deg(w, geometry, tdc.offset_deg[k], tdc.probe_offset_deg);
        // The probe measures no loss angle: the configured one stands with its estimates.
        p.estimator.push(
            r.map(|offset_deg| TdcCycle {
                offset_deg,
                loss_angle_deg: tdc.loss_angle_deg,
            })
            .map_err(TdcRefusal::from),
        );
        r.map(|_| ())
    }

    /// The estimator that gives cylinder `k` (index) its offset, and the shift (deg) to add to
    /// its offsets: its own probe's (no shift), or the lead probe cylinder's moved by the
    /// difference of the static offsets.
    pub fn estimator(&self, k: usize, tdc: &TdcSpec) -> (&TdcEstimator, f64) {
        match self.probes.iter().find(|p| p.cylinder == k) {
            Some(p) => (&p.estimator, 0.0),
            None => {
                let lead = &self.probes[0];
                (
                    &lead.estimator,
                    tdc.offset_deg[k] - tdc.offset_deg[lead.cylinder],
                )
            }
        }
    }

    /// The rolling offset of cylinder `k` (index): its own probe's, or the lead probe
    /// cylinder's moved by the difference of the static offsets; None before any estimate.
    pub fn offset(&self, k: usize, tdc: &TdcSpec) -> Option<TdcEstimate> {
        let (estimator, shift) = self.estimator(k, tdc);
        let mut e = estimator.estimate()?;
        e.offset_deg += shift;
        Some(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic normal source (splitmix64 with Box-Muller), apart from the simulator's.
    struct Normal(u64);
    impl Normal {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn next(&mut self) -> f64 {
            let u1 = self.uniform().max(1e-300);
            let u2 = self.uniform();
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        }
    }

    fn geometry(pin_mm: f64) -> Geometry {
        Geometry::new(86.0, 86.0, 145.0, pin_mm, 16.5).unwrap()
    }

    /// A probe window whose signal is `shape(true angle + probe offset)`, the true angle being
    /// the recorded one plus `tdc_offset`.
    fn window(
        step: f64,
        theta0: f64,
        tdc_offset: f64,
        probe_offset: f64,
        shape: impl Fn(f64) -> f64,
        noise_v: f64,
        seed: u64,
    ) -> Vec<f64> {
        let n = (720.0 / step).round() as usize;
        let mut rng = Normal(seed);
        (0..=n)
            .map(|j| {
                let rec = theta0 + j as f64 * step;
                shape(rec + tdc_offset + probe_offset) + noise_v * rng.next()
            })
            .collect()
    }

    /// A Lorentzian-like bump: symmetric, and no slider-crank in it.
    fn bump(theta: f64) -> f64 {
        let x = theta.rem_euclid(360.0);
        let x = if x > 180.0 { x - 360.0 } else { x };
        0.3 + 4.0 / (1.0 + (x / 9.0).powi(2))
    }

    #[test]
    fn symmetric_bump_gives_its_axis() {
        for &(step, offset, probe) in &[
            (0.5, 0.93, 0.0),
            (0.5, -0.41, 0.12),
            (0.1, 0.2, -0.3),
            (1.0, 0.37, 0.05),
        ] {
            let s = window(step, -360.0, offset, probe, bump, 0.0, 1);
            let w = ProbeWindow {
                theta0_deg: -360.0,
                step_deg: step,
                signal_v: &s,
            };
            let got = probe_tdc_offset_deg(&w, &geometry(0.0), 0.0, probe).unwrap();
            println!("step {step}: error {:+.2e} deg", got - offset);
            assert!(
                (got - offset).abs() < 2e-3,
                "step {step}: {got} vs {offset}"
            );
        }
    }

    #[test]
    fn window_starting_at_tdc_uses_the_gas_exchange_tdc() {
        let s = window(0.5, 0.0, 0.6, 0.0, bump, 0.0, 1);
        let w = ProbeWindow {
            theta0_deg: 0.0,
            step_deg: 0.5,
            signal_v: &s,
        };
        let got = probe_tdc_offset_deg(&w, &geometry(0.0), 0.0, 0.0).unwrap();
        assert!((got - 0.6).abs() < 2e-3, "{got}");
    }

    #[test]
    fn noise_averages_out_over_the_window() {
        let mut est = TdcEstimator::new(100);
        for seed in 0..100 {
            let s = window(0.5, -360.0, 0.25, 0.1, bump, 0.01, seed + 7);
            let w = ProbeWindow {
                theta0_deg: -360.0,
                step_deg: 0.5,
                signal_v: &s,
            };
            est.push(
                probe_tdc_offset_deg(&w, &geometry(0.0), 0.0, 0.1)
                    .map(|offset_deg| TdcCycle {
                        offset_deg,
                        loss_angle_deg: 0.0,
                    })
                    .map_err(TdcRefusal::from),
            );
        }
        let e = est.estimate().unwrap();
        assert_eq!(e.cycles, 100);
        assert!((e.offset_deg - 0.25).abs() < 0.005, "{e:?}");
        assert!(e.std_deg > 0.0 && e.std_deg < 0.05, "{e:?}");
    }

    /// With a piston-pin offset the equal-position pairs are not symmetric about TDC; the
    /// signal here is a function of the volume, which the estimator never sees.
    #[test]
    fn pin_offset_is_corrected_from_the_geometry() {
        let g = geometry(5.0);
        let shape = |theta: f64| {
            let gap_mm = 1.0 + (g.volume_m3(theta) - g.clearance_m3()) / g.piston_area_m2() * 1e3;
            5.0 * 1.5 / (gap_mm + 0.5)
        };
        let s = window(0.5, -360.0, 0.4, 0.0, shape, 0.0, 1);
        let w = ProbeWindow {
            theta0_deg: -360.0,
            step_deg: 0.5,
            signal_v: &s,
        };
        let got = probe_tdc_offset_deg(&w, &g, 0.0, 0.0).unwrap();
        println!("pin offset 5 mm: error {:+.2e} deg", got - 0.4);
        assert!((got - 0.4).abs() < 1e-3, "{got}");
        // Without the correction the answer would be off by more than that.
        let bias = pin_bias_deg(&g, 20.0);
        assert!(bias.abs() > 3e-3, "{bias}");
        assert_eq!(pin_bias_deg(&geometry(0.0), 20.0), 0.0);
    }

    #[test]
    fn bad_windows_are_refused_with_a_reason() {
        let g = geometry(0.0);
        let flat = vec![1.0; 1441];
        let w = |s: &[f64]| {
            probe_tdc_offset_deg(
                &ProbeWindow {
                    theta0_deg: -360.0,
                    step_deg: 0.5,
                    signal_v: s,
                },
                &g,
                0.0,
                0.0,
            )
        };
        assert_eq!(w(&flat), Err(ProbeRefusal::NoSignal));
        let mut nan = window(0.5, -360.0, 0.0, 0.0, bump, 0.0, 1);
        nan[720] = f64::NAN;
        assert_eq!(w(&nan), Err(ProbeRefusal::NonFinite));
        // A peak 40 deg away from where the prior says TDC is.
        let far = window(0.5, -360.0, 40.0, 0.0, bump, 0.0, 1);
        assert_eq!(w(&far), Err(ProbeRefusal::PeakAtEdge));
        let short = window(0.5, -360.0, 0.0, 0.0, bump, 0.0, 1);
        assert_eq!(w(&short[..700]), Err(ProbeRefusal::Window));
        // A sawtooth (a slow rise, a sudden fall) is no function of the piston position.
        let ramp: Vec<f64> = (0..1441)
            .map(|j| {
                if (650..=720).contains(&j) {
                    (j - 650) as f64 * 0.1
                } else {
                    0.0
                }
            })
            .collect();
        assert_eq!(w(&ramp), Err(ProbeRefusal::Asymmetric));
    }
}
