//! Combustion of a fired cycle: the net apparent heat release, the burn angles, the pressure
//! rise rate and the misfire and partial-burn flags (`engine.fired = true`, `[combustion]`).
//!
//! Single zone, first law, on the aligned, pegged and filtered pressure of one cylinder:
//!
//! ```text
//!  dQ/dtheta = gamma/(gamma - 1) p dV/dtheta + 1/(gamma - 1) V dp/dtheta      (J/deg)
//! ```
//!
//! `dV/dtheta` is the exact kinematic derivative, `dp/dtheta` the central difference. The heat
//! released `Q(theta)` is the trapezoid integral of the rate from `start_deg` to `end_deg`.
//! It is *net* and *apparent*: the wall heat loss, the crevices and blow-by are in it, not
//! added back. So it lies below the fuel's chemical energy, and before the start of combustion
//! it falls (the charge loses heat to the walls).
//!
//! - **Start of combustion** (`soc_deg`): the minimum of `Q` before its maximum.
//! - **Heat released** (`heat_release_j`): the maximum of `Q` less that minimum.
//! - **MFB x** (`mfb5_deg` … `mfb90_deg`): the first angle after the start at which `Q` has
//!   risen by the fraction x of the heat released, linearly interpolated between samples.
//! - **Burn duration** (`burn_10_90_deg`): MFB90 less MFB10.
//! - **Peak pressure rise rate** (`dpdtheta_max_bar_per_deg`) and its angle, over the window.
//!
//! The ratio of specific heats is `combustion.gamma` where given. Otherwise it is gamma(T) of
//! air, `c_p / (c_p - R)` with the ideal-gas c_p(T) of air as the cubic of the standard
//! thermodynamics tables (Cengel and Boles, Table A-2c; Moran and Shapiro):
//! `c_p = 28.11 + 0.1967e-2 T + 0.4802e-5 T^2 - 1.966e-9 T^3` kJ/(kmol K), fitted from 273 to
//! 1800 K within 0.72 %, and held at its 1800 K value above that. A diesel charge at part load
//! is mostly air (lambda 1.5 to 6), so this is the gas the first law sees; a correlation fitted
//! to stoichiometric burnt gas (Brunt, Rai and Emtage's, 1.29 at 1000 K where air has 1.34) put
//! the MFB50 of such burns up to 2.7 deg early. T is the mass-averaged charge temperature of
//! the ideal gas law, `T = T_ivc p V / (p_ivc V_ivc)`, from the charge's state at `ivc_deg`:
//! its pressure there (the mean of five samples) and `ivc_temperature_c`. A 50 K error in the
//! charge temperature at IVC moves gamma by about 0.01 near TDC.
//!
//! **Misfire** means no combustion was found. The test is the pressure ratio: the pressure over
//! the motored pressure, the polytropic extension of the window's first state (its pressure
//! the mean of five samples) with the cycle's compression exponent. A cycle whose highest ratio
//! in the window (on a grid of about 2 deg) stays below `misfire_pressure_ratio` is a misfire:
//! its burn angles are null. A motored cycle's ratio stays at 1 or just above it; the test
//! needs no other cycle, so the first cycle of a run is judged like any other.
//!
//! **Partial burn**: the heat released is below `partial_burn_fraction` of the median over the
//! cylinder's last `window_cycles` cycles that were not misfires. It is judged once five such
//! cycles are in the window.
//!
//! Where the method stops: at 720 pulses per revolution the angle-clocked samples lie 0.5 deg
//! apart, 14 us at 6000 rpm. The knock band of a cylinder (5 to 20 kHz) lies above the
//! Nyquist frequency of that clock at most speeds, and the pressure filter takes it out. So
//! there is no knock analysis here.

use std::collections::VecDeque;
use std::ops::Range;

use serde::{Deserialize, Serialize};

use super::trace::Volumes;

