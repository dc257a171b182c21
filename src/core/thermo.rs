//! Indicated values of one cylinder cycle: IMEP, PMEP, pmax, polytropic exponents and the TDC
//! sensitivity.
//!
//! The work integral uses the trapezoid rule in volume, `sum 0.5 (p_j + p_j+1) (V_j+1 - V_j)`.
//! For a constant pressure the sum telescopes to `p (V_end - V_start)`, which is zero for a closed
//! cycle, so a pegging offset never changes IMEP — by construction, not by approximation.

use std::ops::Range;

use super::kinematics::Geometry;
use super::simd::avx2_dispatch;
use super::trace::{Shift, Volumes};

/// Indicated values of one cylinder cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Indicated {
    pub imep_net_bar: f64,
    pub imep_gross_bar: f64,
    pub pmep_bar: f64,
    pub pmax_bar: f64,
    /// True crank angle of the pressure maximum (deg).
    pub pmax_deg: f64,
    pub n_comp: Option<f64>,
    pub n_exp: Option<f64>,
    /// dIMEPn / d(tdc offset), bar per deg.
    pub sensitivity_bar_per_deg: f64,
}

/// Windows of the polytropic exponents (true crank angle, deg).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExponentWindows {
    pub compression_deg: [f64; 2],
    pub expansion_deg: [f64; 2],
}

/// Computes the indicated values of one cylinder cycle.
///
/// `p_bar` (absolute, pegged) and `vol` have the same length N + 1 and cover 720 deg. The
/// caller checks that every pressure is finite.
pub fn indicated(
    p_bar: &[f64],
    vol: &Volumes,
    geometry: &Geometry,
    windows: &ExponentWindows,
) -> Indicated {
    debug_assert_eq!(p_bar.len(), vol.len());
    let vd = geometry.displacement_m3();
    let n = p_bar.len();
    let (work, dwork) = work_and_sensitivity(p_bar, vol);
    let imep_net = work / vd;
    let imep_gross = gross_work(p_bar, vol, geometry) / vd;

    // The maximum of the high-pressure part (compression and expansion strokes).
    let mut high = vol.range([-180.0, 180.0]);
    if high.is_empty() {
        high = 0..n - 1;
    }
    let (jmax, pmax) =
        first_max(&p_bar[high.clone()]).map_or((0, f64::MIN), |(j, x)| (high.start + j, x));
    let (pmax_bar, pmax_deg) = refine_peak(p_bar, jmax, pmax, vol);

    Indicated {
        imep_net_bar: imep_net,
        imep_gross_bar: imep_gross,
        pmep_bar: imep_net - imep_gross,
        pmax_bar,
        pmax_deg,
        n_comp: polytropic_exponent(p_bar, vol, windows.compression_deg),
        n_exp: polytropic_exponent(p_bar, vol, windows.expansion_deg),
        sensitivity_bar_per_deg: dwork / vd,
    }
}

avx2_dispatch! {
    /// The first sample with the largest value above `f64::MIN` and its position: the maximum in
    /// four lanes, so that the comparisons do not wait for each other, then its first occurrence.
    /// The samples are finite (the caller checks).
    fn first_max = first_max_lanes(p: &[f64]) -> Option<(usize, f64)>
}

#[inline(always)]
fn first_max_lanes(p: &[f64]) -> Option<(usize, f64)> {
    let mut m = [f64::MIN; 4];
    let mut lanes = p.chunks_exact(4);
    for x in &mut lanes {
        for l in 0..4 {
            m[l] = if x[l] > m[l] { x[l] } else { m[l] };
        }
    }
    for &x in lanes.remainder() {
        m[0] = if x > m[0] { x } else { m[0] };
    }
    let m = m
        .into_iter()
        .fold(f64::MIN, |a, x| if x > a { x } else { a });
    p.iter()
        .position(|&x| x == m && x > f64::MIN)
        .map(|j| (j, p[j]))
}

/// Parabolic refinement of a sample maximum: value and true angle.
fn refine_peak(p: &[f64], j: usize, pj: f64, vol: &Volumes) -> (f64, f64) {
    if j == 0 || j + 1 >= p.len() {
        return (pj, vol.angle_deg(j));
    }
    let (a, b, c) = (p[j - 1], pj, p[j + 1]);
    let denom = a - 2.0 * b + c;
    if denom >= 0.0 {
        return (pj, vol.angle_deg(j));
    }
    let d = 0.5 * (a - c) / denom;
    (b - 0.25 * (a - c) * d, vol.angle_deg(j) + d * vol.step_deg)
}

