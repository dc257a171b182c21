//! Rolling statistics of FMEP and friction torque over the last N valid cycles, with the
//! uncertainty of the mean.

use std::collections::VecDeque;

use super::friction::fmep_to_torque_nm;
use crate::result::RollingStats;

/// Systematic contributions to the FMEP uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Systematics {
    /// Standard uncertainty of the flange torque (N m): accuracy class x nominal / sqrt(3).
    pub flange_u_nm: f64,
    pub vd_total_m3: f64,
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    fmep: f64,
    imep: f64,
    bmep: f64,
    /// Standard uncertainty of this cycle's IMEPn from the TDC uncertainty (bar).
    tdc_u_bar: f64,
}

/// A rolling window of valid cycles.
#[derive(Debug, Clone)]
pub struct Rolling {
    window: usize,
    entries: VecDeque<Entry>,
    systematics: Systematics,
}

impl Rolling {
    pub fn new(window: usize, systematics: Systematics) -> Self {
        Rolling {
            window: window.max(2),
            entries: VecDeque::with_capacity(window.max(2) + 1),
            systematics,
        }
    }

    /// Adds a valid cycle: FMEP, IMEPn, BMEP (bar) and the TDC-induced IMEP uncertainty.
    pub fn push(&mut self, fmep_bar: f64, imep_bar: f64, bmep_bar: f64, tdc_u_bar: f64) {
        if self.entries.len() == self.window {
            self.entries.pop_front();
        }
        self.entries.push_back(Entry {
            fmep: fmep_bar,
            imep: imep_bar,
            bmep: bmep_bar,
            tdc_u_bar,
        });
    }

    /// Statistics of the window; `None` with fewer than two cycles.
    pub fn stats(&self) -> Option<RollingStats> {
        let n = self.entries.len();
        if n < 2 {
            return None;
        }
        let nf = n as f64;
        let mean = |f: fn(&Entry) -> f64| self.entries.iter().map(f).sum::<f64>() / nf;
        let fmep_mean = mean(|e| e.fmep);
        let var = self
            .entries
            .iter()
            .map(|e| (e.fmep - fmep_mean).powi(2))
            .sum::<f64>()
            / (nf - 1.0);
        let std = var.sqrt();
        let sem = std / nf.sqrt();
        let ci = student_t_975(n - 1) * sem;
        let vd = self.systematics.vd_total_m3;
        let to_nm = |bar: f64| fmep_to_torque_nm(bar, vd);
        let flange_u_bar = self.systematics.flange_u_nm / to_nm(1.0);
        // The TDC error is systematic: it does not average out over the window.
        let tdc_u_bar = mean(|e| e.tdc_u_bar);
        let u = 2.0 * (sem * sem + flange_u_bar * flange_u_bar + tdc_u_bar * tdc_u_bar).sqrt();
        Some(RollingStats {
            cycles: n as u32,
            fmep_mean_bar: fmep_mean,
            fmep_std_bar: std,
            fmep_cov_pct: if fmep_mean != 0.0 {
                100.0 * std / fmep_mean.abs()
            } else {
                0.0
            },
            fmep_ci95_bar: ci,
            friction_torque_mean_nm: to_nm(fmep_mean),
            friction_torque_std_nm: to_nm(std),
            friction_torque_ci95_nm: to_nm(ci),
            imep_net_mean_bar: mean(|e| e.imep),
            bmep_mean_bar: mean(|e| e.bmep),
            fmep_uncertainty_bar: u,
            friction_torque_uncertainty_nm: to_nm(u),
        })
    }
}