/// `[combustion]`, used where `engine.fired = true`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CombustionSpec {
    /// Start of the heat-release window (deg, true crank angle, after firing TDC; negative
    /// before it). It must lie before the start of combustion.
    #[serde(default = "default_start")]
    pub start_deg: f64,
    /// End of the heat-release window (deg after firing TDC), after the end of combustion and
    /// before the exhaust valve opens.
    #[serde(default = "default_end")]
    pub end_deg: f64,
    /// A constant ratio of specific heats; absent, gamma(T) of the charge (see the module).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma: Option<f64>,
    /// Intake valve closing (deg after firing TDC): the reference state of the charge
    /// temperature for gamma(T).
    #[serde(default = "default_ivc")]
    pub ivc_deg: f64,
    /// The charge temperature at intake valve closing (C), for gamma(T).
    #[serde(default = "default_ivc_temperature")]
    pub ivc_temperature_c: f64,
    /// A cycle whose highest pressure ratio (pressure over motored pressure) in the window
    /// stays below this is a misfire.
    #[serde(default = "default_misfire_ratio")]
    pub misfire_pressure_ratio: f64,
    /// A cycle that released less heat than this fraction of the window's median is a partial
    /// burn.
    #[serde(default = "default_partial")]
    pub partial_burn_fraction: f64,
    /// Cycles in the median of the heat released and in the COV and LNV of IMEPn.
    #[serde(default = "default_window")]
    pub window_cycles: u32,
}

fn default_start() -> f64 {
    -40.0
}
fn default_end() -> f64 {
    100.0
}
fn default_ivc() -> f64 {
    -140.0
}
fn default_ivc_temperature() -> f64 {
    60.0
}
fn default_misfire_ratio() -> f64 {
    1.05
}
fn default_partial() -> f64 {
    0.5
}
fn default_window() -> u32 {
    100
}

impl Default for CombustionSpec {
    fn default() -> Self {
        CombustionSpec {
            start_deg: default_start(),
            end_deg: default_end(),
            gamma: None,
            ivc_deg: default_ivc(),
            ivc_temperature_c: default_ivc_temperature(),
            misfire_pressure_ratio: default_misfire_ratio(),
            partial_burn_fraction: default_partial(),
            window_cycles: default_window(),
        }
    }
}

/// Samples averaged for the pressure at the window's start.
const STATE_SAMPLES: usize = 5;

/// Cycles of a cylinder that must be in the window before a partial burn is judged.
const PARTIAL_MIN_CYCLES: usize = 5;

impl CombustionSpec {
    /// Whether the table is the default (then it is left out of the effective config).
    pub fn is_default(&self) -> bool {
        *self == CombustionSpec::default()
    }

    /// Every problem with the table, as (key under `combustion.`, message).
    pub fn validate(&self) -> Vec<(&'static str, String)> {
        let mut p = Vec::new();
        if !(self.start_deg.is_finite() && self.start_deg > -180.0 && self.start_deg < 0.0) {
            p.push((
                "start_deg",
                format!(
                    "= {}: must lie between -180 and 0 deg (before firing TDC)",
                    self.start_deg
                ),
            ));
        }
        if !(self.end_deg.is_finite() && self.end_deg > 0.0 && self.end_deg < 180.0) {
            p.push((
                "end_deg",
                format!(
                    "= {}: must lie between 0 and 180 deg after firing TDC",
                    self.end_deg
                ),
            ));
        }
        if let Some(g) = self.gamma {
            if !(g > 1.0 && g < 1.67) {
                p.push(("gamma", format!("= {g}: must lie between 1 and 1.67")));
            }
        }
        if !(self.ivc_deg.is_finite() && self.ivc_deg >= -180.0 && self.ivc_deg < self.start_deg) {
            p.push((
                "ivc_deg",
                format!(
                    "= {}: must lie between -180 deg and start_deg ({})",
                    self.ivc_deg, self.start_deg
                ),
            ));
        }
        if !(self.ivc_temperature_c.is_finite() && self.ivc_temperature_c > -273.15) {
            p.push((
                "ivc_temperature_c",
                format!("= {}: must be above -273.15 C", self.ivc_temperature_c),
            ));
        }
        if !(self.misfire_pressure_ratio.is_finite() && self.misfire_pressure_ratio > 1.0) {
            p.push((
                "misfire_pressure_ratio",
                format!("= {}: must be more than 1", self.misfire_pressure_ratio),
            ));
        }
        if !(self.partial_burn_fraction >= 0.0 && self.partial_burn_fraction < 1.0) {
            p.push((
                "partial_burn_fraction",
                format!("= {}: must lie in [0, 1)", self.partial_burn_fraction),
            ));
        }
        if self.window_cycles < 2 {
            p.push((
                "window_cycles",
                format!("= {}: at least 2", self.window_cycles),
            ));
        }
        p
    }
}

