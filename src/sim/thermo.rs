//! The 0-D single-cylinder model: one periodic steady-state cycle of a motored cylinder.
//!
//! The state is the trapped mass m and the gas temperature T; the pressure follows from the
//! ideal gas law p = m R T / V. The energy balance of the open system,
//! `m cv dT = dQ - p dV + sum(dm_in (h_in - u)) + sum(dm_out R T)`, is integrated with RK4 on a
//! fine crank-angle grid over the whole 720 deg cycle, together with the indicated work
//! W = integral of p dV as a third state, so the IMEP is RK4-accurate.
//!
//! * Wall heat transfer: Woschni, motored (`w = 2.28 * mean piston speed` with both valves
//!   shut, `6.18 *` during gas exchange), `h = 3.26 B^-0.2 p[kPa]^0.8 T^-0.55 w^0.8`, on head,
//!   piston and liner with wall temperatures derived from the coolant and oil temperatures.
//! * Gas exchange: quasi-steady orifice flow through the intake and exhaust valves, whose
//!   effective areas follow smooth sin^2 lift curves; the orifice law is regularised near zero
//!   pressure difference so that the cylinder relaxes smoothly to the manifold pressure.
//! * Blow-by: a linear orifice to the crankcase while the cylinder pressure exceeds it.
//! * Gas properties: air with `cp(T) = 1002.5 + 275e-6 (T - 200)^2` J/(kg K), or a constant
//!   ratio of specific heats.
//!
//! The cycle is iterated from an initial guess until the state at the end of the cycle equals
//! the state at its start (relative change below 1e-13), so the stored trace is periodic.

/// Gas constant of air (J/(kg K)).
pub const R_AIR: f64 = 287.05;

/// Regularisation of the orifice law near zero pressure difference (Pa).
const ORIFICE_EPS_PA: f64 = 200.0;

/// Valve events in the cylinder's own crank angle (deg, 0 = firing TDC), as open/close pairs
/// on a continuous axis; the intake opens before gas-exchange TDC (-360 = 360).
const IVO_DEG: f64 = -370.0;
const IVC_DEG: f64 = -140.0;
const EVO_DEG: f64 = 130.0;
const EVC_DEG: f64 = 370.0;
/// Peak effective flow areas as a fraction of the piston area.
const INTAKE_AREA_FRACTION: f64 = 0.16;
const EXHAUST_AREA_FRACTION: f64 = 0.10;

/// Operating conditions of one solve, in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conditions {
    pub speed_rpm: f64,
    pub intake_pa: f64,
    pub intake_k: f64,
    pub exhaust_pa: f64,
    pub exhaust_k: f64,
    pub oil_k: f64,
    pub coolant_k: f64,
    pub crankcase_pa: f64,
    /// Effective blow-by orifice area (m^2).
    pub blowby_m2: f64,
    /// Multiplier on the Woschni coefficient (0 = adiabatic).
    pub heat_transfer_factor: f64,
    /// Constant ratio of specific heats, or `None` for air with cp(T).
    pub gamma: Option<f64>,
}

/// Speed-independent tables of one fine grid: volumes and valve areas at every half step.
#[derive(Debug, Clone)]
pub struct Layout {
    /// Own true crank angle of grid point 0 (deg).
    pub theta0_deg: f64,
    /// Fine step (deg).
    pub h_deg: f64,
    /// Grid intervals per cycle (`n * h_deg = 720`).
    pub n: usize,
    bore_m: f64,
    stroke_m: f64,
    piston_area_m2: f64,
    displacement_m3: f64,
    /// Tables at the 2n + 1 half-step points.
    v: Vec<f64>,
    dv: Vec<f64>,
    a_int: Vec<f64>,
    a_exh: Vec<f64>,
}

