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

use super::kinematics::Geometry;
use super::trace::CycleTrace;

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

/// Number of unknowns in the linear part of the motored model.
const NP: usize = 6;

/// One evaluation of the motored model at a trial offset.
#[derive(Debug, Clone, Copy)]
struct ModelEval {
    /// Weighted residual sum of squares.
    rss: f64,
    /// Pressure offset (bar) the fit attributes to the trace.
    c_bar: f64,
    /// 1 / (gamma - 1) at the mean state of the window.
    a_mean: f64,
}

/// The closed-phase samples used by the model fit, and the geometry.
struct ModelFit<'a> {
    geometry: &'a Geometry,
    rec_deg: Vec<f64>,
    p_bar: Vec<f64>,
    /// ln(p + c_nl) at each sample, for the `c_nl` the fit was prepared with.
    ln_pp: Vec<f64>,
    c_nl_bar: f64,
    step_deg: f64,
    /// Recorded angle (deg) of the measured pressure maximum: the crevice fills before it and
    /// empties after it.
    peak_deg: f64,
    /// The wetted area per unit of volume, in units of twice the piston area per clearance
    /// volume: the area is `1 + liner V`.
    liner: f64,
}

/// The weighted least-squares problem of one model evaluation, reduced row by row with Givens
/// rotations so that the rows need not be stored.
struct Givens {
    r: [[f64; NP + 1]; NP],
    rss: f64,
}

impl Givens {
    fn new() -> Self {
        Givens {
            r: [[0.0; NP + 1]; NP],
            rss: 0.0,
        }
    }

    /// Adds one row: the `NP` regressors, then the observation.
    fn push(&mut self, mut row: [f64; NP + 1]) {
        let r = &mut self.r;
        for i in 0..NP {
            let b = row[i];
            if b == 0.0 {
                continue;
            }
            let a = r[i][i];
            let rr = (a * a + b * b).sqrt();
            let (c, s) = (a / rr, b / rr);
            for kk in i..=NP {
                let (x, y) = (r[i][kk], row[kk]);
                r[i][kk] = c * x + s * y;
                row[kk] = c * y - s * x;
            }
        }
        self.rss += row[NP] * row[NP];
    }

    /// The coefficients by back substitution (directions the data do not determine get a zero
    /// coefficient); None when the problem is empty or not finite.
    fn solve(&self) -> Option<[f64; NP]> {
        let r = &self.r;
        let dmax = (0..NP).fold(0.0f64, |m, i| m.max(r[i][i].abs()));
        if !(dmax.is_finite() && dmax > 0.0 && self.rss.is_finite()) {
            return None;
        }
        let mut x = [0.0; NP];
        for i in (0..NP).rev() {
            if r[i][i].abs() <= 1e-13 * dmax {
                continue;
            }
            let mut s = r[i][NP];
            for kk in i + 1..NP {
                s -= r[i][kk] * x[kk];
            }
            x[i] = s / r[i][i];
        }
        Some(x)
    }
}

/// The model's outcome from its solved coefficients: the pressure offset from the coefficient
/// of V, (a0 + 1) c, and the window's mean 1 / (gamma - 1). Where the gas departs from the
/// model (a crevice, say) the intercept a0 can come out unphysical; the mean then stands in
/// for it. None when the mean is not positive.
fn model_eval(x: &[f64; NP], rss: f64, pv_mean: f64) -> Option<ModelEval> {
    let a0 = x[0];
    let a_mean = a0 + 2.0 * x[2] * 1e-4 * pv_mean;
    if !(a_mean.is_finite() && a_mean > 0.0) {
        return None;
    }
    let a_c = if a0 > 1.0 && a0 < 5.0 { a0 } else { a_mean };
    Some(ModelEval {
        rss,
        c_bar: x[1] / (a_c + 1.0),
        a_mean,
    })
}

