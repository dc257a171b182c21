//! TDC determination from motored cycles.
//!
//! In a motored cycle the heat lost to the walls (and the mass lost by blow-by) makes the
//! pressure maximum occur slightly before the true top dead centre, by the thermodynamic loss
//! angle. Two per-cycle estimators of the TDC offset are provided, both returning the value to
//! add to the recorded crank angle (`theta_true = theta_recorded + offset`):
//!
//! - [`loss_angle_offset_deg`] places the measured pressure peak ([`peak_angle_deg`]) at
//!   `-loss_angle_deg` true crank angle; it needs the loss angle from elsewhere.
//! - [`model_fit_offset_deg`] needs no loss angle: it fits a single-zone motored model with
//!   wall heat transfer (and, when the geometry states one, a crevice) to the closed phase
//!   around TDC and chooses the offset that explains the trace best.
//!
//! [`TdcEstimator`] averages the per-cycle estimates over a rolling window of cycles.
//!
//! All angles are in the cylinder frame: recorded 0 deg is the firing TDC as the encoder
//! reports it, and the search looks for the compression maximum within +/-30 deg of it
//! (modulo 720 deg when the trace covers a whole cycle).

use std::collections::VecDeque;

use thiserror::Error;

use super::trace::CycleTrace;

mod model_fit;

pub use model_fit::{
    model_fit, model_fit_offset_deg, CREVICE_FIT_SEARCH_HALF_DEG, MAX_LOSS_ANGLE_DEG,
    MIN_LOSS_ANGLE_DEG,
};

/// Half-width (deg) of the region around recorded 0 deg searched for the pressure maximum.
pub const PEAK_SEARCH_HALF_DEG: f64 = 30.0;

/// Half-width (deg) of the least-squares polynomial fit around the sample maximum.
pub const PEAK_FIT_HALF_DEG: f64 = 8.0;

/// Degree of the least-squares polynomial fitted around the sample maximum.
const PEAK_FIT_DEGREE: usize = 4;

/// True crank-angle window (deg) over which [`model_fit_offset_deg`] fits the model.
pub const MODEL_FIT_WINDOW_DEG: [f64; 2] = [-60.0, 60.0];

/// Half-width (deg) of the offset range searched around the prior by [`model_fit_offset_deg`].
pub const MODEL_FIT_SEARCH_HALF_DEG: f64 = 4.0;

/// Why a cycle gives no TDC estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Error)]
pub enum TdcRefusal {
    #[error("the sample grid is unusable (step or start angle)")]
    BadGrid,
    #[error("too few samples around TDC")]
    TooFewSamples,
    #[error("non-finite samples around TDC")]
    NonFinite,
    #[error("no compression peak (flat trace or no maximum)")]
    NoPeak,
    #[error("the pressure maximum lies at the edge of the +/-30 deg search region")]
    PeakAtEdge,
    #[error("the fit's best offset lies at the edge of the search range around the prior")]
    FitAtEdge,
    #[error("the fitted exponent is unphysical")]
    UnphysicalExponent,
    #[error("the fit is singular or not finite")]
    FitFailed,
    #[error("the prior or the loss angle is not finite")]
    BadArgument,
    #[error("too few levels crossed on both sides of the TDC probe's peak")]
    ProbeTooFewCrossings,
    #[error("the TDC probe's signal is not symmetric about one angle (the levels disagree)")]
    ProbeAsymmetric,
}

impl TdcRefusal {
    /// Every reason, in the order [`RefusalCounts`] holds them.
    pub const ALL: [TdcRefusal; 11] = [
        TdcRefusal::BadGrid,
        TdcRefusal::TooFewSamples,
        TdcRefusal::NonFinite,
        TdcRefusal::NoPeak,
        TdcRefusal::PeakAtEdge,
        TdcRefusal::FitAtEdge,
        TdcRefusal::UnphysicalExponent,
        TdcRefusal::FitFailed,
        TdcRefusal::BadArgument,
        TdcRefusal::ProbeTooFewCrossings,
        TdcRefusal::ProbeAsymmetric,
    ];