/// Gross work over the true angles [-180, 180] deg (bar m^3), with exact volumes at the window
/// ends and linear interpolation of the pressure there.
///
/// When the trace's window does not contain -180 deg (it starts later, e.g. a file that starts
/// at -180 recorded with a positive TDC offset), the missing start is taken from the same angle
/// one cycle later (+540 deg), which is the periodic continuation of the cycle.
fn gross_work(p: &[f64], vol: &Volumes, geometry: &Geometry) -> f64 {
    let a0 = vol.angle_deg(0);
    let a_end = vol.angle_deg(p.len() - 1);
    // Shift the window by whole cycles until it starts inside the trace.
    let mut lo = -180.0;
    while lo < a0 - 1e-9 {
        lo += 720.0;
    }
    while lo - 720.0 >= a0 - 1e-9 {
        lo -= 720.0;
    }
    let hi = lo + 360.0;
    if hi <= a_end + 1e-9 {
        work_between(p, vol, geometry, lo, hi)
    } else {
        // Wrap: [lo, a_end] and [a0, hi - 720].
        work_between(p, vol, geometry, lo, a_end) + work_between(p, vol, geometry, a0, hi - 720.0)
    }
}

/// Work between two true angles inside the trace (bar m^3).
fn work_between(p: &[f64], vol: &Volumes, geometry: &Geometry, lo: f64, hi: f64) -> f64 {
    if hi <= lo {
        return 0.0;
    }
    let step = vol.step_deg;
    let a0 = vol.theta0_true_deg;
    let last = p.len() - 1;
    let pos = |angle: f64| ((angle - a0) / step).clamp(0.0, last as f64);
    let interp = |x: f64| {
        let j = (x.floor() as usize).min(last.saturating_sub(1));
        let f = x - j as f64;
        p[j] * (1.0 - f) + p[j + 1] * f
    };
    let xlo = pos(lo);
    let xhi = pos(hi);
    // First and last whole samples inside [lo, hi].
    let jlo = (xlo - 1e-9).ceil() as usize;
    let jhi = (xhi + 1e-9).floor() as usize;
    let v_lo = geometry.volume_m3(lo);
    let v_hi = geometry.volume_m3(hi);
    if jlo > jhi {
        // Both ends fall between the same two samples.
        return 0.5 * (interp(xlo) + interp(xhi)) * (v_hi - v_lo);
    }
    0.5 * (interp(xlo) + p[jlo]) * (vol.v(jlo) - v_lo)
        + work(p, vol, jlo..jhi + 1)
        + 0.5 * (p[jhi] + interp(xhi)) * (v_hi - vol.v(jhi))
}

/// The trapezoidal work over the samples `r` (bar m^3), the Taylor step of a shifted view
/// taken out of the sum as in [`work_and_sensitivity`].
fn work(p: &[f64], vol: &Volumes, r: Range<usize>) -> f64 {
    let (t, shift) = vol.parts();
    let (p, v) = (&p[r.clone()], &t.v_m3[r.clone()]);
    match shift {
        None => trapezoid(p, v),
        Some(Shift { d_deg: d, d2v }) => {
            let [a, b, c] = trapezoid_triple_by_parts(p, [v, &t.dv_m3_per_deg[r.clone()], &d2v[r]]);
            a + d * (b + 0.5 * d * c)
        }
    }
}

/// The trapezoidal work `sum 0.5 (p_j + p_j+1) (V_j+1 - V_j)` (bar m^3) and its derivative
/// by the TDC offset, `sum 0.5 (p_j + p_j+1) (dV_j+1 - dV_j)` (bar m^3/deg).
///
/// On a shifted view the Taylor step is taken out of the sums: with the table's V0, dV0 and
/// d2V and their sums A, B and C, the work at the step d is A + d (B + d C / 2) and its
/// derivative B + d C. One pass over the table, and no shifted table is written.
fn work_and_sensitivity(p: &[f64], vol: &Volumes) -> (f64, f64) {
    let (t, shift) = vol.parts();
    match shift {
        None => trapezoid_pair(p, &t.v_m3, &t.dv_m3_per_deg),
        Some(Shift { d_deg: d, d2v }) => {
            let [a, b, c] = trapezoid_triple_by_parts(p, [&t.v_m3, &t.dv_m3_per_deg, d2v]);
            (a + d * (b + 0.5 * d * c), b + d * c)
        }
    }
}