/// The ratio of specific heats of air at temperature `t_k` (K): the tables' cubic c_p(T)
/// (see the module), held at its ends outside 273 to 1800 K, where it was fitted.
pub fn gamma_air(t_k: f64) -> f64 {
    /// The molar gas constant (kJ/(kmol K)).
    const R: f64 = 8.314_462_618;
    let t = t_k.clamp(273.0, 1800.0);
    let cp = 28.11 + t * (0.1967e-2 + t * (0.4802e-5 - t * 1.966e-9));
    cp / (cp - R)
}

/// The charge's gas constant times its mass (J/K), from its state at IVC: the pressure there
/// (the mean of a few samples) and `ivc_temperature_c`.
fn charge_mr(p_bar: &[f64], vol: &Volumes, spec: &CombustionSpec) -> f64 {
    let j = vol.range([spec.ivc_deg, spec.ivc_deg + vol.step_deg]).start;
    let j = j.min(vol.len() - 1);
    state_pressure(p_bar, j, p_bar.len()) * 1e5 * vol.v(j) / (spec.ivc_temperature_c + 273.15)
}

/// The pressure of a state at sample `j` (bar): the mean of the few samples around it, before
/// `end`, so that one sample's noise does not decide it.
fn state_pressure(p_bar: &[f64], j: usize, end: usize) -> f64 {
    let r = j.saturating_sub(STATE_SAMPLES / 2)..(j + STATE_SAMPLES / 2 + 1).min(end);
    p_bar[r.clone()].iter().sum::<f64>() / r.len() as f64
}

/// The combustion of one cylinder cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Burn {
    /// Net apparent heat released (J): the rise of the cumulative heat release from the start
    /// of combustion to its maximum.
    pub heat_release_j: f64,
    /// Start of combustion and the burn angles (deg after firing TDC); null for a misfire.
    pub soc_deg: Option<f64>,
    /// MFB 5, 10, 50 and 90.
    pub mfb_deg: [Option<f64>; 4],
    pub dpdtheta_max_bar_per_deg: f64,
    pub dpdtheta_max_deg: f64,
    /// The highest ratio of the pressure over the motored pressure in the window (on a grid
    /// of about 2 deg), up to the first that reaches `misfire_pressure_ratio`: for a cycle
    /// that burns, that first ratio; for a misfire, the window's highest.
    pub pressure_ratio_max: f64,
    pub misfire: bool,
}

/// The mass fractions burnt of [`Burn::mfb_deg`].
pub const MFB_FRACTIONS: [f64; 4] = [0.05, 0.10, 0.50, 0.90];

impl Burn {
    /// MFB90 less MFB10 (deg).
    pub fn burn_10_90_deg(&self) -> Option<f64> {
        Some(self.mfb_deg[3]? - self.mfb_deg[1]?)
    }
}