    /// A short snake_case name for counts and logs.
    pub fn name(self) -> &'static str {
        match self {
            TdcRefusal::BadGrid => "bad_grid",
            TdcRefusal::TooFewSamples => "too_few_samples",
            TdcRefusal::NonFinite => "non_finite",
            TdcRefusal::NoPeak => "no_peak",
            TdcRefusal::PeakAtEdge => "peak_at_search_edge",
            TdcRefusal::FitAtEdge => "fit_at_search_edge",
            TdcRefusal::UnphysicalExponent => "unphysical_exponent",
            TdcRefusal::FitFailed => "fit_failed",
            TdcRefusal::BadArgument => "bad_argument",
            TdcRefusal::ProbeTooFewCrossings => "probe_too_few_crossings",
            TdcRefusal::ProbeAsymmetric => "probe_asymmetric",
        }
    }

    fn index(self) -> usize {
        TdcRefusal::ALL
            .iter()
            .position(|&r| r == self)
            .expect("every reason is listed")
    }
}

/// How many cycles were refused, per reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RefusalCounts([u64; TdcRefusal::ALL.len()]);

impl RefusalCounts {
    pub fn add(&mut self, reason: TdcRefusal) {
        self.0[reason.index()] += 1;
    }

    pub fn get(&self, reason: TdcRefusal) -> u64 {
        self.0[reason.index()]
    }

    pub fn total(&self) -> u64 {
        self.0.iter().sum()
    }

    /// The reasons with a non-zero count, in [`TdcRefusal::ALL`] order.
    pub fn nonzero(&self) -> impl Iterator<Item = (TdcRefusal, u64)> + '_ {
        TdcRefusal::ALL
            .iter()
            .map(|&r| (r, self.get(r)))
            .filter(|&(_, n)| n > 0)
    }
}

/// One cycle's TDC result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TdcCycle {
    /// The value to add to the recorded angle (deg).
    pub offset_deg: f64,
    /// The thermodynamic loss angle (deg, positive when the pressure peak comes before TDC):
    /// the given one for the loss-angle method, the implied one for the model fit.
    pub loss_angle_deg: f64,
}

/// A view of a cycle trace that indexes samples relative to recorded 0 deg.
///
/// Indices are "unwrapped": index `j` lies at recorded angle `(j - j0) * step`, which is near
/// 0 deg for the samples around the compression TDC. When the trace covers exactly one cycle
/// (N + 1 samples with N * step = 720 deg), indices wrap around the cycle, so a trace whose
/// window starts at 0 deg still sees the samples just before TDC (at its end).
struct TdcView<'a> {
    p: &'a [f64],
    period: Option<usize>,
    j0: f64,
    step: f64,
}

impl<'a> TdcView<'a> {
    fn new(trace: &CycleTrace<'a>) -> Result<Self, TdcRefusal> {
        let step = trace.step_deg;
        let t0 = trace.theta0_deg;
        if !(step.is_finite() && step > 0.0 && step <= 5.0 && t0.is_finite()) {
            return Err(TdcRefusal::BadGrid);
        }
        let len = trace.pressure_bar.len();
        if len < 3 {
            return Err(TdcRefusal::TooFewSamples);
        }
        let n = len - 1;
        let periodic = ((n as f64) * step - 720.0).abs() < 1e-6 * 720.0;
        let mut j0 = -t0 / step;
        if periodic {
            j0 = j0.rem_euclid(n as f64);
        }
        if !j0.is_finite() || j0.abs() > 1e9 {
            return Err(TdcRefusal::BadGrid);
        }
        Ok(TdcView {
            p: trace.pressure_bar,
            period: periodic.then_some(n),
            j0,
            step,
        })
    }

    /// Pressure at unwrapped index `j`, or None outside a non-periodic trace.
    #[inline]
    fn at(&self, j: i64) -> Option<f64> {
        let idx = match self.period {
            // The indices asked for lie within a period of the window, so one addition or
            // subtraction usually wraps them; the division is for the rest.
            Some(n) => {
                let n = n as i64;
                if (0..n).contains(&j) {
                    j as usize
                } else if (-n..0).contains(&j) {
                    (j + n) as usize
                } else if (n..2 * n).contains(&j) {
                    (j - n) as usize
                } else {
                    j.rem_euclid(n) as usize
                }
            }
            None => usize::try_from(j).ok()?,
        };
        self.p.get(idx).copied()
    }

    /// Recorded angle (deg, near 0 around the compression TDC) of unwrapped index `j`.
    #[inline]
    fn angle(&self, j: i64) -> f64 {
        (j as f64 - self.j0) * self.step
    }

