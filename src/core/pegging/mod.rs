//! Pegging: the absolute pressure level of one cylinder's cycle.
//!
//! A piezoelectric sensor measures pressure up to an unknown constant. Pegging finds the
//! constant `c` (bar) to *add* to the trace so that it reads absolute pressure. Every window
//! and angle is a *true* crank angle in the cylinder frame (after the TDC offset), resolved
//! through the [`Volumes`] of the trace's sample layout.
//!
//! - `Manifold`: the mean cylinder pressure over the window (around intake BDC) equals the
//!   mean manifold pressure.
//! - `Reference`: the same with an absolute reference sensor.
//! - `Polytropic`: two points on the compression stroke follow `p V^n = const`, with n the
//!   exponent of the isentrope of air between them (or a given n).
//! - `LeastSquares`: `p_i + c = K T_s(V_i) / V_i` over a compression window, with c and K
//!   fitted, where `T_s(V)` is the isentrope of air with a temperature-dependent c_p (see
//!   `least_squares` for the physics).
//! - `Fixed`: the pressure at one angle is a given value.
//!
//! The thermodynamic methods (polytropic and least squares) assume an adiabatic compression.
//! Wall heat transfer, blow-by and the crevice volume bias them by amounts that depend on the
//! wall-to-charge temperature difference, which the pressure trace does not reveal: a free
//! heat-loss term in the fit trades against the offset and multiplies the per-cycle scatter by
//! 20 to 100. Their bias therefore cannot be removed from the cycle; it is stated instead, as
//! a systematic standard uncertainty in every result ([`Peg::u_bar`]).

use thiserror::Error;

use super::spec::Pegging;
use super::trace::{CycleTrace, Volumes};

/// Charge temperature (K) at bottom dead centre that fixes the isentrope of the thermodynamic
/// methods: intake air of 20 to 60 C warmed by the walls during the intake stroke.
pub const CHARGE_T_BDC_K: f64 = 340.0;

/// Smallest ratio of the largest to the smallest volume in a least-squares window. Below it,
/// the offset and the scale of the fit cannot be told apart (a window around BDC).
pub const LEAST_SQUARES_MIN_VOLUME_RATIO: f64 = 1.1;

/// Systematic standard uncertainty (bar) of least-squares pegging with the default window.
///
/// On an independent motored reference (Hohenberg heat transfer at x0.5 to x3, blow-by, a
/// crevice of 2 % of the clearance volume; 800 to 4000 rpm, intake 1 to 3 bar, compression
/// ratio 15 to 22) the bias of the mean over 100 cycles is -18 to +5 mbar with the wall at
/// 420 K and the charge at 330 K, and -140 to +150 mbar over walls of 380 to 460 K and charges
/// of 310 to 350 K: a colder charge or a hotter wall heats the gas early in the window and the
/// offset comes out high. Twice this value covers the bias on at least 95 % of those cases.
pub const LEAST_SQUARES_U_BAR: f64 = 0.05;

/// Systematic standard uncertainty (bar) of two-point polytropic pegging with the exponent of
/// the isentrope of air and the default angles, on the same reference: a bias of -49 to -13
/// mbar at the nominal temperatures, -190 to +90 mbar over the temperature range (a fixed
/// exponent of 1.35 gives +50 to +190 mbar at the nominal temperatures). Twice this value
/// covers at least 95 % of the cases. A given exponent has no stated uncertainty: its bias
/// depends on how far it is from the engine's.
pub const POLYTROPIC_U_BAR: f64 = 0.06;

/// A cycle's pegging: the offset (bar) to add to the trace so that it reads absolute pressure,
/// and its standard uncertainty (bar) where the method has a known one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peg {
    pub offset_bar: f64,
    /// The thermodynamic methods' systematic uncertainty, combined for least squares with the
    /// fit's standard error; `None` for the methods whose accuracy is that of a reference
    /// sensor or a given value, and for a polytropic exponent given in the spec.
    pub u_bar: Option<f64>,
}