/// The heat release of one cylinder cycle, sample by sample over the window: reused from
/// cycle to cycle.
#[derive(Debug, Clone, Default)]
pub struct HeatRelease {
    /// The window's first sample in the cycle's trace.
    pub first: usize,
    /// The heat-release rate (J/deg) at the window's samples.
    pub rate_j_per_deg: Vec<f64>,
    /// The heat released since the window's start (J).
    pub cumulative_j: Vec<f64>,
    /// The volumes (m^3) and their derivatives (m^3/deg) at the window's samples, where the
    /// core's view of them is shifted (else the table's own are read).
    volumes: [Vec<f64>; 2],
}

/// The heat release of one cylinder cycle into `heat`, and its burn: `p_bar` (pegged,
/// absolute, finite) at the samples of `vol`, `n_comp` the cycle's compression exponent (1.32
/// where it has none). `None` when the window holds fewer than three samples inside the trace.
pub fn analyze(
    p_bar: &[f64],
    vol: &Volumes,
    n_comp: Option<f64>,
    spec: &CombustionSpec,
    heat: &mut HeatRelease,
) -> Option<Burn> {
    let all = vol.range([spec.start_deg, spec.end_deg]);
    // The central difference needs a neighbour on each side.
    let (lo, hi) = (all.start.max(1), all.end.min(p_bar.len().saturating_sub(1)));
    if hi < lo + 3 {
        return None;
    }
    let step = vol.step_deg;
    let HeatRelease {
        first,
        rate_j_per_deg: rate,
        cumulative_j: cumulative,
        volumes,
    } = heat;
    // The volumes at the window's samples, from `lo` on.
    let [v, dv] = window_volumes(vol, lo..hi, volumes);
    let n = n_comp.filter(|x| x.is_finite() && *x > 1.0).unwrap_or(1.32);
    // The window's first state, from which the motored pressure of the misfire test starts.
    let (p0, v0) = (state_pressure(p_bar, lo, hi), v[0]);
    let mr = match spec.gamma {
        Some(_) => f64::NAN,
        None => charge_mr(p_bar, vol, spec),
    };
    *first = lo;
    rate.clear();
    rate.resize(hi - lo, 0.0);
    let window = Window {
        p_bar,
        v,
        dv,
        lo,
        step,
    };
    match spec.gamma {
        Some(g) => window.rates(rate, |_| g),
        None => window.rates(rate, |t| gamma_air(t / mr)),
    }
    // The peak pressure rise: the largest central difference, on its own pass so that the
    // rates above run without a branch.
    let mut dp_max = (f64::NEG_INFINITY, lo);
    for j in lo..hi {
        let d = p_bar[j + 1] - p_bar[j - 1];
        if d > dp_max.0 {
            dp_max = (d, j);
        }
    }
    let dp_max = (dp_max.0 / (2.0 * step), dp_max.1);
    // The cumulative heat release, its maximum and the minimum before it.
    cumulative.clear();
    cumulative.push(0.0);
    let mut q = 0.0;
    let (mut q_max, mut j_max) = (0.0, 0);
    for i in 1..rate.len() {
        q += 0.5 * (rate[i - 1] + rate[i]) * step;
        cumulative.push(q);
        if q > q_max {
            (q_max, j_max) = (q, i);
        }
    }
    let (mut q_min, mut j_min) = (0.0, 0);
    for (i, &x) in cumulative.iter().enumerate().take(j_max + 1) {
        if x < q_min {
            (q_min, j_min) = (x, i);
        }
    }
    let released = q_max - q_min;
    // The highest pressure ratio on a grid of about 2 deg: the ratio is smooth, and the
    // motored pressure is a power per point. (The table's ln V is not read: a shifted view
    // gives it only to first order.) The scan stops at
    // the first ratio that shows combustion: the flag needs no more, and a burning cycle then
    // pays for about a third of the window's powers.
    let stride = ((2.0 / step).round() as usize).max(1);
    let mut ratio = f64::NEG_INFINITY;
    for j in (lo..hi).step_by(stride) {
        ratio = ratio.max(p_bar[j] / (p0 * (n * (v0 / v[j - lo]).ln()).exp()));
        if ratio >= spec.misfire_pressure_ratio {
            break;
        }
    }
    let misfire = !(ratio >= spec.misfire_pressure_ratio && released > 0.0);
    let angle = |i: f64| vol.angle_deg(lo) + i * step;
    // The start holds Q's minimum, so the first sample at a target lies after it; the targets
    // rise with the fraction, so one scan finds them all.
    let mut mfb_deg = [None; 4];
    if !misfire {
        let mut i = j_min + 1;
        for (out, x) in mfb_deg.iter_mut().zip(MFB_FRACTIONS) {
            let target = q_min + x * released;
            let reached = |i: usize| cumulative[i] >= target;
            while i <= j_max && !reached(i) {
                i += 1;
            }
            if i > j_max {
                break;
            }
            let (a, b) = (cumulative[i - 1], cumulative[i]);
            *out = Some(angle((i - 1) as f64 + (target - a) / (b - a)));
        }
    }
    Some(Burn {
        heat_release_j: released,
        soc_deg: (!misfire).then(|| angle(j_min as f64)),
        mfb_deg,
        dpdtheta_max_bar_per_deg: dp_max.0,
        dpdtheta_max_deg: vol.angle_deg(dp_max.1),
        pressure_ratio_max: ratio,
        misfire,
    })
}