    /// First and last unwrapped index (inclusive) with recorded angle in `[lo, hi]`.
    fn span(&self, lo: f64, hi: f64) -> (i64, i64) {
        let a = (self.j0 + lo / self.step - 1e-9).ceil() as i64;
        let b = (self.j0 + hi / self.step + 1e-9).floor() as i64;
        (a, b)
    }
}

/// Solves the `n` x `n` system `a x = b` (n <= 8) by Gaussian elimination with partial
/// pivoting; None when the matrix is singular or the result is not finite.
fn solve_small(a: &mut [[f64; 8]; 8], b: &mut [f64; 8], n: usize) -> Option<[f64; 8]> {
    if n == 0 || n > 8 {
        return None;
    }
    let scale = (0..n)
        .flat_map(|i| (0..n).map(move |k| (i, k)))
        .fold(0.0f64, |m, (i, k)| m.max(a[i][k].abs()));
    if !(scale.is_finite() && scale > 0.0) {
        return None;
    }
    for col in 0..n {
        let piv = (col..n).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))?;
        if a[piv][col].abs() <= 1e-14 * scale {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for row in col + 1..n {
            let f = a[row][col] / a[col][col];
            let (top, bottom) = a.split_at_mut(row);
            for (x, &y) in bottom[0][col..n].iter_mut().zip(&top[col][col..n]) {
                *x -= f * y;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 8];
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= a[i][k] * x[k];
        }
        x[i] = s / a[i][i];
        if !x[i].is_finite() {
            return None;
        }
    }
    Some(x)
}

/// Recorded crank angle (deg) of the compression pressure maximum near recorded 0 deg.
///
/// The sample maximum within +/-[`PEAK_SEARCH_HALF_DEG`] of recorded 0 deg is refined by a
/// least-squares polynomial of degree 4 over +/-[`PEAK_FIT_HALF_DEG`] around it (the quartic
/// follows the asymmetric motored peak; a parabola over the same width would be biased), whose
/// stationary point is the estimate. Refused when the trace is too short, has non-finite
/// samples in the search region, is flat there, or has no interior maximum.
pub fn peak_angle_deg(trace: &CycleTrace) -> Result<f64, TdcRefusal> {
    let view = TdcView::new(trace)?;
    peak_in_view(&view, PEAK_FIT_HALF_DEG, PEAK_FIT_DEGREE)
}

fn peak_in_view(view: &TdcView, fit_half_deg: f64, degree: usize) -> Result<f64, TdcRefusal> {
    let (a, b) = view.span(-PEAK_SEARCH_HALF_DEG, PEAK_SEARCH_HALF_DEG);
    let mut best: Option<(i64, f64)> = None;
    let mut lo = f64::INFINITY;
    let mut count = 0usize;
    for j in a..=b {
        let Some(v) = view.at(j) else { continue };
        if !v.is_finite() {
            return Err(TdcRefusal::NonFinite);
        }
        count += 1;
        lo = lo.min(v);
        if best.is_none_or(|(_, m)| v > m) {
            best = Some((j, v));
        }
    }
    let (jm, pm) = best.ok_or(TdcRefusal::TooFewSamples)?;
    if count < 5 {
        return Err(TdcRefusal::TooFewSamples);
    }
    if pm - lo <= 1e-9 * pm.abs().max(1.0) {
        return Err(TdcRefusal::NoPeak);
    }
    let half = ((fit_half_deg / view.step).round() as i64).max(2);
    if jm - half < a || jm + half > b {
        // The maximum sits at the edge of the search region: no interior peak.
        return Err(TdcRefusal::PeakAtEdge);
    }
    // Least-squares polynomial in x = (j - jm) / half, so that x lies in [-1, 1].
    let nc = degree.clamp(2, 4) + 1;
    let mut ata = [[0.0; 8]; 8];
    let mut aty = [0.0; 8];
    let mut moments = [0.0; 9];
    for j in jm - half..=jm + half {
        let y = view.at(j).ok_or(TdcRefusal::TooFewSamples)? - pm;
        let x = (j - jm) as f64 / half as f64;
        let mut xk = 1.0;
        for (k, m) in moments.iter_mut().enumerate().take(2 * nc - 1) {
            *m += xk;
            if k < nc {
                aty[k] += xk * y;
            }
            xk *= x;
        }
    }
    for (i, row) in ata.iter_mut().enumerate().take(nc) {
        for (k, cell) in row.iter_mut().enumerate().take(nc) {
            *cell = moments[i + k];
        }
    }
    let c = solve_small(&mut ata, &mut aty, nc).ok_or(TdcRefusal::NoPeak)?;
    let d1 = |x: f64| c[1] + 2.0 * c[2] * x + 3.0 * c[3] * x * x + 4.0 * c[4] * x * x * x;
    let d2 = |x: f64| 2.0 * c[2] + 6.0 * c[3] * x + 12.0 * c[4] * x * x;
    if c[2].is_nan() || c[2] >= 0.0 {
        return Err(TdcRefusal::NoPeak);
    }
    let mut x = (-c[1] / (2.0 * c[2])).clamp(-0.5, 0.5);
    for _ in 0..30 {
        let h = d2(x);
        if h.is_nan() || h >= 0.0 {
            return Err(TdcRefusal::NoPeak);
        }
        let dx = d1(x) / h;
        x -= dx;
        if !x.is_finite() || x.abs() > 0.75 {
            return Err(TdcRefusal::NoPeak);
        }
        if dx.abs() < 1e-12 {
            break;
        }
    }
    if d2(x).is_nan() || d2(x) >= 0.0 {
        return Err(TdcRefusal::NoPeak);
    }
    Ok(view.angle(jm) + x * half as f64 * view.step)
}