// The sums compiled for AVX2 where the processor has it: each lane does the same operations
// in the same order at either width, so the results are the same bit for bit.
avx2_dispatch! {
    /// `sum 0.5 (p_j + p_j+1) (x_j+1 - x_j)` over two slices of equal length.
    fn trapezoid = trapezoid_lanes(p: &[f64], x: &[f64]) -> f64
}

avx2_dispatch! {
    /// `(trapezoid(p, x), trapezoid(p, y))` in one pass over `p`, each sum in the same order
    /// as [`trapezoid`]'s, so both agree with it bit for bit.
    fn trapezoid_pair = trapezoid_pair_lanes(p: &[f64], x: &[f64], y: &[f64]) -> (f64, f64)
}

avx2_dispatch! {
    /// [`trapezoid_sums_by_parts`] of three columns.
    fn trapezoid_triple_by_parts = trapezoid_triple_lanes(p: &[f64], xs: [&[f64]; 3]) -> [f64; 3]
}

#[inline(always)]
fn trapezoid_lanes(p: &[f64], x: &[f64]) -> f64 {
    trapezoid_sums(p, [x])[0]
}

#[inline(always)]
fn trapezoid_pair_lanes(p: &[f64], x: &[f64], y: &[f64]) -> (f64, f64) {
    if x.len() != y.len() {
        return (trapezoid_lanes(p, x), trapezoid_lanes(p, y));
    }
    let [a, b] = trapezoid_sums(p, [x, y]);
    (a, b)
}

#[inline(always)]
fn trapezoid_triple_lanes(p: &[f64], xs: [&[f64]; 3]) -> [f64; 3] {
    trapezoid_sums_by_parts(p, xs)
}

/// `sum 0.5 (p_j + p_j+1) (x_j+1 - x_j)` for each of `xs`, in one pass over `p`, over the
/// samples that all of them hold.
///
/// Four partial sums per column break the dependency chain of one long sum so that the
/// processor can overlap the additions; the result is deterministic (the same order every
/// time, whatever the number of columns).
#[inline(always)]
fn trapezoid_sums<const K: usize>(p: &[f64], xs: [&[f64]; K]) -> [f64; K] {
    let m = intervals(p, &xs);
    if m == 0 {
        // Fewer than two points enclose no area (and an empty slice has no p[1..]).
        return [0.0; K];
    }
    let (p0, p1) = (&p[..m], &p[1..=m]);
    let x0 = xs.map(|x| &x[..m]);
    let x1 = xs.map(|x| &x[1..=m]);
    let mut acc = [[0.0f64; 4]; K];
    let whole = m / 4 * 4;
    for j in (0..whole).step_by(4) {
        for l in 0..4 {
            let s = p0[j + l] + p1[j + l];
            for c in 0..K {
                acc[c][l] += s * (x1[c][j + l] - x0[c][j + l]);
            }
        }
    }
    for j in whole..m {
        let s = p0[j] + p1[j];
        for c in 0..K {
            acc[c][0] += s * (x1[c][j] - x0[c][j]);
        }
    }
    acc.map(|a| 0.5 * ((a[0] + a[1]) + (a[2] + a[3])))
}

/// The intervals that `p` and every column of `xs` hold: one less than their shortest length.
#[inline(always)]
fn intervals<const K: usize>(p: &[f64], xs: &[&[f64]; K]) -> usize {
    xs.iter()
        .fold(p.len(), |m, x| m.min(x.len()))
        .saturating_sub(1)
}