/// The 97.5 % quantile of Student's t distribution with `df` degrees of freedom.
pub fn student_t_975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::INFINITY,
        1..=30 => TABLE[df - 1],
        _ => {
            // Cornish-Fisher expansion around the normal quantile.
            let z: f64 = 1.959_963_984_540_054;
            let d = df as f64;
            z + (z.powi(3) + z) / (4.0 * d)
                + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * d * d)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn t_quantiles() {
        assert_eq!(student_t_975(0), f64::INFINITY);
        assert_eq!(student_t_975(1), 12.706);
        assert_eq!(student_t_975(30), 2.042);
        // Beyond the table the expansion holds the published quantiles to 1e-4, which its
        // second-order term is needed for (without it 31 degrees are 0.003 off).
        for (df, t) in [
            (31, 2.039513),
            (40, 2.021075),
            (60, 2.000298),
            (120, 1.979930),
        ] {
            assert!(
                (student_t_975(df) - t).abs() < 1e-4,
                "{df}: {}",
                student_t_975(df)
            );
        }
        assert!((student_t_975(100000) - 1.96).abs() < 1e-3);
    }

    #[test]
    fn the_uncertainty_combines_the_mean_the_flange_and_tdc() {
        // 1 bar of FMEP is 1e5 * vd / (4 pi) N m: with vd = 2 l the flange's 0.5 N m is
        // 0.5 / 15.915 bar.
        let vd = 2e-3;
        let sys = Systematics {
            flange_u_nm: 0.5,
            vd_total_m3: vd,
        };
        let mut r = Rolling::new(10, sys);
        r.push(1.0, 5.0, 4.0, 0.02);
        assert!(r.stats().is_none(), "one cycle has no spread");
        r.push(1.2, 5.4, 4.2, 0.04);
        let s = r.stats().expect("two cycles make statistics");
        let std = 0.02f64.sqrt();
        let sem = std / 2f64.sqrt();
        let flange_bar = 0.5 / (1e5 * vd / (4.0 * std::f64::consts::PI));
        let u = 2.0 * (sem * sem + flange_bar * flange_bar + 0.03f64 * 0.03).sqrt();
        assert_eq!(s.cycles, 2);
        assert!((s.fmep_std_bar - std).abs() < 1e-12);
        assert!((s.fmep_ci95_bar - 12.706 * sem).abs() < 1e-12);
        assert!(
            (s.fmep_uncertainty_bar - u).abs() < 1e-12,
            "{}",
            s.fmep_uncertainty_bar
        );
        assert!((s.fmep_cov_pct - 100.0 * std / 1.1).abs() < 1e-9);
        assert!((s.imep_net_mean_bar - 5.2).abs() < 1e-12);
        assert!((s.bmep_mean_bar - 4.1).abs() < 1e-12);
        let to_nm = 1e5 * vd / (4.0 * std::f64::consts::PI);
        assert!((s.friction_torque_uncertainty_nm - u * to_nm).abs() < 1e-9);
        assert!((s.friction_torque_mean_nm - 1.1 * to_nm).abs() < 1e-9);
    }

    #[test]
    fn the_cov_is_of_the_magnitude_and_zero_at_a_zero_mean() {
        let sys = Systematics {
            flange_u_nm: 0.0,
            vd_total_m3: 2e-3,
        };
        let mut r = Rolling::new(10, sys);
        r.push(-1.0, 0.0, 1.0, 0.0);
        r.push(-1.2, 0.0, 1.2, 0.0);
        let cov = r.stats().unwrap().fmep_cov_pct;
        assert!((cov - 100.0 * 0.02f64.sqrt() / 1.1).abs() < 1e-9, "{cov}");
        let mut r = Rolling::new(10, sys);
        r.push(-1.0, 0.0, 1.0, 0.0);
        r.push(1.0, 0.0, -1.0, 0.0);
        assert_eq!(r.stats().unwrap().fmep_cov_pct, 0.0);
    }

    #[test]
    fn window_mean_std_and_ci() {
        let sys = Systematics {
            flange_u_nm: 0.0,
            vd_total_m3: 2e-3,
        };
        let mut r = Rolling::new(4, sys);
        assert!(r.stats().is_none());
        for x in [9.0, 1.0, 2.0, 3.0, 4.0] {
            r.push(x, 0.0, -x, 0.0);
        }
        let s = r.stats().unwrap();
        assert_eq!(s.cycles, 4);
        assert!((s.fmep_mean_bar - 2.5).abs() < 1e-12);
        let std = (5.0f64 / 3.0).sqrt();
        assert!((s.fmep_std_bar - std).abs() < 1e-12);
        assert!((s.fmep_ci95_bar - 3.182 * std / 2.0).abs() < 1e-12);
        assert!((s.fmep_uncertainty_bar - 2.0 * std / 2.0).abs() < 1e-12);
        assert!((s.bmep_mean_bar + 2.5).abs() < 1e-12);
    }
}