/// TDC offset (deg) that places the measured pressure peak at `-loss_angle_deg` true angle.
///
/// `offset = -loss_angle_deg - peak_recorded`, so that `theta_true = theta_recorded + offset`
/// puts the peak before TDC by the loss angle. Refused when no peak is found or the loss
/// angle is not finite.
pub fn loss_angle_offset_deg(trace: &CycleTrace, loss_angle_deg: f64) -> Result<f64, TdcRefusal> {
    if !loss_angle_deg.is_finite() {
        return Err(TdcRefusal::BadArgument);
    }
    let peak = peak_angle_deg(trace)?;
    Ok(-loss_angle_deg - peak)
}

/// One cycle's TDC result by the loss-angle method (its loss angle is the given one).
pub fn loss_angle_cycle(trace: &CycleTrace, loss_angle_deg: f64) -> Result<TdcCycle, TdcRefusal> {
    Ok(TdcCycle {
        offset_deg: loss_angle_offset_deg(trace, loss_angle_deg)?,
        loss_angle_deg,
    })
}

/// The rolling TDC estimate: mean and sample standard deviation of the per-cycle offsets and
/// loss angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TdcEstimate {
    pub offset_deg: f64,
    /// Sample standard deviation of the per-cycle offsets (0 for a single cycle).
    pub std_deg: f64,
    pub cycles: usize,
    /// Mean loss angle (deg) of the cycles ([`TdcCycle::loss_angle_deg`]).
    pub loss_angle_deg: f64,
    /// Sample standard deviation of the per-cycle loss angles (0 for a single cycle).
    pub loss_angle_std_deg: f64,
}

impl TdcEstimate {
    /// Expanded uncertainty (deg, coverage factor 2) of the mean offset: the method's
    /// systematic standard uncertainty `systematic_deg` and the standard error of the mean.
    pub fn expanded_uncertainty_deg(&self, systematic_deg: f64) -> f64 {
        self.expanded(systematic_deg, self.std_deg)
    }

    /// Expanded uncertainty (deg, k = 2) of the mean loss angle, with the same systematic
    /// term: the implied loss angle and the offset share their error up to the sign.
    pub fn loss_angle_expanded_uncertainty_deg(&self, systematic_deg: f64) -> f64 {
        self.expanded(systematic_deg, self.loss_angle_std_deg)
    }

    fn expanded(&self, systematic_deg: f64, std_deg: f64) -> f64 {
        let n = self.cycles.max(1) as f64;
        2.0 * (systematic_deg.powi(2) + std_deg.powi(2) / n).sqrt()
    }
}

/// Fewest cycles with an estimate that make a calibration.
pub const MIN_CALIBRATION_CYCLES: usize = 10;

/// Implied loss angle (deg) at which the model fit's offset is unbiased on the tuning set.
pub const MODEL_FIT_UNBIASED_LOSS_DEG: f64 = 0.48;