/// Why a cycle could not be pegged. Every variant carries the values involved.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PegError {
    #[error("the trace has {trace_len} samples at {trace_step_deg} deg, the volume table {table_len} at {table_step_deg} deg: layouts differ")]
    LayoutMismatch {
        trace_len: usize,
        table_len: usize,
        trace_step_deg: f64,
        table_step_deg: f64,
    },
    #[error("window [{lo_deg}, {hi_deg}] deg must be a rising pair of finite angles")]
    BadWindow { lo_deg: f64, hi_deg: f64 },
    #[error("window [{lo_deg}, {hi_deg}] deg lies (partly) outside the trace, which covers true angles {first_deg} to {last_deg} deg")]
    WindowOutside {
        lo_deg: f64,
        hi_deg: f64,
        first_deg: f64,
        last_deg: f64,
    },
    #[error(
        "window [{lo_deg}, {hi_deg}] deg holds {samples} samples, at least {needed} are needed"
    )]
    TooFewSamples {
        lo_deg: f64,
        hi_deg: f64,
        samples: usize,
        needed: usize,
    },
    #[error("angle {deg} deg lies outside the trace, which covers true angles {first_deg} to {last_deg} deg")]
    AngleOutside {
        deg: f64,
        first_deg: f64,
        last_deg: f64,
    },
    #[error("pegging method `{method}` needs a reference channel, none was given")]
    ReferenceMissing { method: &'static str },
    #[error("the reference channel has {reference_len} samples, the trace {trace_len}")]
    ReferenceLength {
        reference_len: usize,
        trace_len: usize,
    },
    #[error("{channel} sample {index} (true angle {deg} deg) is not finite: {value}")]
    NonFinite {
        channel: &'static str,
        index: usize,
        deg: f64,
        value: f64,
    },
    #[error("polytropic exponent {n} must be finite and positive")]
    BadExponent { n: f64 },
    #[error("fixed pegging needs a finite pressure and angle, got {bar} bar at {deg} deg")]
    BadFixed { bar: f64, deg: f64 },
    #[error("angles {deg1} deg and {deg2} deg have the same volume: the two-point equation has no solution")]
    EqualVolumes { deg1: f64, deg2: f64 },
    #[error("least-squares fit over [{lo_deg}, {hi_deg}] deg failed: {reason}")]
    FitFailed {
        lo_deg: f64,
        hi_deg: f64,
        reason: &'static str,
    },
}

/// The offset (bar) to add to `trace` so that it reads absolute pressure, and its uncertainty.
///
/// `vol` is the volume table of the trace's sample layout at true angles; `reference` is the
/// manifold channel (`Manifold`) or the absolute reference sensor (`Reference`) on the same
/// sample grid as the trace. `Pegging::None` gives 0.
pub fn peg(
    method: &Pegging,
    trace: &CycleTrace,
    vol: &Volumes,
    reference: Option<&[f64]>,
) -> Result<Peg, PegError> {
    let p = trace.pressure_bar;
    let same_step = (trace.step_deg - vol.step_deg).abs() <= 1e-9 * vol.step_deg.abs();
    if p.len() != vol.len() || !same_step || vol.is_empty() {
        return Err(PegError::LayoutMismatch {
            trace_len: p.len(),
            table_len: vol.len(),
            trace_step_deg: trace.step_deg,
            table_step_deg: vol.step_deg,
        });
    }
    let plain = |offset_bar| Peg {
        offset_bar,
        u_bar: None,
    };
    match method {
        Pegging::None => Ok(plain(0.0)),
        Pegging::Manifold { window_deg } => {
            mean_difference(p, vol, *window_deg, reference, "manifold").map(plain)
        }
        Pegging::Reference { window_deg, .. } => {
            mean_difference(p, vol, *window_deg, reference, "reference").map(plain)
        }
        Pegging::Polytropic { angles_deg, n } => {
            let offset_bar = polytropic(p, vol, *angles_deg, *n)?;
            Ok(Peg {
                offset_bar,
                u_bar: n.is_none().then_some(POLYTROPIC_U_BAR),
            })
        }
        Pegging::LeastSquares { window_deg } => {
            let (offset_bar, se_bar) = least_squares(p, vol, *window_deg)?;
            Ok(Peg {
                offset_bar,
                u_bar: Some(LEAST_SQUARES_U_BAR.hypot(se_bar)),
            })
        }
        Pegging::Fixed { bar, deg } => {
            if !(bar.is_finite() && deg.is_finite()) {
                return Err(PegError::BadFixed {
                    bar: *bar,
                    deg: *deg,
                });
            }
            let (pf, _) = at_angle(p, vol, *deg)?;
            Ok(plain(bar - pf))
        }
    }
}