/// One valve's effective area at `theta` (deg), for the lift event [open, close] that may be
/// shifted by whole cycles.
fn valve_area(theta: f64, open: f64, close: f64, a_max: f64) -> f64 {
    let mut total = 0.0;
    for shift in [-720.0, 0.0, 720.0] {
        let x = (theta - open - shift) / (close - open);
        if x > 0.0 && x < 1.0 {
            // A flat-topped smooth lift curve: s (2 - s) with s = sin^2(pi x).
            let s = (std::f64::consts::PI * x).sin().powi(2);
            total += a_max * s * (2.0 - s);
        }
    }
    total
}

impl Layout {
    /// Tables for a grid starting at own true angle `theta0_deg` with `n` steps of `h_deg`.
    pub fn new(
        geometry: &crate::core::kinematics::Geometry,
        theta0_deg: f64,
        h_deg: f64,
        n: usize,
    ) -> Layout {
        let half = |i: usize| theta0_deg + i as f64 * 0.5 * h_deg;
        let ap = geometry.piston_area_m2();
        let m = 2 * n + 1;
        Layout {
            theta0_deg,
            h_deg,
            n,
            bore_m: geometry.bore_m(),
            stroke_m: 2.0 * geometry.crank_radius_m(),
            piston_area_m2: ap,
            displacement_m3: geometry.displacement_m3(),
            v: (0..m).map(|i| geometry.volume_m3(half(i))).collect(),
            dv: (0..m)
                .map(|i| geometry.dvolume_m3_per_deg(half(i)))
                .collect(),
            a_int: (0..m)
                .map(|i| valve_area(half(i), IVO_DEG, IVC_DEG, INTAKE_AREA_FRACTION * ap))
                .collect(),
            a_exh: (0..m)
                .map(|i| valve_area(half(i), EVO_DEG, EVC_DEG, EXHAUST_AREA_FRACTION * ap))
                .collect(),
        }
    }

    /// Own true crank angle of grid point `j` (deg).
    pub fn angle_deg(&self, j: usize) -> f64 {
        self.theta0_deg + j as f64 * self.h_deg
    }
}

/// A periodic steady-state cycle on the fine grid of a [`Layout`].
#[derive(Debug, Clone)]
pub struct Solution {
    /// Pressure (Pa) at grid points 0..=n.
    pub p: Vec<f64>,
    /// dp/dtheta (Pa/deg) at grid points 0..=n.
    pub dp: Vec<f64>,
    /// Indicated work from grid point 0 (J) at grid points 0..=n.
    pub w: Vec<f64>,
    /// dW/dtheta = p dV/dtheta (J/deg) at grid points 0..=n.
    pub dw: Vec<f64>,
    /// State (m, T) at the start and end of the cycle.
    pub start: (f64, f64),
    pub imep_net_bar: f64,
    pub imep_gross_bar: f64,
    pub pmax_bar: f64,
    /// Own true angle of the pressure maximum (deg).
    pub pmax_deg: f64,
}

/// Why a solve failed.
#[derive(Debug, Clone, PartialEq)]
pub enum SolveFailure {
    NonFinite { theta_deg: f64 },
    NotPeriodic { relative_change: f64 },
}

/// Gas properties: (cp, h) at T, with h the specific enthalpy (J/kg) on a fixed datum.
#[inline]
fn cp_h(t: f64, gamma: Option<f64>) -> (f64, f64) {
    match gamma {
        Some(g) => {
            let cp = g * R_AIR / (g - 1.0);
            (cp, cp * t)
        }
        None => {
            let d = t - 200.0;
            (
                1002.5 + 275e-6 * d * d,
                1002.5 * t + 275e-6 * d * d * d / 3.0,
            )
        }
    }
}

/// Derived per-solve constants.
struct Rhs<'a> {
    l: &'a Layout,
    c: Conditions,
    /// Seconds per degree.
    dt_per_deg: f64,
    /// Woschni prefactor without p and T (closed, open).
    k_closed: f64,
    k_open: f64,
    t_head: f64,
    t_piston: f64,
    t_liner: f64,
    h_int: f64,
    h_exh: f64,
    inv_a_int_max: f64,
    inv_a_exh_max: f64,
    rho_int: f64,
    rho_exh: f64,
}