/// The sums of [`trapezoid_sums`] summed by parts, `sum x_j (p_j-1 - p_j+1)` plus the ends,
/// so that each column costs one multiply-add per sample: for the shifted view, whose three
/// columns would otherwise cost more than the table they replace.
#[inline(always)]
fn trapezoid_sums_by_parts<const K: usize>(p: &[f64], xs: [&[f64]; K]) -> [f64; K] {
    let m = intervals(p, &xs);
    if m == 0 {
        return [0.0; K];
    }
    // Interior samples 1..m: q_j = p_j-1 - p_j+1.
    let (pm, pp) = (&p[..m - 1], &p[2..=m]);
    let xi = xs.map(|x| &x[1..m]);
    let mut acc = [[0.0f64; 4]; K];
    let n = m - 1;
    let whole = n / 4 * 4;
    for j in (0..whole).step_by(4) {
        for l in 0..4 {
            let q = pm[j + l] - pp[j + l];
            for c in 0..K {
                acc[c][l] += q * xi[c][j + l];
            }
        }
    }
    for j in whole..n {
        let q = pm[j] - pp[j];
        for c in 0..K {
            acc[c][0] += q * xi[c][j];
        }
    }
    let mut out = [0.0; K];
    for c in 0..K {
        let a = acc[c];
        let ends = xs[c][m] * (p[m - 1] + p[m]) - xs[c][0] * (p[0] + p[1]);
        out[c] = 0.5 * (((a[0] + a[1]) + (a[2] + a[3])) + ends);
    }
    out
}