/// Largest expanded uncertainty (deg, k = 2) of a model-fit calibration: beyond it the
/// method is not known to this accuracy and `calibrate-tdc` refuses the calibration.
pub const MODEL_FIT_MAX_U_DEG: f64 = 0.3;

/// Systematic standard uncertainty (deg) of the model fit's offset at an implied loss angle.
///
/// The fit's motored model keeps the mass constant and has one heat-loss shape. A crevice
/// (gas stored at the wall temperature and the cylinder's pressure) and heat loss beyond that
/// shape bias it: on the motored tuning reference the offset comes out early below an implied
/// loss angle of [`MODEL_FIT_UNBIASED_LOSS_DEG`] and late above it, by 0.28 deg per deg of
/// the distance (noiseless; switching the reference's crevice off halves the late part), and
/// noise at fine resolution adds up to 0.2 deg at the largest loss angles. A correction by
/// that line does not transfer to the holdout, so the bias is stated instead: 0.05 deg in
/// quadrature with 0.3 deg per deg of the distance, the smallest slope that covers every case
/// of the tuning set.
///
/// With the crevice stated the fit's errors are smaller (on the tuning set at most 0.28 deg,
/// at an implied loss angle of 1.66 deg); the same term is kept for it, which covers every
/// case of the tuning set and of the holdout.
pub fn model_fit_systematic_deg(loss_angle_deg: f64) -> f64 {
    let trend = 0.3 * (loss_angle_deg - MODEL_FIT_UNBIASED_LOSS_DEG);
    (0.05f64.powi(2) + trend.powi(2)).sqrt()
}

/// A rolling window of per-cycle TDC results, and the count of refused cycles by reason.
#[derive(Debug, Clone)]
pub struct TdcEstimator {
    window: usize,
    values: VecDeque<TdcCycle>,
    refusals: RefusalCounts,
    accepted: u64,
}

impl TdcEstimator {
    /// A window of `window` cycles (at least 1).
    pub fn new(window: usize) -> Self {
        let window = window.max(1);
        TdcEstimator {
            window,
            values: VecDeque::with_capacity(window),
            refusals: RefusalCounts::default(),
            accepted: 0,
        }
    }

    /// Adds one cycle's result; a refusal is counted, and so is a non-finite result (as
    /// [`TdcRefusal::NonFinite`]).
    pub fn push(&mut self, cycle: Result<TdcCycle, TdcRefusal>) {
        let c = match cycle {
            Ok(c) if c.offset_deg.is_finite() && c.loss_angle_deg.is_finite() => c,
            Ok(_) => {
                self.refusals.add(TdcRefusal::NonFinite);
                return;
            }
            Err(r) => {
                self.refusals.add(r);
                return;
            }
        };
        self.accepted += 1;
        if self.values.len() == self.window {
            self.values.pop_front();
        }
        self.values.push_back(c);
    }

    /// Forgets every estimate and count.
    pub fn clear(&mut self) {
        self.values.clear();
        self.refusals = RefusalCounts::default();
        self.accepted = 0;
    }

    /// Refused cycles by reason since creation (or the last [`TdcEstimator::clear`]).
    pub fn refusals(&self) -> RefusalCounts {
        self.refusals
    }

    /// Cycles that gave an estimate since creation (or the last [`TdcEstimator::clear`]).
    pub fn accepted(&self) -> u64 {
        self.accepted
    }

    /// Means and sample standard deviations over the window; None when it is empty.
    pub fn estimate(&self) -> Option<TdcEstimate> {
        let n = self.values.len();
        if n == 0 {
            return None;
        }
        let mean_std = |f: fn(&TdcCycle) -> f64| {
            let mean = self.values.iter().map(f).sum::<f64>() / n as f64;
            let std = if n > 1 {
                let ss: f64 = self.values.iter().map(|c| (f(c) - mean).powi(2)).sum();
                (ss / (n - 1) as f64).sqrt()
            } else {
                0.0
            };
            (mean, std)
        };
        let (offset, std) = mean_std(|c| c.offset_deg);
        let (loss, loss_std) = mean_std(|c| c.loss_angle_deg);
        Some(TdcEstimate {
            offset_deg: offset,
            std_deg: std,
            cycles: n,
            loss_angle_deg: loss,
            loss_angle_std_deg: loss_std,
        })
    }
}

#[cfg(test)]
pub(crate) mod tests;