/// Derivatives per degree: (dm, dT, dW) and the pressure and its derivative.
struct Deriv {
    dm: f64,
    dt: f64,
    dw: f64,
    p: f64,
    dp: f64,
}

impl<'a> Rhs<'a> {
    fn new(l: &'a Layout, c: Conditions) -> Self {
        let sp = 2.0 * l.stroke_m * c.speed_rpm / 60.0;
        let base = c.heat_transfer_factor * 3.26 * l.bore_m.powf(-0.2);
        Rhs {
            l,
            c,
            dt_per_deg: 1.0 / (6.0 * c.speed_rpm),
            k_closed: base * (2.28 * sp).powf(0.8),
            k_open: base * (6.18 * sp).powf(0.8),
            t_head: c.coolant_k + 20.0,
            t_piston: c.oil_k + 30.0,
            t_liner: c.coolant_k + 10.0,
            inv_a_int_max: 1.0 / (INTAKE_AREA_FRACTION * l.piston_area_m2),
            inv_a_exh_max: 1.0 / (EXHAUST_AREA_FRACTION * l.piston_area_m2),
            h_int: cp_h(c.intake_k, c.gamma).1,
            h_exh: cp_h(c.exhaust_k, c.gamma).1,
            rho_int: c.intake_pa / (R_AIR * c.intake_k),
            rho_exh: c.exhaust_pa / (R_AIR * c.exhaust_k),
        }
    }

    /// Mass flow (kg/s, positive into the cylinder) and enthalpy flow (W, relative to the
    /// cylinder's internal energy) through an orifice to a reservoir.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn orifice(
        cda: f64,
        p_res: f64,
        rho_res: f64,
        h_res: f64,
        p: f64,
        t: f64,
        h_cyl: f64,
    ) -> (f64, f64) {
        let dp = p_res - p;
        if dp >= 0.0 {
            let mdot = cda * (2.0 * rho_res).sqrt() * dp / (dp + ORIFICE_EPS_PA).sqrt();
            (mdot, mdot * (h_res - h_cyl + R_AIR * t))
        } else {
            let rho = p / (R_AIR * t);
            let mdot = cda * (2.0 * rho).sqrt() * dp / (ORIFICE_EPS_PA - dp).sqrt();
            (mdot, mdot * R_AIR * t)
        }
    }

    #[inline]
    fn eval(&self, i2: usize, m: f64, t: f64) -> Deriv {
        let l = self.l;
        let v = l.v[i2];
        let dv = l.dv[i2];
        let ai = l.a_int[i2];
        let ae = l.a_exh[i2];
        let p = m * R_AIR * t / v;
        let (cp, h_cyl) = cp_h(t, self.c.gamma);
        let cv = cp - R_AIR;
        // The Woschni velocity coefficient moves from its closed to its gas-exchange value as
        // the valves open, continuously so that the right-hand side has no jump.
        let open = (ai * self.inv_a_int_max + ae * self.inv_a_exh_max).min(1.0);
        let k = self.k_closed + open * (self.k_open - self.k_closed);
        let hc = if k > 0.0 {
            k * (0.8 * (p * 1e-3).ln() - 0.55 * t.ln()).exp()
        } else {
            0.0
        };
        let ap = l.piston_area_m2;
        let a_liner = 4.0 * v / l.bore_m;
        let q_w =
            -hc * (ap * (2.0 * t - self.t_head - self.t_piston) + a_liner * (t - self.t_liner));
        let mut mdot = 0.0;
        let mut hdot = 0.0;
        if ai > 0.0 {
            let (md, hd) =
                Self::orifice(ai, self.c.intake_pa, self.rho_int, self.h_int, p, t, h_cyl);
            mdot += md;
            hdot += hd;
        }
        if ae > 0.0 {
            let (md, hd) =
                Self::orifice(ae, self.c.exhaust_pa, self.rho_exh, self.h_exh, p, t, h_cyl);
            mdot += md;
            hdot += hd;
        }
        if self.c.blowby_m2 > 0.0 && p > self.c.crankcase_pa {
            let md = -0.685 * self.c.blowby_m2 * (p - self.c.crankcase_pa) / (R_AIR * t).sqrt();
            mdot += md;
            hdot += md * R_AIR * t;
        }
        let s = self.dt_per_deg;
        let dm = mdot * s;
        let dt = ((q_w + hdot) * s - p * dv) / (m * cv);
        Deriv {
            dm,
            dt,
            dw: p * dv,
            p,
            dp: p * (dm / m + dt / t - dv / v),
        }
    }
}