/// True angles of the first and last sample of the table.
fn span(vol: &Volumes) -> (f64, f64) {
    (vol.angle_deg(0), vol.angle_deg(vol.len().saturating_sub(1)))
}

/// The sample range of a window that must lie inside the trace.
fn window_range(
    vol: &Volumes,
    window_deg: [f64; 2],
    needed: usize,
) -> Result<std::ops::Range<usize>, PegError> {
    let [lo, hi] = window_deg;
    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
        return Err(PegError::BadWindow {
            lo_deg: lo,
            hi_deg: hi,
        });
    }
    let (first, last) = span(vol);
    let tol = 1e-9 * vol.step_deg.abs();
    if lo < first - tol || hi > last + tol {
        return Err(PegError::WindowOutside {
            lo_deg: lo,
            hi_deg: hi,
            first_deg: first,
            last_deg: last,
        });
    }
    let r = vol.range(window_deg);
    if r.len() < needed {
        return Err(PegError::TooFewSamples {
            lo_deg: lo,
            hi_deg: hi,
            samples: r.len(),
            needed,
        });
    }
    Ok(r)
}

/// Checks that a sample is finite.
fn finite(channel: &'static str, vol: &Volumes, index: usize, value: f64) -> Result<f64, PegError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(PegError::NonFinite {
            channel,
            index,
            deg: vol.angle_deg(index),
            value,
        })
    }
}

/// mean(reference) - mean(p) over the window.
fn mean_difference(
    p: &[f64],
    vol: &Volumes,
    window_deg: [f64; 2],
    reference: Option<&[f64]>,
    method: &'static str,
) -> Result<f64, PegError> {
    let reference = reference.ok_or(PegError::ReferenceMissing { method })?;
    if reference.len() != p.len() {
        return Err(PegError::ReferenceLength {
            reference_len: reference.len(),
            trace_len: p.len(),
        });
    }
    let r = window_range(vol, window_deg, 1)?;
    let n = r.len() as f64;
    let mut sum = 0.0;
    for i in r {
        let pr = finite(method, vol, i, reference[i])?;
        let pc = finite("cylinder pressure", vol, i, p[i])?;
        sum += pr - pc;
    }
    Ok(sum / n)
}

/// Pressure (linear between samples) and volume (cubic Hermite from V and dV/dtheta) at an
/// exact true angle.
fn at_angle(p: &[f64], vol: &Volumes, deg: f64) -> Result<(f64, f64), PegError> {
    let (first, last) = span(vol);
    let outside = PegError::AngleOutside {
        deg,
        first_deg: first,
        last_deg: last,
    };
    if !deg.is_finite() {
        return Err(outside);
    }
    let x = (deg - vol.theta0_true_deg) / vol.step_deg;
    let n = vol.len();
    let tol = 1e-9;
    if !(x >= -tol && x <= (n - 1) as f64 + tol) {
        return Err(outside);
    }
    let k = (x.floor().max(0.0) as usize).min(n.saturating_sub(2));
    if n < 2 {
        let p0 = finite("cylinder pressure", vol, 0, p[0])?;
        return Ok((p0, vol.v(0)));
    }
    let f = (x - k as f64).clamp(0.0, 1.0);
    let p0 = finite("cylinder pressure", vol, k, p[k])?;
    let p1 = finite("cylinder pressure", vol, k + 1, p[k + 1])?;
    let h = vol.step_deg;
    let (v0, v1) = (vol.v(k), vol.v(k + 1));
    let (d0, d1) = (vol.dv(k) * h, vol.dv(k + 1) * h);
    let f2 = f * f;
    let f3 = f2 * f;
    let v = (2.0 * f3 - 3.0 * f2 + 1.0) * v0
        + (f3 - 2.0 * f2 + f) * d0
        + (-2.0 * f3 + 3.0 * f2) * v1
        + (f3 - f2) * d1;
    Ok((p0 + f * (p1 - p0), v))
}