/// The stage's state in the core: its scratch and the engine's IMEPn window.
#[derive(Debug, Clone, Default)]
pub struct Stage {
    pub heat: HeatRelease,
    pub stability: ImepStability,
    /// The last cycle misfired or burnt partly in a cylinder whose expansion stroke reaches
    /// past its window: the next cycle's torque lacks that work.
    pub carries_to_next: bool,
}

/// The volumes and their derivatives at the samples `r`: the table's own slices, or, for a
/// shifted view, the view's values written into `out` (for the window only, not the cycle).
fn window_volumes<'a>(
    vol: &Volumes<'a>,
    r: Range<usize>,
    out: &'a mut [Vec<f64>; 2],
) -> [&'a [f64]; 2] {
    match vol.parts() {
        (t, None) => [&t.v_m3[r.clone()], &t.dv_m3_per_deg[r]],
        (_, Some(_)) => {
            let [v, dv] = out;
            vol.write(r, v, dv);
            [v, dv]
        }
    }
}

/// The samples of a heat-release window: the pressure of the cycle's trace, the volumes from
/// its first sample `lo` on.
struct Window<'a> {
    p_bar: &'a [f64],
    v: &'a [f64],
    dv: &'a [f64],
    lo: usize,
    step: f64,
}

impl Window<'_> {
    /// The heat-release rate (J/deg) at each of the window's samples into `out`, with the
    /// ratio of specific heats `gamma(p V)` (p in Pa, V in m^3).
    #[inline(always)]
    fn rates(&self, out: &mut [f64], gamma: impl Fn(f64) -> f64) {
        let (p, v, dv) = (self.p_bar, self.v, self.dv);
        for (i, r) in out.iter_mut().enumerate() {
            let j = self.lo + i;
            let dp_bar = (p[j + 1] - p[j - 1]) / (2.0 * self.step);
            let p_pa = p[j] * 1e5;
            let g = gamma(p_pa * v[i]);
            *r = (g * p_pa * dv[i] + v[i] * dp_bar * 1e5) / (g - 1.0);
        }
    }
}

/// The heat released by a cylinder's last cycles that were not misfires: the reference of
/// the partial-burn test, kept in arrival order and sorted.
#[derive(Debug, Clone, Default)]
pub struct BurnHistory {
    released_j: VecDeque<f64>,
    sorted: Vec<f64>,
}