impl ModelFit<'_> {
    /// One sample at trial offset `offset_deg`: the volume (in clearance volumes), the
    /// pressure with the offset `c_nl_bar`, and the wetted area; None where either of the
    /// first two is not positive.
    #[inline]
    fn state(&self, th: f64, p: f64, offset_deg: f64, c_nl_bar: f64) -> Option<(f64, f64, f64)> {
        let v = self.geometry.volume_m3(th + offset_deg) / self.geometry.clearance_m3();
        let pp = p + c_nl_bar;
        if !(pp > 0.0 && v > 0.0) {
            return None;
        }
        Some((v, pp, 1.0 + self.liner * v))
    }

    /// Caches ln(p + c) at every sample for the pressure offset `c_nl_bar`.
    fn prepare(&mut self, c_nl_bar: f64) {
        self.c_nl_bar = c_nl_bar;
        self.ln_pp.clear();
        self.ln_pp
            .extend(self.p_bar.iter().map(|&p| (p + c_nl_bar).ln()));
    }

    /// Fits the linear part of the motored energy balance at trial offset `offset_deg`.
    ///
    /// With `P = p + c`, the closed-phase first law with a linear c_v(T), written with
    /// T proportional to P V, integrates to
    ///
    /// `-int p dV = a0 p V + (a0 + 1) c V + b (P V)^2 + C1 G1 + C2 G2 + K`,
    ///
    /// where `G1 = int A P^0.8 T^0.45 dtheta` and `G2 = int A P^0.8 T^-0.55 dtheta` carry a
    /// Woschni-type wall heat flux `h A (T - T_w)` with `h ~ p^0.8 T^-0.55` (any wall
    /// temperature: `C2 = -C1 T_w`). The unknowns are linear; the model's nonlinear terms use
    /// `c_nl_bar` as the pressure offset (cached logarithms are used when it equals the one
    /// given to [`ModelFit::prepare`]). Rows are weighted by 1/V so that pressure noise
    /// gives equal residual variance. The least-squares problem is solved by Givens rotations
    /// without storing the rows.
    fn eval(&self, offset_deg: f64, c_nl_bar: f64) -> Option<ModelEval> {
        let mut lsq = Givens::new();
        let mut int_pdv = 0.0;
        let mut g1_int = 0.0;
        let mut g2_int = 0.0;
        let mut prev = (0.0, 0.0, 0.0, 0.0);
        let mut pv_sum = 0.0;
        let h = self.step_deg;
        for (k, (&th, &p)) in self.rec_deg.iter().zip(&self.p_bar).enumerate() {
            let (v, pp, area) = self.state(th, p, offset_deg, c_nl_bar)?;
            let pv = pp * v;
            let ln_pp = if c_nl_bar == self.c_nl_bar {
                self.ln_pp[k]
            } else {
                pp.ln()
            };
            let g1 = area * (1.25 * ln_pp + 0.45 * v.ln()).exp();
            let g2 = g1 / pv;
            if k > 0 {
                int_pdv += 0.5 * (p + prev.1) * (v - prev.0);
                g1_int += 0.5 * (g1 + prev.2) * h;
                g2_int += 0.5 * (g2 + prev.3) * h;
            }
            pv_sum += pv;
            prev = (v, p, g1, g2);
            let w = 1.0 / v;
            lsq.push([
                w * p * v,
                w * v,
                w * pv * pv * 1e-4,
                w * g1_int * 1e-4,
                w * g2_int * 1e-2,
                w,
                -w * int_pdv,
            ]);
        }
        let x = lsq.solve()?;
        model_eval(&x, lsq.rss, pv_sum / self.p_bar.len() as f64)
    }

    /// Fits the motored energy balance with a crevice of `fraction` of the clearance volume at
    /// trial offset `offset_deg`.
    ///
    /// The crevice holds `m_cr = p V_cr / (R T_w)` at the cylinder's pressure and the wall
    /// temperature. The cylinder gas's internal energy is still `a0 p V + b (p V)^2` whatever
    /// its mass (it is `m c_v T` and `m R T = p V`), so the crevice enters only through the
    /// enthalpy that its flow carries: gas at the cylinder's temperature T flows in while the
    /// pressure rises (before the measured maximum), gas at the wall temperature flows back
    /// while it falls. With `h - u = R T` that adds
    /// `(a0 + 1) x int phi dp + b x int phi' dp` to the work, where x is the crevice fraction,
    /// `phi = T / T_w` and `phi' = T^2 / T_w` while filling, `phi = 1` and `phi' = T_w` while
    /// emptying (temperatures in the fit's p V units). The known x keeps the problem linear:
    /// the terms join the columns of a0 and b and the observation. The crevice also holds part
    /// of the charge, so the cylinder's gas is hotter for a given p V, by the factor
    /// `1 / (1 - x p / (p V)_w)`, which the heat-loss terms use.
    ///
    /// The wall temperature is taken as the gas temperature at the first sample of the window
    /// (60 deg before TDC): in a motored compression the charge passes the wall temperature
    /// about there. The fit's own ratio of its heat-loss coefficients would do instead, but fed
    /// back into the crevice term it does not converge when the stated crevice is too large.
    /// The heat flux follows Hohenberg's pressure and temperature dependence,
    /// `h ~ p^0.8 T^-0.4`, chosen on the tuning set: with Woschni's `T^-0.55`, which the
    /// crevice-free fit keeps, the crevice-aware fit stays later at the strongest heat loss.
    fn eval_crevice(&self, offset_deg: f64, c_nl_bar: f64, fraction: f64) -> Option<ModelEval> {
        let g = self.geometry;
        let vc = g.clearance_m3();
        let (&th0, &p0) = self.rec_deg.first().zip(self.p_bar.first())?;
        let pv_wall = (p0 + c_nl_bar) * g.volume_m3(th0 + offset_deg) / vc;
        if !(pv_wall.is_finite() && pv_wall > 0.0) {
            return None;
        }
        let mut lsq = Givens::new();
        let (mut int_pdv, mut g1_int, mut g2_int) = (0.0, 0.0, 0.0);
        // The crevice's enthalpy integrals int phi dp and int phi' dp.
        let (mut cr1, mut cr2) = (0.0, 0.0);
        // v, p, g1, g2, phi, phi' and the filling flag of the previous sample.
        let mut prev = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, false);
        let mut pv_sum = 0.0;
        let h = self.step_deg;
        for (k, (&th, &p)) in self.rec_deg.iter().zip(&self.p_bar).enumerate() {
            let (v, pp, area) = self.state(th, p, offset_deg, c_nl_bar)?;
            let pv = pp * v;
            let in_cylinder = 1.0 - fraction * pp / pv_wall;
            if !(in_cylinder.is_finite() && in_cylinder > 0.0) {
                return None;
            }
            let t = pv / in_cylinder;
            let g1 = area * pp.powf(CREVICE_FIT_HEAT_P_EXP) * t.powf(1.0 + CREVICE_FIT_HEAT_T_EXP);
            let g2 = g1 / t;
            let filling = th < self.peak_deg;
            let (phi, phi2) = if filling {
                (t / pv_wall, t * t / pv_wall)
            } else {
                (1.0, pv_wall)
            };
            if k > 0 {
                int_pdv += 0.5 * (p + prev.1) * (v - prev.0);
                g1_int += 0.5 * (g1 + prev.2) * h;
                g2_int += 0.5 * (g2 + prev.3) * h;
                let dp = p - prev.1;
                // The step across the maximum takes the branch of its end.
                let (q, q2) = if filling == prev.6 {
                    (0.5 * (phi + prev.4), 0.5 * (phi2 + prev.5))
                } else {
                    (phi, phi2)
                };
                cr1 += q * dp;
                cr2 += q2 * dp;
            }
            pv_sum += pv;
            prev = (v, p, g1, g2, phi, phi2, filling);
            let w = 1.0 / v;
            lsq.push([
                w * (p * v + fraction * cr1),
                w * v,
                w * (pv * pv + fraction * cr2) * 1e-4,
                w * g1_int * 1e-4,
                w * g2_int * 1e-2,
                w,
                -w * (int_pdv + fraction * cr1),
            ]);
        }
        let x = lsq.solve()?;
        model_eval(&x, lsq.rss, pv_sum / self.p_bar.len() as f64)
    }
}