/// The largest finite volume of the table: BDC, where the isentrope starts.
fn bdc_volume(vol: &Volumes) -> f64 {
    (0..vol.len())
        .map(|j| vol.v(j))
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
}

/// Two-point pegging: (p1 + c) V1^n = (p2 + c) V2^n, with n given or, when `None`, the
/// exponent of the isentrope of air from V1 to V2 (the isentrope through
/// [`CHARGE_T_BDC_K`] at BDC): n = 1 + ln(T2 / T1) / ln(V1 / V2).
fn polytropic(
    p: &[f64],
    vol: &Volumes,
    angles_deg: [f64; 2],
    n: Option<f64>,
) -> Result<f64, PegError> {
    let (p1, v1) = at_angle(p, vol, angles_deg[0])?;
    let (p2, v2) = at_angle(p, vol, angles_deg[1])?;
    let n = n.unwrap_or_else(|| {
        let t1 = isentrope_step(CHARGE_T_BDC_K, (v1 / bdc_volume(vol)).ln());
        let t2 = isentrope_step(t1, (v2 / v1).ln());
        1.0 + (t2 / t1).ln() / (v1 / v2).ln()
    });
    if !(n.is_finite() && n > 0.0) {
        return Err(PegError::BadExponent { n });
    }
    let (w1, w2) = (v1.powf(n), v2.powf(n));
    let den = w1 - w2;
    if den.is_nan() || den.abs() <= 1e-9 * w1.abs().max(w2.abs()) {
        return Err(PegError::EqualVolumes {
            deg1: angles_deg[0],
            deg2: angles_deg[1],
        });
    }
    let c = (p2 * w2 - p1 * w1) / den;
    if c.is_finite() {
        Ok(c)
    } else {
        Err(PegError::EqualVolumes {
            deg1: angles_deg[0],
            deg2: angles_deg[1],
        })
    }
}

/// Gas constant of air (J/(kg K)).
const R_AIR: f64 = 287.05;

/// Isobaric specific heat of dry air (J/(kg K)): a cubic fitted to the tabulated values of
/// Incropera and DeWitt (Table A.4, 250 to 1000 K), within 1 J/(kg K) there.
fn cp_air(t_k: f64) -> f64 {
    let x = t_k.clamp(200.0, 1500.0) * 1e-3;
    let [a0, a1, a2, a3] = CP_AIR;
    a0 + x * (a1 + x * (a2 + a3 * x))
}

/// Coefficients of c_p of air (J/(kg K)) in powers of T / 1000 K.
const CP_AIR: [f64; 4] = [1050.66, -364.48, 838.85, -384.83];

/// dT/d(ln V) on the isentrope of air.
fn isentrope_slope(t_k: f64) -> f64 {
    -R_AIR * t_k / (cp_air(t_k) - R_AIR)
}

/// Temperature after an isentropic volume change by ln(V1/V0) = `du` from `t_k` (RK4).
fn isentrope_step(mut t_k: f64, du: f64) -> f64 {
    let steps = (du.abs() / 0.02).ceil().max(1.0);
    let h = du / steps;
    for _ in 0..steps as usize {
        let k1 = isentrope_slope(t_k);
        let k2 = isentrope_slope(t_k + 0.5 * h * k1);
        let k3 = isentrope_slope(t_k + 0.5 * h * k2);
        let k4 = isentrope_slope(t_k + h * k3);
        t_k += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
    }
    t_k
}