impl BurnHistory {
    /// Whether `burn` released less than `fraction` of the window's median (judged once the
    /// window holds [`PARTIAL_MIN_CYCLES`] cycles), then takes it into the window.
    pub fn partial_burn(&mut self, burn: &Burn, spec: &CombustionSpec) -> bool {
        if burn.misfire {
            return false;
        }
        let partial = self.released_j.len() >= PARTIAL_MIN_CYCLES
            && self
                .median()
                .is_some_and(|m| burn.heat_release_j < spec.partial_burn_fraction * m);
        if self.released_j.len() >= spec.window_cycles as usize {
            if let Some(old) = self.released_j.pop_front() {
                let at = self.sorted.partition_point(|x| x.total_cmp(&old).is_lt());
                self.sorted.remove(at);
            }
        }
        let x = burn.heat_release_j;
        self.released_j.push_back(x);
        let at = self.sorted.partition_point(|y| y.total_cmp(&x).is_lt());
        self.sorted.insert(at, x);
        partial
    }

    fn median(&self) -> Option<f64> {
        let n = self.sorted.len();
        match n {
            0 => None,
            _ if n % 2 == 1 => Some(self.sorted[n / 2]),
            _ => Some(0.5 * (self.sorted[n / 2 - 1] + self.sorted[n / 2])),
        }
    }
}

/// The engine IMEPn of the last `window_cycles` fired cycles: its COV and its lowest
/// normalized value.
#[derive(Debug, Clone, Default)]
pub struct ImepStability {
    imep_bar: VecDeque<f64>,
}