/// Polytropic exponent n of p V^n = const by a least-squares fit of ln p over ln V.
pub fn polytropic_exponent(p: &[f64], vol: &Volumes, window_deg: [f64; 2]) -> Option<f64> {
    let r = vol.range(window_deg);
    if r.len() < 3 {
        return None;
    }
    // About one point per degree is plenty for a straight line in log p over log V, and
    // halves the logarithms at 0.5 deg sampling.
    let stride = ((1.0 / vol.step_deg).round() as usize).clamp(1, (r.len() / 8).max(1));
    let (mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0);
    let mut count = 0.0;
    for j in r.step_by(stride) {
        if p[j].is_nan() || p[j] <= 0.0 {
            return None;
        }
        let x = vol.ln_v(j);
        let y = p[j].ln();
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
        count += 1.0;
    }
    let den = count * sxx - sx * sx;
    if den.abs() < 1e-300 {
        return None;
    }
    let n = -(count * sxy - sx * sy) / den;
    n.is_finite().then_some(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::trace::VolumeTable;

    fn geometry() -> Geometry {
        Geometry::new(86.0, 86.0, 145.0, 0.0, 16.5).unwrap()
    }

    fn table(g: &Geometry, theta0_true: f64, step: f64) -> VolumeTable {
        VolumeTable::new(g, theta0_true, step, (720.0 / step) as usize + 1)
    }

    fn windows() -> ExponentWindows {
        ExponentWindows {
            compression_deg: [-100.0, -40.0],
            expansion_deg: [40.0, 100.0],
        }
    }

    /// An ideal polytropic closed cycle: p V^n = const over the whole 720 deg.
    #[test]
    fn ideal_polytropic_cycle_has_zero_work_and_the_right_exponent() {
        let g = geometry();
        let vol = table(&g, -360.0, 0.5);
        let p: Vec<f64> = vol
            .v_m3
            .iter()
            .map(|v| 1.0 * (g.displacement_m3() / v).powf(1.35))
            .collect();
        let ind = indicated(&p, &vol.view(), &g, &windows());
        assert!(ind.imep_net_bar.abs() < 1e-9, "{}", ind.imep_net_bar);
        assert!(ind.imep_gross_bar.abs() < 1e-9);
        assert!((ind.n_comp.unwrap() - 1.35).abs() < 1e-9);
        assert!((ind.n_exp.unwrap() - 1.35).abs() < 1e-9);
        assert!(ind.pmax_deg.abs() < 1e-6, "{}", ind.pmax_deg);
    }

    /// A parabolic peak between two samples is found exactly, value and angle.
    #[test]
    fn the_peak_is_refined_between_samples() {
        let g = geometry();
        let vol = table(&g, -360.0, 0.5);
        let p: Vec<f64> = (0..vol.len())
            .map(|j| (50.0 - 0.1 * (vol.angle_deg(j) - 3.3).powi(2)).max(1.0))
            .collect();
        let ind = indicated(&p, &vol.view(), &g, &windows());
        assert!((ind.pmax_bar - 50.0).abs() < 1e-9, "{}", ind.pmax_bar);
        assert!((ind.pmax_deg - 3.3).abs() < 1e-9, "{}", ind.pmax_deg);
    }

    /// On a tie the first of the equal samples is the peak, refined with its neighbours.
    #[test]
    fn a_tied_maximum_takes_the_first_sample() {
        let g = geometry();
        let vol = table(&g, -360.0, 1.0);
        let mut p = vec![1.0; vol.len()];
        let j = vol.range([10.0, 10.0]).start;
        p[j - 1..=j + 2].copy_from_slice(&[40.0, 50.0, 50.0, 30.0]);
        let ind = indicated(&p, &vol.view(), &g, &windows());
        // The parabola through 40, 50, 50 peaks half a step on at 50 + 1.25.
        assert!((ind.pmax_bar - 51.25).abs() < 1e-9, "{}", ind.pmax_bar);
        assert!((ind.pmax_deg - 10.5).abs() < 1e-9, "{}", ind.pmax_deg);
    }

    /// A trace that does not hold [-180, 180] deg takes its maximum over the whole cycle
    /// but the closing sample, which repeats the first; a maximum at either end is not refined.
    #[test]
    fn without_the_high_pressure_window_the_whole_cycle_is_searched() {
        let g = geometry();
        let vol = table(&g, 181.0, 1.0);
        let n = vol.len();
        let rising: Vec<f64> = (0..n).map(|j| 1.0 + j as f64).collect();
        let ind = indicated(&rising, &vol.view(), &g, &windows());
        assert_eq!(ind.pmax_bar, (n - 1) as f64);
        assert_eq!(ind.pmax_deg, vol.angle_deg(n - 2));
        let falling: Vec<f64> = (0..n).map(|j| 1000.0 - j as f64).collect();
        let ind = indicated(&falling, &vol.view(), &g, &windows());
        assert_eq!(ind.pmax_bar, 1000.0);
        assert_eq!(ind.pmax_deg, 181.0);
    }

    /// A trace that starts after -180 deg (a positive TDC offset) takes the missing start of
    /// the gross window from one cycle later, and one that starts a cycle early takes the
    /// window a cycle back, so the gross IMEP is the same as from -360 deg.
    #[test]
    fn the_gross_window_wraps_into_the_next_cycle() {
        let g = geometry();
        let vd = g.displacement_m3();
        let p_of =
            |a: f64, v: f64| (vd / v).powf(1.35) * (1.0 + 0.2 * (a.to_radians() / 2.0).sin());
        let gross = |start: f64| {
            let vol = table(&g, start, 0.5);
            let p: Vec<f64> = (0..vol.len())
                .map(|j| p_of(vol.angle_deg(j), vol.v_m3[j]))
                .collect();
            indicated(&p, &vol.view(), &g, &windows()).imep_gross_bar
        };
        let (from_start, late, early) = (gross(-360.0), gross(-170.0), gross(-1000.0));
        assert!(from_start.abs() > 0.1, "{from_start}");
        assert!((late - from_start).abs() < 1e-9, "{late} vs {from_start}");
        // A trace more than a cycle early takes the window a whole cycle back.
        assert!((early - from_start).abs() < 1e-9, "{early} vs {from_start}");
        // Off the sample grid (a TDC offset of 0.2 deg) the same work to the trapezoid's
        // accuracy.
        let off_grid = gross(-359.8);
        assert!(
            (off_grid - from_start).abs() < 1e-4,
            "{off_grid} vs {from_start}"
        );
    }

    /// A constant pressure offset does not change IMEP: the cycle is closed in volume.
    #[test]
    fn constant_offset_does_not_change_imep() {
        let g = geometry();
        for theta0 in [-360.0, -179.6, -360.37] {
            let vol = table(&g, theta0, 0.5);
            let p: Vec<f64> = (0..vol.len())
                .map(|j| 3.0 + (vol.angle_deg(j) * 0.013).sin() * 40.0)
                .collect();
            let a = indicated(&p, &vol.view(), &g, &windows());
            let q: Vec<f64> = p.iter().map(|x| x + 0.77).collect();
            let b = indicated(&q, &vol.view(), &g, &windows());
            assert!((a.imep_net_bar - b.imep_net_bar).abs() < 1e-12);
            assert!(
                (a.imep_gross_bar - b.imep_gross_bar).abs() < 1e-12,
                "{theta0}"
            );
        }
    }

    /// A square cycle in the p-V plane: constant high pressure on expansion (0..180 deg), low
    /// elsewhere. Its gross work is exactly dp * Vd / 2 ... computed here in closed form.
    #[test]
    fn gross_work_of_a_step_cycle_matches_closed_form() {
        let g = geometry();
        let vd = g.displacement_m3();
        let vol = table(&g, -360.0, 0.5);
        // p = 10 bar on (0, 180], 1 bar elsewhere: the gross window [-180, 180] integrates
        // 1 bar over compression (-Vd) and 10 bar over expansion (+Vd): 9 bar.
        let p: Vec<f64> = (0..vol.len())
            .map(|j| {
                let a = vol.angle_deg(j);
                if a > 0.0 && a <= 180.0 {
                    10.0
                } else {
                    1.0
                }
            })
            .collect();
        let ind = indicated(&p, &vol.view(), &g, &windows());
        // The trapezoid smears the step at 0 deg over one sample, where dV is tiny.
        assert!(
            (ind.imep_gross_bar - 9.0).abs() < 1e-3,
            "{}",
            ind.imep_gross_bar
        );
        assert!((ind.imep_net_bar - ind.imep_gross_bar - ind.pmep_bar).abs() < 1e-12);
        assert!((vd - g.displacement_m3()).abs() == 0.0);
    }

    /// The reported sensitivity predicts the change of IMEPn for a small TDC shift.
    #[test]
    fn sensitivity_predicts_shift() {
        let g = geometry();
        let p: Vec<f64> = (0..1441)
            .map(|j| {
                let a = -360.0 + j as f64 * 0.5;
                1.0 + 90.0 * (-(a + 0.7) * (a + 0.7) / 800.0).exp()
            })
            .collect();
        let base = indicated(&p, &table(&g, -360.0, 0.5).view(), &g, &windows());
        let d = 0.02;
        let moved = indicated(&p, &table(&g, -360.0 + d, 0.5).view(), &g, &windows());
        let predicted = base.sensitivity_bar_per_deg * d;
        let actual = moved.imep_net_bar - base.imep_net_bar;
        assert!(base.sensitivity_bar_per_deg.abs() > 0.1);
        assert!(
            (predicted - actual).abs() < 0.01 * actual.abs(),
            "{predicted} {actual}"
        );
    }

    proptest::proptest! {
        /// For any smooth motored-like trace, window start and TDC offset: a constant pressure
        /// offset changes neither IMEP, a gain scales both, and a small TDC shift moves IMEPn
        /// by the reported sensitivity times the shift.
        #[test]
        fn imep_properties(
            peak in 10.0f64..150.0,
            width in 10.0f64..60.0,
            lead in -3.0f64..3.0,
            offset in -5.0f64..5.0,
            gain in 0.5f64..2.0,
            start in -361.0f64..-359.0,
            tdc in -2.0f64..2.0,
            delta in -0.05f64..0.05,
        ) {
            let g = geometry();
            let p: Vec<f64> = (0..1441)
                .map(|j| {
                    let a = start + j as f64 * 0.5 + tdc;
                    let a = (a + 360.0).rem_euclid(720.0) - 360.0;
                    1.0 + peak * (-((a - lead) / width).powi(2)).exp()
                })
                .collect();
            let vol = table(&g, start + tdc, 0.5);
            let base = indicated(&p, &vol.view(), &g, &windows());
            let shifted: Vec<f64> = p.iter().map(|x| x + offset).collect();
            let o = indicated(&shifted, &vol.view(), &g, &windows());
            proptest::prop_assert!((o.imep_net_bar - base.imep_net_bar).abs() < 1e-9);
            proptest::prop_assert!((o.imep_gross_bar - base.imep_gross_bar).abs() < 1e-9);
            let scaled: Vec<f64> = p.iter().map(|x| x * gain).collect();
            let s = indicated(&scaled, &vol.view(), &g, &windows());
            proptest::prop_assert!((s.imep_net_bar - gain * base.imep_net_bar).abs() < 1e-9);
            proptest::prop_assert!((s.imep_gross_bar - gain * base.imep_gross_bar).abs() < 1e-9);
            let moved = indicated(&p, &table(&g, start + tdc + delta, 0.5).view(), &g, &windows());
            let predicted = base.sensitivity_bar_per_deg * delta;
            let actual = moved.imep_net_bar - base.imep_net_bar;
            // Second order in the shift: |error| <= C delta^2.
            proptest::prop_assert!(
                (predicted - actual).abs() <= 5e-5 * delta * delta * peak + 1e-12,
                "{} {}", predicted, actual
            );
        }
    }

    /// A window shorter than one step: both ends between the same two samples, or one sample
    /// inside. The work of a constant pressure is p times the change of volume, whatever path
    /// the ends take; a pressure raised at the one sample inside must count.
    #[test]
    fn work_over_less_than_a_step() {
        let g = geometry();
        let vol = table(&g, -360.0, 1.0);
        let flat = vec![3.0; vol.v_m3.len()];
        let dv = |lo: f64, hi: f64| g.volume_m3(hi) - g.volume_m3(lo);
        for (lo, hi) in [(-90.7, -90.2), (-90.7, -89.6), (100.1, 100.9)] {
            let w = work_between(&flat, &vol.view(), &g, lo, hi);
            assert!((w - 3.0 * dv(lo, hi)).abs() < 1e-15, "{lo} {hi}: {w}");
        }
        // One sample (-90 deg true) inside [-90.5, -89.5]: its pressure weighs in.
        let mut bump = vec![1.0; vol.v_m3.len()];
        bump[270] = 2.0;
        let w = work_between(&bump, &vol.view(), &g, -90.5, -89.5);
        let expected = 0.5 * (1.5 + 2.0) * dv(-90.5, -90.0) + 0.5 * (2.0 + 1.5) * dv(-90.0, -89.5);
        assert!((w - expected).abs() < 1e-15, "{w} vs {expected}");
    }

    /// The blocked sum equals the plain trapezoid for every length, short slices included.
    #[test]
    fn the_first_maximum_is_the_plain_scans() {
        let plain = |p: &[f64]| {
            let (j, x) =
                p.iter().enumerate().fold(
                    (0, f64::MIN),
                    |acc, (j, &x)| if x > acc.1 { (j, x) } else { acc },
                );
            (x > f64::MIN).then_some((j, x))
        };
        for m in 0..40usize {
            for ties in [false, true] {
                let p: Vec<f64> = (0..m)
                    .map(|j| {
                        let v = (j as f64 * 0.7).sin() * 10.0;
                        if ties {
                            v.round()
                        } else {
                            v
                        }
                    })
                    .collect();
                assert_eq!(first_max(&p), plain(&p), "{m} {ties}");
            }
        }
        assert_eq!(first_max(&[f64::MIN, f64::MIN]), None);
    }

    #[test]
    fn the_pair_is_two_trapezoids_bit_for_bit() {
        for m in 0..40usize {
            let p: Vec<f64> = (0..m)
                .map(|j| 1.0 + (j as f64 * 0.37).sin() * 40.0)
                .collect();
            let x: Vec<f64> = (0..m).map(|j| (j as f64 * 0.11).cos() * 3e-4).collect();
            let y: Vec<f64> = (0..m).map(|j| (j as f64 * 0.05).sin() * 1e-6).collect();
            let (a, b) = trapezoid_pair(&p, &x, &y);
            assert_eq!(a.to_bits(), trapezoid(&p, &x).to_bits(), "{m}");
            assert_eq!(b.to_bits(), trapezoid(&p, &y).to_bits(), "{m}");
        }
    }

    #[test]
    fn trapezoid_of_every_length_is_the_plain_sum() {
        for n in 0..=13usize {
            let x: Vec<f64> = (0..n).map(|j| (j as f64).powi(2) * 0.1).collect();
            let p: Vec<f64> = (0..n).map(|j| 1.0 + (j as f64).sin()).collect();
            let plain: f64 = (1..n)
                .map(|j| 0.5 * (p[j - 1] + p[j]) * (x[j] - x[j - 1]))
                .sum();
            let blocked = trapezoid(&p, &x);
            assert!((blocked - plain).abs() < 1e-12, "{n}: {blocked} vs {plain}");
        }
    }

    /// Three samples make a straight line in log p over log V; two are too few.
    #[test]
    fn the_exponent_needs_three_samples() {
        let g = geometry();
        let vol = table(&g, -360.0, 1.0);
        let p: Vec<f64> = vol.v_m3.iter().map(|v| v.powf(-1.35) * 1e-6).collect();
        let n = polytropic_exponent(&p, &vol.view(), [-100.0, -98.0]).expect("three samples");
        assert!((n - 1.35).abs() < 1e-9, "{n}");
        assert_eq!(polytropic_exponent(&p, &vol.view(), [-100.0, -99.0]), None);
    }
}