/// Least-squares pegging against the isentrope of air; the offset and its standard error.
///
/// After intake valve closing the charge is colder than the wall: the wall heats the gas at
/// first and cools it once compression has carried the gas temperature past the wall's, so
/// over a window that spans that crossing the heat exchange largely cancels (the default
/// window ends at -60 deg for that reason; one ending at -80 deg is biased high by up to
/// 90 mbar). Blow-by is small at these pressures. The compression is then nearly isentropic,
/// and the isentropic exponent of air is known: it falls from about 1.40 to 1.38 as c_p rises
/// with temperature. Fitting a free polytropic exponent instead lets the exponent trade
/// against the offset and follow the drift of the effective exponent, which biases the offset
/// by about 0.1 bar.
///
/// The model is therefore `p_i + c = K T_s(V_i) / V_i` (the ideal gas law along the
/// isentrope `T_s`), with `T_s` integrated from [`CHARGE_T_BDC_K`] at the largest volume of
/// the table (BDC) by `c_v(T) dT / T = -R dV / V`, and only c and K fitted: a straight line in
/// `x_i = T_s(V_i) / V_i`, solved in closed form. It needs no search and no bounds, so it does
/// not fail on noisy cycles.
fn least_squares(p: &[f64], vol: &Volumes, window_deg: [f64; 2]) -> Result<(f64, f64), PegError> {
    let r = window_range(vol, window_deg, 5)?;
    let [lo_deg, hi_deg] = window_deg;
    let fail = |reason| PegError::FitFailed {
        lo_deg,
        hi_deg,
        reason,
    };
    for i in r.clone() {
        finite("cylinder pressure", vol, i, p[i])?;
        let v = vol.v(i);
        if !(v.is_finite() && v > 0.0) {
            return Err(fail("non-positive volume in the window"));
        }
    }
    let steps = || (r.start..r.end - 1).map(|i| (vol.v(i), vol.v(i + 1)));
    let falling = steps().all(|(a, b)| b < a);
    let rising = steps().all(|(a, b)| b > a);
    let (v_first, v_last) = (vol.v(r.start), vol.v(r.end - 1));
    let ratio = v_first.max(v_last) / v_first.min(v_last);
    if !(falling || rising) || ratio < LEAST_SQUARES_MIN_VOLUME_RATIO {
        return Err(fail(
            "the volume must change monotonically by at least 10 % over the window",
        ));
    }
    let v_bdc = bdc_volume(vol).max(v_first);
    // The isentrope from BDC to the first sample, then from sample to sample. The
    // regressor is normalised to 1 at the first sample.
    let t_first = isentrope_step(CHARGE_T_BDC_K, (v_first / v_bdc).ln());
    let (mut t, mut v_prev) = (t_first, v_first);
    let m = r.len() as f64;
    let (mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (v, &y) in r.clone().map(|i| vol.v(i)).zip(&p[r]) {
        t = isentrope_step(t, (v / v_prev).ln());
        v_prev = v;
        let x = (t / t_first) * (v_first / v);
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
    }
    let cxx = sxx - sx * sx / m;
    let cxy = sxy - sx * sy / m;
    if !(cxx.is_finite() && cxx > 1e-12 * sxx) {
        return Err(fail("singular fit"));
    }
    let k = cxy / cxx;
    let intercept = (sy - k * sx) / m;
    // K must be positive: the pressure has to rise as the volume falls.
    if !(k > 0.0 && intercept.is_finite()) {
        return Err(fail("the pressure does not follow the volume"));
    }
    // The intercept's standard error from the residual scatter: s^2 (1/m + mean(x)^2 / Sxx).
    let rss = (syy - sy * sy / m - k * cxy).max(0.0);
    let xm = sx / m;
    let se = (rss / (m - 2.0) * (1.0 / m + xm * xm / cxx)).sqrt();
    Ok((-intercept, se))
}

#[cfg(test)]
mod tests;
