//! The model fit: a single-zone motored model with wall heat transfer (and a crevice, when
//! the engine states one) fitted to the closed phase around TDC at trial offsets; the offset
//! that explains the trace best is the estimate, and the loss angle it implies comes with it.

use super::{
    peak_in_view, TdcCycle, TdcRefusal, TdcView, MODEL_FIT_SEARCH_HALF_DEG, MODEL_FIT_WINDOW_DEG,
    PEAK_FIT_DEGREE, PEAK_FIT_HALF_DEG,
};
use crate::core::kinematics::Geometry;
use crate::core::trace::CycleTrace;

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
/// implies: the true angle before TDC of the measured pressure peak ([`super::peak_angle_deg`]), so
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
