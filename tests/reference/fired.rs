//! The fuel's heat release for the fired reference: the motored reference engine
//! (`motored.rs`: NASA air, Hohenberg's wall heat, compressible blow-by, crevices) with the
//! chemical energy of the fuel released into its energy balance.
//!
//! The burn law is the cosine law, `x_b = (1 - cos(pi (theta - theta_s) / d)) / 2` from
//! `theta_s` for `d` degrees, not the Wiebe function of frictiond's simulator. The fuel's own
//! mass fraction burnt is then known in closed form: MFB x lies at
//! `theta_s + d acos(1 - 2 x) / pi`, MFB50 at `theta_s + d / 2`.
//!
//! The burnt part of the charge is the lean products of a diesel fuel CH1.8 (CO2, H2O, excess
//! O2 and N2, NASA polynomials of GRI-Mech 3.0), at the equivalence ratio of the burn's fuel
//! (heating value 42.5 MJ/kg) in the trapped air; the burnt mass fraction follows the fuel's.
//! The products' molar mass is taken as air's (lean products lie within 1.5 % of it), so the
//! gas constant stays that of air.
//!
//! What the library computes is the *net apparent* heat release. It differs from this fuel
//! burn by what the reference puts in and a single-zone first-law method leaves in: the wall
//! heat loss during the burn, the gas stored in the crevices and lost by blow-by, and the
//! difference between the reference's c_p(T, composition) and the library's gamma(T).

use std::f64::consts::PI;

use super::motored::{h_air, poly_cp, poly_h, N2_HIGH, N2_LOW, O2_HIGH, O2_LOW, R_GAS};

/// Lower heating value of the diesel fuel (J/kg) and its hydrogen-to-carbon ratio.
const LHV_J_PER_KG: f64 = 42.5e6;
const H_TO_C: f64 = 1.8;

/// NASA 7-coefficient polynomials of CO2 and H2O (GRI-Mech 3.0), as those of `motored.rs`.
const CO2_LOW: [f64; 5] = [
    2.35677352,
    8.98459677e-3,
    -7.12356269e-6,
    2.45919022e-9,
    -1.43699548e-13,
];
const CO2_HIGH: [f64; 5] = [
    3.85746029,
    4.41437026e-3,
    -2.21481404e-6,
    5.23490188e-10,
    -4.72084164e-14,
];
const H2O_LOW: [f64; 5] = [
    4.19864056,
    -2.0364341e-3,
    6.52040211e-6,
    -5.48797062e-9,
    1.77197817e-12,
];
const H2O_HIGH: [f64; 5] = [
    3.03399249,
    2.17691804e-3,
    -1.64072518e-7,
    -9.7041987e-11,
    1.68200992e-14,
];

/// The stoichiometric air-fuel mass ratio of CH1.8.
fn stoichiometric_afr() -> f64 {
    let o2 = 1.0 + H_TO_C / 4.0;
    o2 * (31.9988 + 3.76 * 28.0134) / (12.011 + H_TO_C * 1.008)
}

/// The equivalence ratio of `energy_j` of fuel in `air_kg` of air.
pub fn equivalence_ratio(energy_j: f64, air_kg: f64) -> f64 {
    stoichiometric_afr() * (energy_j / LHV_J_PER_KG) / air_kg
}

/// Mole fractions of CO2, H2O, O2 and N2 of the lean products at equivalence ratio `phi`.
fn products(phi: f64) -> [f64; 4] {
    let o2 = 1.0 + H_TO_C / 4.0;
    let n = [1.0, H_TO_C / 2.0, o2 * (1.0 / phi - 1.0), 3.76 * o2 / phi];
    let total: f64 = n.iter().sum();
    n.map(|x| x / total)
}

/// The products' polynomials in the order of [`products`], for temperature `t_k`.
fn product_polys(t_k: f64) -> [&'static [f64; 5]; 4] {
    if t_k < 1000.0 {
        [&CO2_LOW, &H2O_LOW, &O2_LOW, &N2_LOW]
    } else {
        [&CO2_HIGH, &H2O_HIGH, &O2_HIGH, &N2_HIGH]
    }
}

/// Isobaric specific heat of the products (J/(kg K)).
pub fn cp_products(t_k: f64, phi: f64) -> f64 {
    let x = products(phi);
    let a = product_polys(t_k);
    (0..4).map(|i| x[i] * poly_cp(a[i], t_k)).sum::<f64>() * R_GAS
}

/// Specific enthalpy of the products (J/kg) up to a constant, continuous across 1000 K.
fn h_products(t_k: f64, phi: f64) -> f64 {
    let x = products(phi);
    let mix = |a: [&[f64; 5]; 4], t: f64| (0..4).map(|i| x[i] * poly_h(a[i], t)).sum::<f64>();
    let h = if t_k < 1000.0 {
        mix(product_polys(t_k), t_k)
    } else {
        mix(product_polys(999.0), 1000.0) + mix(product_polys(t_k), t_k)
            - mix(product_polys(t_k), 1000.0)
    };
    h * R_GAS
}

/// How much the sensible internal energy of a kilogram of charge changes (J/kg) when it turns
/// from air into products at temperature `t_k` (both counted from 298.15 K; the gas constant is
/// the same, so the enthalpies' difference is the energies').
pub fn sensible_u_change_j_per_kg(t_k: f64, phi: f64) -> f64 {
    let t0 = 298.15;
    (h_products(t_k, phi) - h_products(t0, phi)) - (h_air(t_k) - h_air(t0))
}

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

    /// The fraction of the fuel burnt at `theta_deg`.
    pub fn burnt_fraction(&self, theta_deg: f64) -> f64 {
        let x = ((theta_deg - self.start_deg) / self.duration_deg).clamp(0.0, 1.0);
        0.5 * (1.0 - (PI * x).cos())
    }

    /// The angle (deg after firing TDC) at which the fraction `x` of the fuel has burnt.
    pub fn mfb_deg(&self, x: f64) -> f64 {
        self.start_deg + self.duration_deg * (1.0 - 2.0 * x).acos() / PI
    }
}
