//! Brake and friction values of one engine cycle from IMEPn and the flange torque.

use std::f64::consts::PI;

/// Brake and friction values of one engine cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Friction {
    pub bmep_bar: f64,
    pub fmep_bar: f64,
    pub friction_torque_nm: f64,
    pub friction_power_kw: f64,
}

/// BMEP = 4 pi T / Vd_total, FMEP = IMEPn - BMEP, T_f = FMEP Vd_total / (4 pi),
/// P_f = 2 pi n T_f.
///
/// `torque_nm` is the cycle-mean torque the engine delivers at the flange (negative when the
/// dynamometer motors it); `vd_total_m3` the swept volume of all cylinders.
pub fn friction(imep_net_bar: f64, torque_nm: f64, vd_total_m3: f64, speed_rpm: f64) -> Friction {
    let bmep_bar = 4.0 * PI * torque_nm / vd_total_m3 * 1e-5;
    let fmep_bar = imep_net_bar - bmep_bar;
    let friction_torque_nm = fmep_to_torque_nm(fmep_bar, vd_total_m3);
    Friction {
        bmep_bar,
        fmep_bar,
        friction_torque_nm,
        friction_power_kw: 2.0 * PI * speed_rpm / 60.0 * friction_torque_nm * 1e-3,
    }
}

/// The torque (N m) that a mean effective pressure (bar) means on this displacement.
pub fn fmep_to_torque_nm(mep_bar: f64, vd_total_m3: f64) -> f64 {
    mep_bar * 1e5 * vd_total_m3 / (4.0 * PI)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yanmar_bmep_from_the_data_readme() {
        // 18 N m on 435 cm^3: BMEP = 4 pi 18 / 435e-6 = 5.20 bar.
        let f = friction(5.0, 18.0, 435e-6, 1800.0);
        assert!((f.bmep_bar - 5.2000).abs() < 1e-3, "{}", f.bmep_bar);
        assert!((f.fmep_bar - (5.0 - f.bmep_bar)).abs() < 1e-12);
    }

    #[test]
    fn motored_engine_has_positive_friction() {
        let vd = 1.998e-3;
        let f = friction(-0.61, -32.4, vd, 2000.0);
        assert!(f.bmep_bar < 0.0);
        assert!(f.fmep_bar > 0.0);
        // Friction torque and brake torque add up to the indicated torque.
        let indicated_nm = fmep_to_torque_nm(-0.61, vd);
        assert!((indicated_nm - (-32.4) - f.friction_torque_nm).abs() < 1e-9);
        let p = 2.0 * PI * 2000.0 / 60.0 * f.friction_torque_nm / 1000.0;
        assert!((f.friction_power_kw - p).abs() < 1e-12);
    }
}