impl ImepStability {
    /// Takes a cycle's IMEPn into the window; returns the COV (%) and LNV (%) over it, `None`
    /// with fewer than two cycles or a mean at or below zero.
    pub fn push(&mut self, imep_net_bar: Option<f64>, window: u32) -> Option<(f64, f64)> {
        if let Some(x) = imep_net_bar.filter(|x| x.is_finite()) {
            if self.imep_bar.len() >= window as usize {
                self.imep_bar.pop_front();
            }
            self.imep_bar.push_back(x);
        }
        let n = self.imep_bar.len();
        if n < 2 {
            return None;
        }
        let mean = self.imep_bar.iter().sum::<f64>() / n as f64;
        if mean <= 0.0 {
            return None;
        }
        let var = self
            .imep_bar
            .iter()
            .map(|x| (x - mean) * (x - mean))
            .sum::<f64>()
            / (n - 1) as f64;
        let min = self.imep_bar.iter().copied().fold(f64::INFINITY, f64::min);
        Some((100.0 * var.sqrt() / mean, 100.0 * min / mean))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::kinematics::Geometry;
    use crate::core::trace::VolumeTable;
    use crate::core::volumes::BaseVolumes;

    fn geometry() -> Geometry {
        Geometry::new(86.0, 75.0, 118.0, 0.0, 17.0).unwrap()
    }

    /// The pressure of an ideal gas of constant `gamma` that receives the heat `q(theta)`
    /// (J), integrated from the first law with RK4 on a fine grid and sampled every `step`.
    fn first_law(gamma: f64, q_rate: impl Fn(f64) -> f64, step: f64) -> (Vec<f64>, VolumeTable) {
        let g = geometry();
        let n = (720.0 / step).round() as usize;
        let vol = VolumeTable::new(&g, -360.0, step, n + 1);
        let fine = 100;
        let h = step / fine as f64;
        let dp = |th: f64, p: f64| {
            let (v, dv) = (g.volume_m3(th), g.dvolume_m3_per_deg(th));
            ((gamma - 1.0) * q_rate(th) - gamma * p * dv) / v
        };
        // Closed from -180 deg at 1 bar; before it the pressure is held.
        let mut p = vec![1.0; n + 1];
        let j0 = ((-180.0 + 360.0) / step) as usize;
        let mut x = 1e5;
        for (j, out) in p.iter_mut().enumerate().take(n + 1).skip(j0) {
            *out = x / 1e5;
            let th0 = -360.0 + j as f64 * step;
            for k in 0..fine {
                let th = th0 + k as f64 * h;
                let k1 = dp(th, x);
                let k2 = dp(th + h / 2.0, x + h / 2.0 * k1);
                let k3 = dp(th + h / 2.0, x + h / 2.0 * k2);
                let k4 = dp(th + h, x + h * k3);
                x += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
            }
        }
        (p, vol)
    }

    fn spec(gamma: f64) -> CombustionSpec {
        CombustionSpec {
            gamma: Some(gamma),
            ..CombustionSpec::default()
        }
    }

    #[test]
    fn an_adiabatic_compression_releases_nothing_and_is_a_misfire() {
        let (p, vol) = first_law(1.35, |_| 0.0, 0.5);
        let b = analyze(
            &p,
            &vol.view(),
            Some(1.35),
            &spec(1.35),
            &mut HeatRelease::default(),
        )
        .unwrap();
        assert!(b.misfire, "{b:?}");
        assert!(b.heat_release_j.abs() < 1.0, "{b:?}");
        assert!((b.pressure_ratio_max - 1.0).abs() < 1e-3, "{b:?}");
        assert_eq!(b.mfb_deg, [None; 4]);
    }

    #[test]
    fn the_heat_given_to_an_ideal_gas_comes_back_with_its_burn_angles() {
        // A sine burn of 800 J from -10 to +30 deg: MFB x at -10 + 40 acos(1 - 2x) / pi.
        let (start, d, q) = (-10.0, 40.0, 800.0);
        let rate = |th: f64| {
            let x = (th - start) / d;
            if (0.0..=1.0).contains(&x) {
                q * 0.5 * std::f64::consts::PI / d * (std::f64::consts::PI * x).sin()
            } else {
                0.0
            }
        };
        let (p, vol) = first_law(1.35, rate, 0.5);
        let mut heat = HeatRelease::default();
        let b = analyze(&p, &vol.view(), Some(1.35), &spec(1.35), &mut heat).unwrap();
        assert!(!b.misfire);
        assert!((b.heat_release_j - q).abs() < 0.5, "{b:?}");
        for (x, got) in MFB_FRACTIONS.iter().zip(b.mfb_deg) {
            let want = start + d * (1.0 - 2.0 * x).acos() / std::f64::consts::PI;
            let got = got.unwrap();
            assert!(
                (got - want).abs() < 0.05,
                "MFB {x}: {got} deg, want {want} deg"
            );
        }
        assert!((b.soc_deg.unwrap() - start).abs() <= 0.5, "{b:?}");
        assert_eq!(heat.rate_j_per_deg.len(), heat.cumulative_j.len());
        // The peak rise rate lies within the burn.
        assert!(
            b.dpdtheta_max_deg > start && b.dpdtheta_max_deg < start + d,
            "{b:?}"
        );
    }

    #[test]
    fn a_view_at_a_new_tdc_offset_gives_the_same_burn() {
        // The stage reads no ln V (a table without it gives the same burn), and a view of a
        // table built 0.03 deg away, shifted onto the trace's angles, gives the burn of the
        // table built there within 1e-5 deg and 1e-3 J of 400 (the step's dV/dtheta is first
        // order: 1e-4 J and 2e-6 deg measured).
        let rate = |th: f64| if (0.0..20.0).contains(&th) { 20.0 } else { 0.0 };
        let (p, vol) = first_law(1.35, rate, 0.5);
        let mut no_ln = vol.clone();
        no_ln.ln_v.iter_mut().for_each(|x| *x = f64::NAN);
        let spec = spec(1.35);
        let burn = |v: &Volumes| analyze(&p, v, None, &spec, &mut HeatRelease::default());
        let a = burn(&vol.view()).unwrap();
        assert!(!a.misfire);
        assert_eq!(a, burn(&no_ln.view()).unwrap());
        let base = BaseVolumes::new(&geometry(), -360.03, 0.5, vol.len(), 0.0);
        let shifted = base.at(0.03);
        assert!(shifted.parts().1.is_some());
        let b = burn(&shifted).unwrap();
        assert!(
            (a.heat_release_j - b.heat_release_j).abs() < 1e-3,
            "{a:?}\n{b:?}"
        );
        for (x, y) in a.mfb_deg.iter().zip(&b.mfb_deg) {
            assert!((x.unwrap() - y.unwrap()).abs() < 1e-5, "{a:?}\n{b:?}");
        }
        assert_eq!(a.dpdtheta_max_deg.to_bits(), b.dpdtheta_max_deg.to_bits());
    }

    #[test]
    fn gamma_of_air_is_that_of_the_tables() {
        // The ideal-gas properties of air of the NBS tables (Circular 564) and, above 1000 K,
        // Kyle's: gamma at 300, 600, 1000 and 1500 K, within what the fit's 0.72 % in c_p
        // makes of gamma (0.003).
        for (t, table) in [
            (300.0, 1.400),
            (600.0, 1.376),
            (1000.0, 1.336),
            (1500.0, 1.309),
        ] {
            let g = gamma_air(t);
            assert!((g - table).abs() < 0.003, "{t} K: {g}, the table {table}");
        }
        assert_eq!(gamma_air(2500.0), gamma_air(1800.0));
        assert_eq!(gamma_air(200.0), gamma_air(273.0));
    }

    fn burn(released: f64) -> Burn {
        Burn {
            heat_release_j: released,
            soc_deg: Some(-5.0),
            mfb_deg: [Some(0.0); 4],
            dpdtheta_max_bar_per_deg: 3.0,
            dpdtheta_max_deg: 2.0,
            pressure_ratio_max: 2.0,
            misfire: false,
        }
    }

    #[test]
    fn a_partial_burn_is_judged_against_the_median_of_the_window() {
        let spec = CombustionSpec::default();
        let mut h = BurnHistory::default();
        // Too few cycles yet: not judged.
        for _ in 0..PARTIAL_MIN_CYCLES {
            assert!(!h.partial_burn(&burn(100.0), &spec));
        }
        assert!(h.partial_burn(&burn(49.0), &spec));
        assert!(!h.partial_burn(&burn(51.0), &spec));
        let misfire = Burn {
            misfire: true,
            ..burn(1.0)
        };
        assert!(
            !h.partial_burn(&misfire, &spec),
            "a misfire is not also partial"
        );
    }

    #[test]
    fn the_median_follows_the_window() {
        let spec = CombustionSpec {
            window_cycles: 3,
            ..CombustionSpec::default()
        };
        let mut h = BurnHistory::default();
        for q in [5.0, 1.0, 9.0, 7.0, 7.0] {
            h.partial_burn(&burn(q), &spec);
        }
        // The window holds 9, 7, 7.
        assert_eq!(h.sorted, [7.0, 7.0, 9.0]);
        assert_eq!(h.median(), Some(7.0));
    }

    #[test]
    fn cov_and_lnv_of_imep_over_the_window() {
        let mut s = ImepStability::default();
        assert_eq!(s.push(Some(10.0), 3), None);
        s.push(Some(12.0), 3);
        // 10, 12, 8: mean 10, sample std 2, lowest 8.
        let (cov, lnv) = s.push(Some(8.0), 3).unwrap();
        assert!((cov - 20.0).abs() < 1e-12 && (lnv - 80.0).abs() < 1e-12);
        // The window drops the oldest: 12, 8, 10.
        let (cov, lnv) = s.push(Some(10.0), 3).unwrap();
        assert!((cov - 20.0).abs() < 1e-12 && (lnv - 80.0).abs() < 1e-12);
        assert_eq!(s.push(None, 3).map(|x| x.0), Some(cov));
    }
}
