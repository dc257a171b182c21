//! The fuel's heat release for the fired reference: the motored reference engine
//! (`motored.rs`: NASA air, Hohenberg's wall heat, compressible blow-by, crevices) with the
//! chemical energy of the fuel released into its energy balance.
//!
//! The burn law is the cosine law, `x_b = (1 - cos(pi (theta - theta_s) / d)) / 2` from
//! `theta_s` for `d` degrees, not the Wiebe function of frictiond's simulator. The fuel's own
//! mass fraction burnt is then known in closed form: MFB x lies at
//! `theta_s + d acos(1 - 2 x) / pi`, MFB50 at `theta_s + d / 2`.
//!
//! What the library computes is the *net apparent* heat release. It differs from this fuel
//! burn by what the reference puts in and a single-zone first-law method leaves in: the wall
//! heat loss during the burn, the gas stored in the crevices and lost by blow-by, and the
//! difference between the reference's c_p(T) of air and the library's gamma(T).

use std::f64::consts::PI;

/// The fuel's heat release of one cycle.
#[derive(Debug, Clone, Copy)]
pub struct FuelBurn {
    /// The chemical energy released (J).
    pub energy_j: f64,
    /// Start of the burn (deg after firing TDC).
    pub start_deg: f64,
    /// Duration of the burn (deg).
    pub duration_deg: f64,
}

impl FuelBurn {
    /// A burn of `energy_j` centred so that its MFB50 lies at `mfb50_deg`.
    pub fn centred(energy_j: f64, mfb50_deg: f64, duration_deg: f64) -> FuelBurn {
        FuelBurn {
            energy_j,
            start_deg: mfb50_deg - duration_deg / 2.0,
            duration_deg,
        }
    }

    /// The fuel's heat release rate (J/deg) at `theta_deg`.
    pub fn rate_j_per_deg(&self, theta_deg: f64) -> f64 {
        let x = (theta_deg - self.start_deg) / self.duration_deg;
        if !(0.0..=1.0).contains(&x) {
            return 0.0;
        }
        self.energy_j * 0.5 * PI / self.duration_deg * (PI * x).sin()
    }

    /// The angle (deg after firing TDC) at which the fraction `x` of the fuel has burnt.
    pub fn mfb_deg(&self, x: f64) -> f64 {
        self.start_deg + self.duration_deg * (1.0 - 2.0 * x).acos() / PI
    }
}
