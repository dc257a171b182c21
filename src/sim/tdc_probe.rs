//! The simulated capacitive TDC probe (a `tdc_probe` channel).
//!
//! The probe face sits in the cylinder head opposite the piston crown; the capacitance between
//! them, and so the amplifier's output, goes with the inverse of their distance plus the
//! sensor's stray capacitance, expressed as an equivalent extra gap:
//!
//! ```text
//! V = BASE_V + SPAN_V * (gap_tdc + STRAY_MM) / (gap + STRAY_MM),   gap = gap_tdc + (x_top - x)
//! ```
//!
//! with `x` the piston pin's distance from the crank centre along the cylinder axis. The piston
//! position is this module's own slider-crank, not the core's volume function, and TDC is where
//! `x` is largest, found by a search. The probe's angle offset is modelled as the probe seeing
//! the piston `offset_deg` early: the signal at true angle `theta` is the one of a probe at
//! `theta + offset_deg`, so the true TDC lies `offset_deg` after the TDC its signal indicates.

/// The amplifier's output far from TDC (V).
const BASE_V: f64 = 0.2;
/// The output's rise from `BASE_V` at TDC (V).
const SPAN_V: f64 = 4.0;
/// The stray capacitance as an equivalent gap (mm).
const STRAY_MM: f64 = 0.5;

/// A probe in one cylinder.
#[derive(Debug, Clone)]
pub(super) struct ProbeModel {
    r_m: f64,
    l_m: f64,
    e_m: f64,
    /// Crank angle from the cylinder axis at the top position (rad).
    phi_top_rad: f64,
    x_top_m: f64,
    gap_m: f64,
    offset_deg: f64,
}

impl ProbeModel {
    /// A probe for a crank of radius `r_m`, a rod of `l_m` and a pin offset `e_m` (m, the
    /// sign of the core's `engine.pin_offset_mm`), at `gap_mm` from the crown at TDC.
    pub(super) fn new(r_m: f64, l_m: f64, e_m: f64, gap_mm: f64, offset_deg: f64) -> Self {
        let mut m = ProbeModel {
            r_m,
            l_m,
            e_m,
            phi_top_rad: 0.0,
            x_top_m: 0.0,
            gap_m: gap_mm * 1e-3,
            offset_deg,
        };
        // Golden-section search for the top position; x is unimodal near the vertical.
        let (mut a, mut b) = (-0.5f64, 0.5f64);
        let g = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..200 {
            let c = b - g * (b - a);
            let d = a + g * (b - a);
            if m.x_m(c) > m.x_m(d) {
                b = d;
            } else {
                a = c;
            }
        }
        m.phi_top_rad = 0.5 * (a + b);
        m.x_top_m = m.x_m(m.phi_top_rad);
        m
    }

    /// The pin's distance from the crank centre at crank angle `phi` from the cylinder axis.
    fn x_m(&self, phi: f64) -> f64 {
        let side = self.r_m * phi.sin() - self.e_m;
        self.r_m * phi.cos() + (self.l_m * self.l_m - side * side).sqrt()
    }

    /// The noise-free output (V) at true crank angle `theta_deg` from this cylinder's TDC.
    pub(super) fn signal_v(&self, theta_deg: f64) -> f64 {
        let phi = (theta_deg + self.offset_deg).to_radians() + self.phi_top_rad;
        let gap_mm = (self.gap_m + self.x_top_m - self.x_m(phi)) * 1e3;
        BASE_V + SPAN_V * (self.gap_m * 1e3 + STRAY_MM) / (gap_mm + STRAY_MM)
    }

    /// What the probe reads with no piston in the cylinder (a strip-down stage).
    pub(super) fn base_v() -> f64 {
        BASE_V
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_lies_offset_before_tdc_and_tops_at_base_plus_span() {
        let m = ProbeModel::new(0.043, 0.145, 0.0, 1.0, 0.2);
        let at = |t: f64| m.signal_v(t);
        assert!((at(-0.2) - (BASE_V + SPAN_V)).abs() < 1e-9);
        // Symmetric about -0.2 deg without a pin offset.
        for d in [1.0, 5.0, 20.0] {
            assert!((at(-0.2 - d) - at(-0.2 + d)).abs() < 1e-6);
        }
        assert!(at(-0.2 + 30.0) < BASE_V + 0.3 * SPAN_V);
    }

    #[test]
    fn pin_offset_moves_the_top_and_breaks_the_symmetry() {
        let m = ProbeModel::new(0.043, 0.145, 0.002, 1.0, 0.0);
        // The top position is where crank and rod line up: sin(phi) = e / (l + r).
        assert!((m.phi_top_rad - (0.002f64 / 0.188).asin()).abs() < 1e-6);
        assert!((m.signal_v(0.0) - (BASE_V + SPAN_V)).abs() < 1e-9);
        assert!((m.signal_v(-20.0) - m.signal_v(20.0)).abs() > 1e-4);
    }
}