/// Pressure exponent of the wall heat-transfer coefficient in the crevice-aware fit
/// (Hohenberg's correlation).
const CREVICE_FIT_HEAT_P_EXP: f64 = 0.8;

/// Temperature exponent of the wall heat-transfer coefficient in the crevice-aware fit
/// (Hohenberg's correlation).
const CREVICE_FIT_HEAT_T_EXP: f64 = -0.4;

/// Half-width (deg) of the crevice-aware fit's search around the crevice-free fit's offset.
/// The crevice-aware residual has its own early minimum at strong heat loss, which a search
/// over the whole physical range can land in.
pub const CREVICE_FIT_SEARCH_HALF_DEG: f64 = 1.0;

/// TDC offset (deg) from a least-squares fit of a motored model with wall heat loss.
///
/// No loss angle is needed: the heat loss is part of the model, whose linear parameters
/// (1/(gamma-1) and its temperature slope, the sensor's pressure offset, two heat-loss
/// coefficients that stand for a scale and a wall temperature, an integration constant) are
/// fitted for every trial offset over the true window [`MODEL_FIT_WINDOW_DEG`]; the offset
/// minimises the residual. The search covers `prior_offset_deg` +/-
/// [`MODEL_FIT_SEARCH_HALF_DEG`] (a coarse scan, then parabolic refinement) and the samples
/// are chosen with the prior, so an accurate prior (the static offset) helps. Refused when
/// the trace is unusable, the best offset lies at the edge of the search range or the fitted
/// exponent is unphysical.
///
/// When the geometry states a crevice volume ([`Geometry::with_crevice_volume_cm3`]) the fit
/// then refits, within [`CREVICE_FIT_SEARCH_HALF_DEG`] of that offset, a model that carries
/// the gas the crevice stores: the crevice-free model cannot represent it and comes out late
/// at strong heat loss (its implied loss angle up to a quarter short). The crevice's size is
/// an input because a motored trace cannot tell it from a TDC shift. Without a crevice the
/// result is the crevice-free fit's.
pub fn model_fit_offset_deg(
    trace: &CycleTrace,
    geometry: &Geometry,
    prior_offset_deg: f64,
) -> Result<f64, TdcRefusal> {
    model_fit(trace, geometry, prior_offset_deg).map(|c| c.offset_deg)
}