/// Cubic Hermite interpolation on [0, 1] (values y0, y1, derivatives times the interval d0, d1).
#[inline]
pub fn hermite(y0: f64, y1: f64, d0: f64, d1: f64, s: f64) -> f64 {
    let s2 = s * s;
    let s3 = s2 * s;
    (2.0 * s3 - 3.0 * s2 + 1.0) * y0
        + (s3 - 2.0 * s2 + s) * d0
        + (-2.0 * s3 + 3.0 * s2) * y1
        + (s3 - s2) * d1
}

/// Position in [0, 1] of the maximum of the cubic Hermite segment, when its derivative changes
/// sign from positive to non-positive inside.
pub fn hermite_max(y0: f64, y1: f64, d0: f64, d1: f64) -> f64 {
    // Derivative of the Hermite cubic: a s^2 + b s + c.
    let a = 6.0 * y0 + 3.0 * d0 - 6.0 * y1 + 3.0 * d1;
    let b = -6.0 * y0 - 4.0 * d0 + 6.0 * y1 - 2.0 * d1;
    let c = d0;
    if a.abs() < 1e-300 {
        return if b != 0.0 {
            (-c / b).clamp(0.0, 1.0)
        } else {
            0.5
        };
    }
    let disc = (b * b - 4.0 * a * c).max(0.0).sqrt();
    let r1 = (-b + disc) / (2.0 * a);
    let r2 = (-b - disc) / (2.0 * a);
    // The maximum is the root where the second derivative 2 a s + b is negative.
    let pick = if 2.0 * a * r1 + b < 0.0 { r1 } else { r2 };
    pick.clamp(0.0, 1.0)
}

impl Solution {
    /// Value and derivative interpolation of any grid quantity at own true angle `theta`.
    fn interp(l: &Layout, y: &[f64], dy: &[f64], theta: f64) -> f64 {
        let x = (theta - l.theta0_deg) / l.h_deg;
        let j = (x.floor().max(0.0) as usize).min(l.n - 1);
        let s = x - j as f64;
        hermite(y[j], y[j + 1], dy[j] * l.h_deg, dy[j + 1] * l.h_deg, s)
    }

    /// Indicated work from grid point 0 to own true angle `theta` (J); `theta` within the grid.
    pub fn work_at(&self, l: &Layout, theta: f64) -> f64 {
        Self::interp(l, &self.w, &self.dw, theta)
    }
}

/// The pressure maximum of a trace given on a grid: (pmax in Pa, own true angle in deg).
pub fn find_pmax(l: &Layout, p: impl Fn(usize) -> f64, dp: impl Fn(usize) -> f64) -> (f64, f64) {
    find_pmax_in(l, p, dp, 0..l.n + 1)
}

/// The pressure maximum within the grid points `range` (see [`find_pmax`]).
pub fn find_pmax_in(
    l: &Layout,
    p: impl Fn(usize) -> f64,
    dp: impl Fn(usize) -> f64,
    range: std::ops::Range<usize>,
) -> (f64, f64) {
    let mut jm = range.start;
    let mut pm = f64::MIN;
    for j in range {
        let v = p(j);
        if v > pm {
            pm = v;
            jm = j;
        }
    }
    // Refine on the segment where dp/dtheta changes sign.
    let j0 = if dp(jm) >= 0.0 {
        jm
    } else {
        jm.saturating_sub(1)
    };
    let j0 = j0.min(l.n - 1);
    let h = l.h_deg;
    let (y0, y1, d0, d1) = (p(j0), p(j0 + 1), dp(j0) * h, dp(j0 + 1) * h);
    let s = hermite_max(y0, y1, d0, d1);
    let val = hermite(y0, y1, d0, d1, s);
    if val >= pm {
        (val, l.angle_deg(j0) + s * h)
    } else {
        (pm, l.angle_deg(jm))
    }
}

/// Solves one periodic cycle; `init` is a starting state (m, T) at grid point 0.
pub fn solve(
    l: &Layout,
    c: Conditions,
    init: Option<(f64, f64)>,
) -> Result<Solution, SolveFailure> {
    let rhs = Rhs::new(l, c);
    let n = l.n;
    let (mut m0, mut t0) = init.unwrap_or_else(|| {
        let t = c.intake_k + 20.0;
        (c.exhaust_pa * l.v[0] / (R_AIR * t), t)
    });
    let mut p = vec![0.0; n + 1];
    let mut dp = vec![0.0; n + 1];
    let mut w = vec![0.0; n + 1];
    let mut dw = vec![0.0; n + 1];
    let h = l.h_deg;
    let max_passes = 80;
    let mut last_change = f64::INFINITY;
    for _ in 0..max_passes {
        let (mut m, mut t, mut wk) = (m0, t0, 0.0);
        for j in 0..n {
            let i2 = 2 * j;
            let k1 = rhs.eval(i2, m, t);
            p[j] = k1.p;
            dp[j] = k1.dp;
            w[j] = wk;
            dw[j] = k1.dw;
            let k2 = rhs.eval(i2 + 1, m + 0.5 * h * k1.dm, t + 0.5 * h * k1.dt);
            let k3 = rhs.eval(i2 + 1, m + 0.5 * h * k2.dm, t + 0.5 * h * k2.dt);
            let k4 = rhs.eval(i2 + 2, m + h * k3.dm, t + h * k3.dt);
            m += h / 6.0 * (k1.dm + 2.0 * k2.dm + 2.0 * k3.dm + k4.dm);
            t += h / 6.0 * (k1.dt + 2.0 * k2.dt + 2.0 * k3.dt + k4.dt);
            wk += h / 6.0 * (k1.dw + 2.0 * k2.dw + 2.0 * k3.dw + k4.dw);
            if !(m.is_finite() && t.is_finite() && m > 0.0 && t > 0.0) {
                return Err(SolveFailure::NonFinite {
                    theta_deg: l.angle_deg(j + 1),
                });
            }
        }
        let end = rhs.eval(2 * n, m, t);
        p[n] = end.p;
        dp[n] = end.dp;
        w[n] = wk;
        dw[n] = end.dw;
        let change = ((m - m0) / m0).abs().max(((t - t0) / t0).abs());
        last_change = change;
        if change < 1e-13 {
            let vd = l.displacement_m3;
            let sol_w = Solution {
                imep_net_bar: wk / vd * 1e-5,
                imep_gross_bar: 0.0,
                pmax_bar: 0.0,
                pmax_deg: 0.0,
                start: (m0, t0),
                p,
                dp,
                w,
                dw,
            };
            let gross = sol_w.work_at(l, 180.0) - sol_w.work_at(l, -180.0);
            let (pm, pdeg) = find_pmax(l, |j| sol_w.p[j], |j| sol_w.dp[j]);
            return Ok(Solution {
                imep_gross_bar: gross / vd * 1e-5,
                pmax_bar: pm * 1e-5,
                pmax_deg: pdeg,
                ..sol_w
            });
        }
        m0 = m;
        t0 = t;
    }
    Err(SolveFailure::NotPeriodic {
        relative_change: last_change,
    })
}