/// One cycle's TDC offset by the model fit ([`model_fit_offset_deg`]) and the loss angle it
/// implies: the true angle before TDC of the measured pressure peak ([`peak_angle_deg`]), so
/// that the loss-angle method with that loss angle finds the same offset.
pub fn model_fit(
    trace: &CycleTrace,
    geometry: &Geometry,
    prior_offset_deg: f64,
) -> Result<TdcCycle, TdcRefusal> {
    if !(prior_offset_deg.is_finite() && prior_offset_deg.abs() < 180.0) {
        return Err(TdcRefusal::BadArgument);
    }
    let view = TdcView::new(trace)?;
    // The trace must show a compression peak at all.
    let peak_deg = peak_in_view(&view, PEAK_FIT_HALF_DEG, PEAK_FIT_DEGREE)?;
    let (a, b) = view.span(
        MODEL_FIT_WINDOW_DEG[0] - prior_offset_deg,
        MODEL_FIT_WINDOW_DEG[1] - prior_offset_deg,
    );
    let m = usize::try_from(b - a + 1).map_err(|_| TdcRefusal::TooFewSamples)?;
    if m < 40 {
        return Err(TdcRefusal::TooFewSamples);
    }
    let mut rec_deg = Vec::with_capacity(m);
    let mut p_bar = Vec::with_capacity(m);
    for j in a..=b {
        let p = view.at(j).ok_or(TdcRefusal::TooFewSamples)?;
        if !p.is_finite() {
            return Err(TdcRefusal::NonFinite);
        }
        rec_deg.push(view.angle(j));
        p_bar.push(p);
    }
    let mut fit = ModelFit {
        geometry,
        rec_deg,
        p_bar,
        ln_pp: Vec::with_capacity(m),
        c_nl_bar: f64::NAN,
        step_deg: view.step,
        peak_deg,
        liner: 4.0 * geometry.clearance_m3()
            / geometry.bore_m()
            / (2.0 * geometry.piston_area_m2()),
    };
    // The pressure offset used in the nonlinear terms, from two fits at a typical loss angle;
    // it is kept where the offset pressure stays positive (the terms take its logarithm).
    let failed = TdcRefusal::FitFailed;
    let p_min = fit.p_bar.iter().copied().fold(f64::INFINITY, f64::min);
    let keep_positive = |c: f64| c.max(0.5 * p_min.abs() - p_min);
    let start = prior_offset_deg;
    let c0 = keep_positive(fit.eval(start, 0.0).ok_or(failed)?.c_bar);
    let c_nl = keep_positive(fit.eval(start, c0).ok_or(failed)?.c_bar);
    if !c_nl.is_finite() {
        return Err(failed);
    }
    // The offset is searched where the loss angle is physical: heat loss and blow-by put the
    // peak before TDC, by less than MAX_LOSS_ANGLE_DEG, and noise may put it a little after.
    // The fit's residual has a second minimum about 3 deg early when heat loss is strong;
    // this range excludes it. The search must also stay near the prior.
    let lo = (-peak_deg - MAX_LOSS_ANGLE_DEG).max(prior_offset_deg - MODEL_FIT_SEARCH_HALF_DEG);
    let hi =
        (-peak_deg + MIN_LOSS_ANGLE_DEG.abs()).min(prior_offset_deg + MODEL_FIT_SEARCH_HALF_DEG);
    if (hi - lo).is_nan() || hi - lo <= 4.0 * MODEL_FIT_COARSE_DEG {
        return Err(TdcRefusal::FitAtEdge);
    }
    fit.prepare(c_nl);
    let mut est = search_min(|d| fit.eval(d, c_nl).map(|e| e.rss), lo, hi, false)?;
    let fraction = geometry.crevice_m3() / geometry.clearance_m3();
    let check = if fraction > 0.0 {
        // The crevice-aware fit starts from the crevice-free one and searches near it; the
        // pressure offset is refined at each estimate.
        let lo = (est - CREVICE_FIT_SEARCH_HALF_DEG).max(lo);
        let hi = (est + CREVICE_FIT_SEARCH_HALF_DEG).min(hi);
        let mut c = c_nl;
        for _ in 0..2 {
            c = keep_positive(fit.eval_crevice(est, c, fraction).ok_or(failed)?.c_bar);
            est = search_min(
                |d| fit.eval_crevice(d, c, fraction).map(|e| e.rss),
                lo,
                hi,
                true,
            )?;
        }
        fit.eval_crevice(est, c, fraction).ok_or(failed)?
    } else {
        fit.eval(est, c_nl).ok_or(failed)?
    };
    // 1 / (gamma - 1) must be physical (gamma between about 1.2 and 2).
    if !(check.a_mean > 1.0 && check.a_mean < 5.0) {
        return Err(TdcRefusal::UnphysicalExponent);
    }
    Ok(TdcCycle {
        offset_deg: est,
        loss_angle_deg: -(peak_deg + est),
    })
}

/// Step (deg) of the coarse scan of the model fit's residual.
const MODEL_FIT_COARSE_DEG: f64 = 0.25;

/// Largest loss angle (deg) the model fit accepts: the peak at most this far before TDC.
pub const MAX_LOSS_ANGLE_DEG: f64 = 3.0;

/// Smallest loss angle (deg) the model fit accepts: noise may put the peak slightly after TDC.
pub const MIN_LOSS_ANGLE_DEG: f64 = -0.3;

/// Minimum of `f` over `[lo, hi]`: a coarse scan, then two parabolic refinements on shrinking
/// stencils (the residual is a smooth, nearly quadratic function of the offset near its
/// minimum). Refused when the minimum lies at an end of the range, unless `interior` asks for
/// the lowest interior local minimum of the scan in that case (the crevice-aware fit searches
/// a narrow range whose end can lie on the slope towards the early minimum).
fn search_min(
    f: impl Fn(f64) -> Option<f64>,
    lo: f64,
    hi: f64,
    interior: bool,
) -> Result<f64, TdcRefusal> {
    let failed = TdcRefusal::FitFailed;
    let rss = |d: f64| f(d).unwrap_or(f64::INFINITY);
    let n = ((hi - lo) / MODEL_FIT_COARSE_DEG).ceil().max(2.0) as usize;
    let h0 = (hi - lo) / n as f64;
    let coarse: Vec<f64> = (0..=n).map(|k| rss(lo + k as f64 * h0)).collect();
    let (mut i, &fbest) = coarse
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .ok_or(failed)?;
    if !fbest.is_finite() {
        return Err(failed);
    }
    if interior && (i == 0 || i == n) {
        let local = (1..n)
            .filter(|&k| {
                coarse[k].is_finite() && coarse[k] <= coarse[k - 1] && coarse[k] <= coarse[k + 1]
            })
            .min_by(|&a, &b| coarse[a].total_cmp(&coarse[b]));
        if let Some(k) = local {
            i = k;
        }
    }
    if i == 0 || i == n {
        return Err(TdcRefusal::FitAtEdge);
    }
    let centre = lo + i as f64 * h0;
    let mut est = parabola_min(
        centre - h0,
        coarse[i - 1],
        centre,
        coarse[i],
        centre + h0,
        coarse[i + 1],
    )
    .unwrap_or(centre)
    .clamp(centre - h0, centre + h0);
    for h in [0.05, 0.01] {
        let (fa, fm, fb) = (rss(est - h), rss(est), rss(est + h));
        let next = parabola_min(est - h, fa, est, fm, est + h, fb).ok_or(failed)?;
        est = next.clamp(est - 2.0 * h, est + 2.0 * h);
    }
    Ok(est)
}

/// Abscissa of the vertex of the parabola through three points, when it is a minimum.
fn parabola_min(x0: f64, f0: f64, x1: f64, f1: f64, x2: f64, f2: f64) -> Option<f64> {
    let d01 = (f1 - f0) / (x1 - x0);
    let d12 = (f2 - f1) / (x2 - x1);
    let curv = (d12 - d01) / (x2 - x0);
    if curv.is_nan() || curv <= 0.0 {
        return None;
    }
    let v = 0.5 * (x0 + x1) - d01 / (2.0 * curv);
    v.is_finite().then_some(v)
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
