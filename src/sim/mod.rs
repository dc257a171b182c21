//! The simulated rig: a motored (or pressurized-motored) engine with cylinder pressure
//! sensors, a torque flange, a crank encoder and thermocouples, emitting the same raw
//! [`Record`]s a real DAQ front end would, together with the ground truth of every cycle.
//!
//! # Conventions (relied on by the pipeline core and its accuracy tests)
//! * Crank angles are in degrees in cylinder 1's frame; cylinder k's own angle is cylinder 1's
//!   angle minus `tdc_phase_deg[k - 1]`; 0 is firing TDC. The true angle is the recorded angle
//!   plus `sim.encoder_offset_deg`, so `truth.tdc_offset_deg = encoder_offset_deg`.
//! * Nominal edge i has recorded angle `index_deg + (m0 + i) * step`, where the first edge is
//!   the grid point at or just after `cycle.start_deg - 360` (one revolution of lead-in).
//!   Engine cycle n is cylinder 1's recorded window `[start + 720 n, start + 720 (n + 1))`;
//!   cylinder k's window n is `[start + 720 n, ...)` in its own recorded frame.
//! * Every revolution (and the lead-in revolution) gives, in this order: the scalar records
//!   (temperatures, speed, CAN torque) whose timestamps fall in the revolution, sorted by
//!   time; one `Record::Encoder`; one `Record::Samples` with all fast channels.
//! * A lost edge removes its edge and its angle-clocked sample; the received edge numbers stay
//!   contiguous. An extra edge lies half-way to the next edge, has no marks, and carries a
//!   copy of the samples of the edge before it.
//! * Each cylinder's thermodynamics in its window n is the periodic steady state at cycle n's
//!   conditions (quasi-steady). Solutions are cached on a 2 rpm speed grid that contains
//!   `speed_rpm`; a drifting speed interpolates linearly between the two neighbouring nodes,
//!   and the truth is computed from exactly that interpolated trace.
//! * A `tdc_probe` channel of cylinder k reads a capacitive probe whose signal depends on that
//!   piston's position alone, symmetric about true own angle `-sim.tdc_probe_offset_deg`
//!   (without a pin offset), so `tdc.probe_offset_deg = sim.tdc_probe_offset_deg` is its
//!   correct calibration sheet.

pub mod bearings;
mod burn;
mod camshaft;
pub mod can_out;
mod params;
mod rng;
mod tdc_probe;
#[cfg(test)]
mod tests;
mod thermo;
pub mod turbo;

use std::collections::{BTreeMap, HashSet};
use std::f64::consts::PI;
use std::sync::Arc;

use serde::Serialize;
use thiserror::Error;

use crate::core::kinematics::Geometry;
use crate::core::spec::{ChannelKind, CoreSpec};
use crate::record::{mark, EncoderBlock, Record, SampleBlock, SampleClock, ScalarSample};

use burn::PressureRise;
pub use burn::{Burn, FiredParams};
pub use params::{
    validate, Component, OpenCircuit, Sampling, ScheduleStep, SimParams, SimProblem, Stage,
};
use rng::Rng;
use thermo::{Conditions, Layout, Solution};

/// Spacing of the speed grid on which cycle solutions are cached (rpm).
const SPEED_GRID_RPM: f64 = 2.0;
/// Most cached speed nodes.
const CACHE_NODES: usize = 24;
/// Largest fine grid (points per cycle).
const MAX_FINE_POINTS: usize = 2_000_000;
/// Time of the first lead-in edge, roughly (s).
const T_START_S: f64 = 1e-3;

/// Why a simulator cannot be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SimError {
    #[error("sim.{key}: entry [{cycle}, {edge}] names an edge outside the {edges_per_cycle} edges of a cycle")]
    EdgeOutOfRange {
        key: &'static str,
        cycle: u64,
        edge: u64,
        edges_per_cycle: u64,
    },
    #[error("the fine grid would have {points} points per cycle (most {max}): raise sim.fine_grid_deg or lower the encoder resolution")]
    GridTooLarge { points: usize, max: usize },
    #[error("sim.open_thermocouples: {channel:?} is not a temperature channel of [[channels]]")]
    OpenCircuitChannel { channel: String },
    #[error("the cylinder model found no periodic cycle at {speed_rpm} rpm: {detail}")]
    Solve { speed_rpm: f64, detail: String },
}

/// Truth of one cylinder in one engine cycle (its own window of that cycle).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CylinderTruth {
    pub cylinder: u32,
    pub imep_net_bar: f64,
    pub imep_gross_bar: f64,
    pub pmep_bar: f64,
    pub pmax_bar: f64,
    /// True own crank angle of the pressure maximum (deg).
    pub pmax_deg: f64,
    /// Thermodynamic loss angle (deg): `-pmax_deg`.
    pub loss_angle_deg: f64,
    /// Constant the pressure sensor adds in this window (bar); the correct pegging offset is
    /// its negative (for a unit gain).
    pub sensor_offset_bar: f64,
    /// Sensor gain factor: measured = gain * true + offset.
    pub gain: f64,
    /// A fired engine's fuel burn in this cylinder cycle; absent when motored.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub burn: Option<BurnTruth>,
}

/// The fuel burn of one fired cylinder cycle (`[sim.fired]`): the Wiebe law's burn angles and
/// heat, which a heat-release analysis of the pressure should find within its method's bias.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BurnTruth {
    pub misfire: bool,
    /// Heat released by the fuel (J); 0 for a misfire.
    pub heat_j: f64,
    /// Mass fractions burnt 10, 50 and 90 % (deg after firing TDC); absent for a misfire.
    pub mfb10_deg: Option<f64>,
    pub mfb50_deg: Option<f64>,
    pub mfb90_deg: Option<f64>,
}

/// Ground truth of one engine cycle.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CycleTruth {
    pub cycle: u64,
    /// Timestamp of the last encoder edge emitted in cylinder 1's window of this cycle (ns).
    pub t_end_ns: i64,
    /// Mean speed of this cycle, 120 / cycle duration (rpm).
    pub speed_rpm: f64,
    /// Speed at which the thermodynamics was solved (rpm); equal to `speed_rpm` within
    /// (ripple amplitude)^2.
    pub model_speed_rpm: f64,
    /// Indexed by cylinder - 1.
    pub cylinders: Vec<CylinderTruth>,
    /// Mean over all cylinders.
    pub imep_net_bar: f64,
    pub imep_gross_bar: f64,
    pub pmep_bar: f64,
    /// Highest peak pressure over the cylinders (bar).
    pub pmax_bar: f64,
    pub bmep_bar: f64,
    pub fmep_bar: f64,
    /// Cycle-mean engine-delivered flange torque (N m; negative when motored): the mean over
    /// the nominal edges of cylinder 1's window of the noise-free flange torque.
    pub torque_nm: f64,
    pub friction_torque_nm: f64,
    pub friction_power_kw: f64,
    /// The FMEP of the friction model (before the torque step), for reference (bar): the sum
    /// of the three components below.
    pub model_fmep_bar: f64,
    /// The strip-down stage (`sim.stage`).
    pub stage: Stage,
    /// The friction model's components (bar; 0 for a component the stage has removed).
    pub fmep_piston_bar: f64,
    pub fmep_valvetrain_bar: f64,
    pub fmep_bearing_bar: f64,
    /// What a `cam_torque` channel reads (N m at the camshaft): the valve-train friction over
    /// the drive ratio on average over the cycle, and its mean over `[camshaft]`'s cam event
    /// (with the valve springs' share there).
    pub cam_torque_mean_nm: f64,
    pub cam_torque_event_mean_nm: f64,
    /// The same as friction torques (N m).
    pub friction_torque_piston_nm: f64,
    pub friction_torque_valvetrain_nm: f64,
    pub friction_torque_bearing_nm: f64,
    /// The `sim.schedule` step this cycle belongs to (from 0; `None` without a schedule) and
    /// whether the schedule holds its point (`false` while it ramps towards it). After the
    /// last step the last hold goes on.
    pub schedule_step: Option<u32>,
    pub holding: bool,
    /// The `tdc.offset_deg` that makes the recorded angles true.
    pub tdc_offset_deg: f64,
    pub oil_temperature_c: f64,
    pub coolant_temperature_c: f64,
    pub manifold_pressure_bar: f64,
    /// Edges emitted for this cycle (including the lead-in for cycle 0), lost and extra ones.
    pub edges_emitted: u64,
    pub edges_lost: u64,
    pub edges_extra: u64,
}

/// Cached solutions of all grid classes at one speed node.
type SolutionSet = Arc<Vec<Solution>>;

/// The cylinder solutions of one cycle: a linear blend of two speed nodes.
#[derive(Debug, Clone)]
struct Blend {
    a: SolutionSet,
    b: Option<SolutionSet>,
    lam: f64,
}

impl Blend {
    #[inline]
    fn mix(&self, f: impl Fn(&Solution) -> f64, class: usize) -> f64 {
        let a = f(&self.a[class]);
        match &self.b {
            Some(b) => a + self.lam * (f(&b[class]) - a),
            None => a,
        }
    }
    #[inline]
    fn p(&self, class: usize, j: usize) -> f64 {
        self.mix(|s| s.p[j], class)
    }
    #[inline]
    fn dp(&self, class: usize, j: usize) -> f64 {
        self.mix(|s| s.dp[j], class)
    }
}

/// Time base of one engine cycle: the time of each of its nominal edges.
///
/// The instantaneous speed is `omega_mean * (1 + a * e(theta))`, where `e` is the kinetic
/// energy fluctuation of a flywheel driven by the cycle's indicated torque minus its mean,
/// normalised to a peak of 1, and `a = speed_ripple_pct / 100`. The speed is then lowest near
/// each firing TDC as on a real motored engine, and the torque ripple is in quadrature with
/// the speed ripple, so time averages of the torque equal angle averages (to order a^2).
#[derive(Debug, Clone)]
struct TimeBase {
    /// Time of the cycle's first nominal edge (s).
    t0_s: f64,
    /// Times of the nominal edges 0..=2E of the cycle relative to `t0_s` (s); entry 2E is the
    /// first edge of the next cycle.
    t_rel: Vec<f64>,
}

impl TimeBase {
    /// Cycle duration (s).
    fn period_s(&self) -> f64 {
        self.t_rel[self.t_rel.len() - 1]
    }

    /// Time (s) of edge position `x` (edges from the cycle's first edge; may be negative down
    /// to minus one cycle, which reuses this cycle's ripple periodically).
    fn time_at(&self, x: i64) -> f64 {
        let n = (self.t_rel.len() - 1) as i64;
        if x >= 0 {
            self.t0_s + self.t_rel[x.min(n) as usize]
        } else {
            let back = (x + n).max(0) as usize;
            self.t0_s - (self.t_rel[n as usize] - self.t_rel[back])
        }
    }

    /// Edge position (fractional, from the cycle's first edge) at time `t` (s), linear
    /// between edges; times before the cycle use its ripple periodically.
    fn position_at(&self, t: f64) -> f64 {
        let n = self.t_rel.len() - 1;
        let period = self.period_s();
        let mut rel = t - self.t0_s;
        let mut base = 0.0;
        while rel < 0.0 {
            rel += period;
            base -= n as f64;
        }
        let k = self.t_rel.partition_point(|&x| x <= rel).clamp(1, n);
        let (ta, tb) = (self.t_rel[k - 1], self.t_rel[k]);
        base + (k - 1) as f64 + ((rel - ta) / (tb - ta)).clamp(0.0, 1.0)
    }
}

/// Everything that changes from one engine cycle to the next.
#[derive(Debug, Clone)]
struct CycleState {
    /// Mean speed of the thermodynamics (rpm).
    speed_rpm: f64,
    time: TimeBase,
    blend: Blend,
    /// Friction torque (N m) including the step.
    friction_nm: f64,
    model_fmep_bar: f64,
    /// Piston group, valve train, bearings (bar).
    components_bar: [f64; 3],
    op: OpPoint,
    /// Sensor offset of each cylinder's window of this cycle (bar).
    offsets_bar: Vec<f64>,
    cylinders: Vec<CylinderTruth>,
    /// Each cylinder's pressure rise from its burn this cycle (fired engines; None for a
    /// misfire or when motored).
    rises: Vec<Option<PressureRise>>,
}

/// The operating point of one cycle: the set point of the schedule (or of `[sim]`).
#[derive(Debug, Clone, Copy, PartialEq)]
struct OpPoint {
    speed_rpm: f64,
    intake_bar: f64,
    oil_c: f64,
    coolant_c: f64,
    step: Option<u32>,
    holding: bool,
}

/// The key of the cylinder conditions apart from speed: intake pressure (mbar), oil and
/// coolant temperature (0.1 C); with a schedule they are rounded to these steps.
type CondKey = (i64, i64, i64);

/// What a fast (angle- or time-sampled) channel carries.
#[derive(Debug, Clone, Copy)]
enum Fast {
    Cylinder(usize),
    Manifold,
    Reference(usize),
    Torque,
    CamTorque,
    /// The TDC probe of cylinder k (index).
    TdcProbe(usize),
}

#[derive(Debug, Clone, Copy)]
struct FastChannel {
    index: u16,
    what: Fast,
    gain: f64,
    offset: f64,
}

/// What a slow scalar channel carries.
#[derive(Debug, Clone, Copy)]
enum Slow {
    Oil,
    Coolant,
    Speed,
    /// A main-bearing shell: the supply plus the shells' rise times this factor.
    Shell(f64),
    OilPressure,
}

#[derive(Debug, Clone)]
struct SlowChannel {
    index: u16,
    what: Slow,
    gain: f64,
    offset: f64,
    /// Lagged thermocouple reading (C).
    lagged: f64,
    /// The open-circuit windows of this thermocouple, `[from, to)` in simulated time (ns).
    open_ns: Vec<(i64, i64)>,
}

/// Per-cylinder constant layout data.
#[derive(Debug, Clone)]
struct CylLayout {
    class: usize,
    /// Fine grid index of nominal edge 0.
    j0: usize,
    /// First nominal edge of the cylinder's window 0 (may be negative).
    window0_edge: i64,
    /// dV/dphi (m^3/rad) at the 2E nominal edge positions of a cycle, by `i mod 2E`.
    dv_per_rad: Vec<f64>,
    phase_deg: f64,
}

/// The gas states and temperatures of the `[sim]` parameters, in SI units.
fn base_conditions(p: &SimParams) -> Conditions {
    Conditions {
        speed_rpm: p.speed_rpm,
        intake_pa: p.intake_pressure_bar * 1e5,
        intake_k: p.intake_temperature_c + 273.15,
        exhaust_pa: p.exhaust_pressure_bar * 1e5,
        exhaust_k: p.exhaust_temperature_c + 273.15,
        oil_k: p.oil_temperature_c + 273.15,
        coolant_k: p.coolant_temperature_c + 273.15,
        crankcase_pa: p.crankcase_pressure_bar * 1e5,
        blowby_m2: p.blowby_area_mm2 * 1e-6,
        heat_transfer_factor: p.heat_transfer_factor,
        gamma: p.gamma,
    }
}

/// The simulated rig. Build it from the core spec and the `[sim]` parameters; call [`Simulator::next_cycle`]
/// for each engine cycle.
#[derive(Debug)]
pub struct Simulator {
    p: SimParams,
    /// The camshaft drive torque of a `cam_torque` channel.
    cam: camshaft::CamDrive,
    /// True cylinder-1 angle of nominal edge 0 (deg).
    theta_true0: f64,
    geometry: Geometry,
    vd_total_m3: f64,
    flange_sign: f64,
    start_deg: f64,
    step_deg: f64,
    index_deg: f64,
    /// Edges per revolution.
    e: u64,
    /// Grid number of nominal edge 0.
    m0: i64,
    /// Grid number of the cam edge (mod 2E).
    cam_m: i64,
    /// Fine steps per edge.
    fine_m: usize,
    layouts: Vec<Layout>,
    cyls: Vec<CylLayout>,
    base: Conditions,
    cache: BTreeMap<(i64, CondKey), SolutionSet>,
    /// The solution at the set point speed, kept whatever the cache evicts.
    home: SolutionSet,
    gains: Vec<f64>,
    fast: Vec<FastChannel>,
    torque_channels: Vec<(u16, f64, f64)>,
    slow: Vec<SlowChannel>,
    missing: HashSet<(u64, u64)>,
    extra: HashSet<(u64, u64)>,
    rng_pressure: Rng,
    rng_torque: Rng,
    rng_speed: Rng,
    rng_offset: Rng,
    rng_edges: Rng,
    rng_slow: Rng,
    /// The TDC probe's signal (one model serves every cylinder with a probe).
    probe: tdc_probe::ProbeModel,
    rng_probe: Rng,
    /// The fuel burn of a fired engine (`engine.fired`), and its random stream.
    fired: Option<FiredParams>,
    rng_burn: Rng,
    // Running state.
    cycle: u64,
    speed_dev_rpm: f64,
    prev: Option<CycleState>,
    next_edge: u64,
    seq: u64,
    last_t_ns: i64,
    next_time_sample: i64,
    dt_ns: i64,
    next_slow_tick: u64,
    next_can_tick: u64,
    /// Integral of the engine torque over the current CAN interval (N m ns).
    can_integral: f64,
    /// Start of the current CAN interval (ns).
    can_bin_start: f64,
    /// The previous nominal edge (time in ns, engine torque in N m).
    can_prev: Option<(f64, f64)>,
}

fn rem(a: i64, n: i64) -> i64 {
    a.rem_euclid(n)
}

/// The motored pressure (Pa) of cylinder class `c` at own true angle `own` (any angle),
/// Hermite between the fine grid's points.
fn motored_pa(l: &Layout, blend: &Blend, c: usize, own: f64) -> f64 {
    let x = (own - l.theta0_deg).rem_euclid(720.0) / l.h_deg;
    let j = (x.floor() as usize).min(l.n - 1);
    let s = x - j as f64;
    let h = l.h_deg;
    thermo::hermite(
        blend.p(c, j),
        blend.p(c, j + 1),
        blend.dp(c, j) * h,
        blend.dp(c, j + 1) * h,
        s,
    )
}

impl Simulator {
    /// How many fine crank-angle grids the cylinders use: one per distinct fractional phase.
    pub fn fine_grids(&self) -> usize {
        self.layouts.len()
    }

    /// Builds the simulated rig for `config` and solves the steady-state cycle.
    pub fn new(rig: &CoreSpec, params: &SimParams) -> Result<Simulator, SimError> {
        let p = params.effective();
        let geometry = rig.engine.geometry;
        let enc = &rig.encoder;
        let e = enc.edges_per_rev as u64;
        let step = enc.step_deg;
        let start = rig.cycle.start_deg;
        let index_deg = enc.index_deg;
        let edges_per_cycle = 2 * e;
        for (key, list) in [
            ("missing_edges", &p.missing_edges),
            ("extra_edges", &p.extra_edges),
        ] {
            for &[cycle, edge] in list {
                if edge >= edges_per_cycle {
                    return Err(SimError::EdgeOutOfRange {
                        key,
                        cycle,
                        edge,
                        edges_per_cycle,
                    });
                }
            }
        }
        // Nominal edge 0: the first grid point at or after start - 360.
        let m0 = ((start - 360.0 - index_deg) / step - 1e-9).ceil() as i64;
        let cam_m = ((enc.cam_deg - index_deg) / step - 1e-9).ceil() as i64;
        let fine_m = ((step / p.fine_grid_deg) - 1e-9).ceil().max(1.0) as usize;
        let h = step / fine_m as f64;
        let n_fine = edges_per_cycle as usize * fine_m;
        if n_fine > MAX_FINE_POINTS {
            return Err(SimError::GridTooLarge {
                points: n_fine,
                max: MAX_FINE_POINTS,
            });
        }
        let offset = p.encoder_offset_deg;
        let theta_true0 = index_deg + m0 as f64 * step + offset;
        // Group the cylinders by the position of their samples on the fine grid.
        let mut layouts: Vec<Layout> = Vec::new();
        let mut cyls = Vec::new();
        let n_cyl = rig.engine.cylinders as usize;
        for k in 0..n_cyl {
            let phase = rig.engine.tdc_phase_deg.get(k).copied().unwrap_or(0.0);
            let own0 = theta_true0 - phase;
            let g = (own0 + 360.0).rem_euclid(h);
            let g = if h - g < 1e-9 * h { 0.0 } else { g };
            let class = match layouts
                .iter()
                .position(|l| (l.theta0_deg - (-360.0 + g)).abs() < 1e-7 * h)
            {
                Some(c) => c,
                None => {
                    layouts.push(Layout::new(&geometry, -360.0 + g, h, n_fine));
                    layouts.len() - 1
                }
            };
            let theta0 = layouts[class].theta0_deg;
            let j0 = ((own0 - theta0) / h).round() as i64;
            let j0 = rem(j0, n_fine as i64) as usize;
            let x0 = (index_deg + m0 as f64 * step - phase - start) / step;
            let window0_edge = (-x0 - 1e-9).ceil() as i64;
            let dv_per_rad = (0..edges_per_cycle)
                .map(|i| geometry.dvolume_m3_per_deg(own0 + i as f64 * step) * 180.0 / PI)
                .collect();
            cyls.push(CylLayout {
                class,
                j0,
                window0_edge,
                dv_per_rad,
                phase_deg: phase,
            });
        }
        let base = base_conditions(&p);

        let seed = p.seed;
        let mut rng_offset = Rng::new(seed, 4);
        let gains = (0..n_cyl)
            .map(|_| 1.0 + p.pressure_gain_error * rng_offset.normal())
            .collect();
        let mut fast = Vec::new();
        let mut torque_channels = Vec::new();
        let mut slow = Vec::new();
        let is_shell = |ch: &crate::core::spec::Channel| {
            ch.kind == ChannelKind::Temperature && ch.name.to_ascii_lowercase().contains("bearing")
        };
        let shells = rig.channels.iter().filter(|c| is_shell(c)).count();
        let mut shell = 0;
        for (i, ch) in rig.channels.iter().enumerate() {
            let index = i as u16;
            let what = match ch.kind {
                ChannelKind::CylinderPressure => match ch.cylinder {
                    Some(k) if (1..=n_cyl as u32).contains(&k) => {
                        Some(Fast::Cylinder(k as usize - 1))
                    }
                    _ => None,
                },
                ChannelKind::ManifoldPressure => Some(Fast::Manifold),
                ChannelKind::CamTorque => Some(Fast::CamTorque),
                // The simulated rig's encoder is its edges; it samples no encoder signal.
                ChannelKind::EncoderSignal | ChannelKind::IndexSignal | ChannelKind::CamSignal => {
                    None
                }
                ChannelKind::TdcProbe => match ch.cylinder {
                    Some(k) if (1..=n_cyl as u32).contains(&k) => {
                        Some(Fast::TdcProbe(k as usize - 1))
                    }
                    _ => None,
                },
                ChannelKind::ReferencePressure => {
                    let k = ch.cylinder.unwrap_or(1).clamp(1, n_cyl.max(1) as u32);
                    Some(Fast::Reference(k as usize - 1))
                }
                ChannelKind::Torque => {
                    if p.torque_over_can {
                        torque_channels.push((index, ch.gain, ch.offset));
                        None
                    } else {
                        Some(Fast::Torque)
                    }
                }
                ChannelKind::Temperature => {
                    let name = ch.name.to_ascii_lowercase();
                    let what = if is_shell(ch) {
                        // Spread -10 % to +10 % over the shells, so their mean rise is the
                        // model's.
                        let f = if shells > 1 {
                            0.9 + 0.2 * shell as f64 / (shells - 1) as f64
                        } else {
                            1.0
                        };
                        shell += 1;
                        Slow::Shell(f)
                    } else if name.contains("coolant") {
                        Slow::Coolant
                    } else {
                        Slow::Oil
                    };
                    // A thermocouple starts at the temperature it settles to.
                    let lagged = match what {
                        Slow::Coolant => p.coolant_temperature_c,
                        Slow::Shell(f) => p.bearing_shell_c(p.oil_temperature_c, p.speed_rpm, f),
                        _ => p.oil_temperature_c,
                    };
                    let open_ns = p
                        .open_thermocouples
                        .iter()
                        .filter(|o| o.channel == ch.name)
                        .map(|o| {
                            (
                                (o.from_s * 1e9).round() as i64,
                                (o.to_s * 1e9).round() as i64,
                            )
                        })
                        .collect();
                    slow.push(SlowChannel {
                        index,
                        what,
                        gain: ch.gain,
                        offset: ch.offset,
                        lagged,
                        open_ns,
                    });
                    None
                }
                ChannelKind::OilPressure => {
                    slow.push(SlowChannel {
                        index,
                        what: Slow::OilPressure,
                        gain: ch.gain,
                        offset: ch.offset,
                        lagged: 0.0,
                        open_ns: Vec::new(),
                    });
                    None
                }
                ChannelKind::Speed => {
                    slow.push(SlowChannel {
                        index,
                        what: Slow::Speed,
                        gain: ch.gain,
                        offset: ch.offset,
                        lagged: p.speed_rpm,
                        open_ns: Vec::new(),
                    });
                    None
                }
            };
            if let Some(what) = what {
                fast.push(FastChannel {
                    index,
                    what,
                    gain: ch.gain,
                    offset: ch.offset,
                });
            }
        }
        if let Some(o) = p.open_thermocouples.iter().find(|o| {
            !rig.channels
                .iter()
                .any(|c| c.name == o.channel && c.kind == ChannelKind::Temperature)
        }) {
            return Err(SimError::OpenCircuitChannel {
                channel: o.channel.clone(),
            });
        }
        let dt_ns = (1e9 / p.time_sample_rate_hz).round().max(1.0) as i64;
        let mut sim = Simulator {
            missing: p.missing_edges.iter().map(|&[c, e]| (c, e)).collect(),
            extra: p.extra_edges.iter().map(|&[c, e]| (c, e)).collect(),
            rng_pressure: Rng::new(seed, 1),
            rng_torque: Rng::new(seed, 2),
            rng_speed: Rng::new(seed, 3),
            rng_offset,
            rng_edges: Rng::new(seed, 5),
            rng_slow: Rng::new(seed, 6),
            probe: tdc_probe::ProbeModel::new(
                geometry.crank_radius_m(),
                geometry.conrod_m(),
                geometry.pin_offset_m(),
                p.tdc_probe_gap_mm,
                p.tdc_probe_offset_deg,
            ),
            rng_probe: Rng::new(seed, 7),
            fired: rig.combustion.is_some().then(|| p.fired.clone()),
            rng_burn: Rng::new(seed, 8),
            vd_total_m3: geometry.displacement_m3() * n_cyl as f64,
            flange_sign: rig.friction.flange_sign,
            geometry,
            start_deg: start,
            step_deg: step,
            index_deg,
            e,
            m0,
            cam_m,
            fine_m,
            layouts,
            cyls,
            base,
            cache: BTreeMap::new(),
            home: Arc::new(Vec::new()),
            cam: camshaft::CamDrive::new(
                rig.camshaft.clone(),
                &(0..n_cyl)
                    .map(|k| rig.engine.tdc_phase_deg.get(k).copied().unwrap_or(0.0))
                    .collect::<Vec<_>>(),
            ),
            theta_true0,
            gains,
            fast,
            torque_channels,
            slow,
            cycle: 0,
            speed_dev_rpm: 0.0,
            prev: None,
            next_edge: 0,
            seq: 0,
            last_t_ns: i64::MIN,
            next_time_sample: 0,
            dt_ns,
            next_slow_tick: 0,
            next_can_tick: 1,
            can_integral: 0.0,
            can_bin_start: 0.0,
            can_prev: None,
            p,
        };
        let op = sim.op_at(0.0);
        let (key, cond) = sim.conditions(&op);
        sim.home = sim.node(0, key, cond)?;
        Ok(sim)
    }

    /// The set point at schedule time `t_s` (s from the start).
    fn op_at(&self, t_s: f64) -> OpPoint {
        let p = &self.p;
        let mut prev = OpPoint {
            speed_rpm: p.speed_rpm,
            intake_bar: p.intake_pressure_bar,
            oil_c: p.oil_temperature_c,
            coolant_c: p.coolant_temperature_c,
            step: None,
            holding: true,
        };
        let mut t0 = 0.0;
        for (i, st) in p.schedule.iter().enumerate() {
            let to = OpPoint {
                speed_rpm: st.speed_rpm,
                intake_bar: st.intake_pressure_bar,
                oil_c: st.oil_temperature_c,
                coolant_c: st.coolant_temperature_c,
                step: Some(i as u32),
                holding: true,
            };
            let ramp_end = t0 + st.ramp_s;
            if t_s < ramp_end {
                let x = ((t_s - t0) / st.ramp_s).clamp(0.0, 1.0);
                let lerp = |a: f64, b: f64| a + x * (b - a);
                return OpPoint {
                    speed_rpm: lerp(prev.speed_rpm, to.speed_rpm),
                    intake_bar: lerp(prev.intake_bar, to.intake_bar),
                    oil_c: lerp(prev.oil_c, to.oil_c),
                    coolant_c: lerp(prev.coolant_c, to.coolant_c),
                    step: to.step,
                    holding: false,
                };
            }
            prev = to;
            t0 = ramp_end + st.hold_s;
            if t_s < t0 {
                return prev;
            }
        }
        prev
    }

    /// The cylinder conditions of a set point (speed: the grid origin) and their cache key.
    /// Without a schedule they are exactly the `[sim]` values.
    fn conditions(&self, op: &OpPoint) -> (CondKey, Conditions) {
        if self.p.schedule.is_empty() {
            return ((0, 0, 0), self.base);
        }
        let key = (
            (op.intake_bar * 1000.0).round() as i64,
            (op.oil_c * 10.0).round() as i64,
            (op.coolant_c * 10.0).round() as i64,
        );
        let cond = Conditions {
            intake_pa: key.0 as f64 * 100.0,
            oil_k: key.1 as f64 * 0.1 + 273.15,
            coolant_k: key.2 as f64 * 0.1 + 273.15,
            ..self.base
        };
        (key, cond)
    }

    /// The effective simulator parameters (after the `noise` switch).
    pub fn params(&self) -> &SimParams {
        &self.p
    }

    /// Engine cycles generated so far.
    pub fn cycles_done(&self) -> u64 {
        self.cycle
    }

    /// The solutions at speed node `j` (speed `speed_rpm + j * 2 rpm`), solved on demand.
    fn node(&mut self, j: i64, key: CondKey, base: Conditions) -> Result<SolutionSet, SimError> {
        if let Some(s) = self.cache.get(&(j, key)) {
            return Ok(s.clone());
        }
        let speed = self.p.speed_rpm + j as f64 * SPEED_GRID_RPM;
        let cond = Conditions {
            speed_rpm: speed,
            ..base
        };
        // Nodes of other conditions are the farthest.
        let dist = |k: &(i64, CondKey)| {
            if k.1 == key {
                (k.0 - j).abs()
            } else {
                i64::MAX
            }
        };
        // Warm-start from the nearest cached node.
        let warm = self
            .cache
            .iter()
            .min_by_key(|(k, _)| dist(k))
            .map(|(_, s)| s.clone());
        let mut set = Vec::with_capacity(self.layouts.len());
        for (c, l) in self.layouts.iter().enumerate() {
            let init = warm.as_ref().map(|s| s[c].start);
            let sol = thermo::solve(l, cond, init).map_err(|f| SimError::Solve {
                speed_rpm: speed,
                detail: format!("{f:?}"),
            })?;
            set.push(sol);
        }
        let set = Arc::new(set);
        if self.cache.len() >= CACHE_NODES {
            let far = self
                .cache
                .keys()
                .copied()
                .max_by_key(dist)
                .unwrap_or((j, key));
            self.cache.remove(&far);
        }
        self.cache.insert((j, key), set.clone());
        Ok(set)
    }

    /// The blend of solutions for a cycle speed.
    fn blend(&mut self, speed: f64, op: &OpPoint) -> Blend {
        let (key, cond) = self.conditions(op);
        let x = (speed - self.p.speed_rpm) / SPEED_GRID_RPM;
        let ja = x.floor() as i64;
        let lam = x - ja as f64;
        let a = match self.node(ja, key, cond) {
            Ok(a) => a,
            // A node that cannot be solved (far off the set point) falls back to the set
            // point's solution, which is always kept.
            Err(_) => self.home.clone(),
        };
        let b = if lam > 0.0 {
            self.node(ja + 1, key, cond).ok()
        } else {
            None
        };
        Blend {
            lam: if b.is_some() { lam } else { 0.0 },
            a,
            b,
        }
    }

    /// Builds the state of cycle `n` (conditions and truth; the time base follows).
    fn make_cycle(&mut self, n: u64) -> CycleState {
        let p = &self.p;
        if n > 0 && p.speed_drift_rpm > 0.0 {
            self.speed_dev_rpm =
                0.98 * self.speed_dev_rpm + p.speed_drift_rpm * self.rng_speed.normal();
        }
        let t_s = match &self.prev {
            None => 0.0,
            Some(prev) => prev.time.t0_s + prev.time.period_s(),
        };
        let op = self.op_at(t_s);
        // The speed stays within +/-50 % of the set point whatever the drift.
        let speed =
            (op.speed_rpm + self.speed_dev_rpm).clamp(0.5 * op.speed_rpm, 1.5 * op.speed_rpm);
        let pistons = self.p.stage.pistons();
        // Without pistons there is no cylinder to solve.
        let blend = if pistons {
            self.blend(speed, &op)
        } else {
            Blend {
                a: self.home.clone(),
                b: None,
                lam: 0.0,
            }
        };
        let p = &self.p;
        let offsets_bar: Vec<f64> = match &self.prev {
            None => vec![p.pressure_offset_bar; self.cyls.len()],
            Some(prev) => prev
                .offsets_bar
                .iter()
                .map(|o| o + p.pressure_drift_bar * self.rng_offset.normal())
                .collect(),
        };
        // A fired engine's burns, drawn for every cylinder whether it fires or not, so that a
        // misfire leaves the other burns as they were.
        let burns: Vec<Option<Burn>> = match &self.fired {
            Some(f) if pistons => (0..self.cyls.len())
                .map(|k| Some(f.draw(&mut self.rng_burn, n, k as u32 + 1)))
                .collect(),
            _ => vec![None; self.cyls.len()],
        };
        let p = &self.p;
        let mut cylinders = Vec::with_capacity(self.cyls.len());
        let mut rises = Vec::with_capacity(self.cyls.len());
        for (k, cyl) in self.cyls.iter().enumerate() {
            let c = cyl.class;
            let imep_net = blend.mix(|s| s.imep_net_bar, c);
            let imep_gross = blend.mix(|s| s.imep_gross_bar, c);
            let (pmax, pdeg) = if blend.b.is_some() {
                // The blended peak lies between the peaks of the two nodes, a few grid
                // points apart: search around them only.
                let l = &self.layouts[c];
                let ja = ((blend.a[c].pmax_deg - l.theta0_deg) / l.h_deg) as usize;
                let r = 64;
                let range = ja.saturating_sub(r)..(ja + r).min(l.n + 1);
                let (pm, pd) =
                    thermo::find_pmax_in(l, |j| blend.p(c, j), |j| blend.dp(c, j), range);
                (pm * 1e-5, pd)
            } else {
                (blend.a[c].pmax_bar, blend.a[c].pmax_deg)
            };
            if !pistons {
                // No pistons: no compression; the sensor reads the crankcase pressure.
                cylinders.push(CylinderTruth {
                    cylinder: k as u32 + 1,
                    imep_net_bar: 0.0,
                    imep_gross_bar: 0.0,
                    pmep_bar: 0.0,
                    pmax_bar: p.crankcase_pressure_bar,
                    pmax_deg: 0.0,
                    loss_angle_deg: 0.0,
                    sensor_offset_bar: offsets_bar[k],
                    gain: self.gains[k],
                    burn: None,
                });
                rises.push(None);
                continue;
            }
            let fired = self.fired.as_ref().zip(burns[k]);
            let rise = fired.and_then(|(f, b)| PressureRise::new(f, &b, &self.geometry));
            // The burn adds its work and moves the peak; the loss angle stays the motored one.
            let (mut imep_net, mut imep_gross, mut pmax_fired, mut pdeg_fired) =
                (imep_net, imep_gross, pmax, pdeg);
            if let Some(r) = &rise {
                let vd = self.geometry.displacement_m3();
                imep_net += r.work_j / vd * 1e-5;
                imep_gross += r.gross_work_j / vd * 1e-5;
                let l = &self.layouts[c];
                let (pm, pd) = r.peak(|own| motored_pa(l, &blend, c, own));
                if pm * 1e-5 > pmax {
                    (pmax_fired, pdeg_fired) = (pm * 1e-5, pd);
                }
            }
            cylinders.push(CylinderTruth {
                cylinder: k as u32 + 1,
                imep_net_bar: imep_net,
                imep_gross_bar: imep_gross,
                pmep_bar: imep_net - imep_gross,
                pmax_bar: pmax_fired,
                pmax_deg: pdeg_fired,
                loss_angle_deg: -pdeg,
                sensor_offset_bar: offsets_bar[k],
                gain: self.gains[k],
                burn: fired.map(|(f, b)| BurnTruth {
                    misfire: b.misfire,
                    heat_j: b.heat_j,
                    mfb10_deg: (!b.misfire).then(|| f.angle_at_fraction(&b, 0.1)),
                    mfb50_deg: (!b.misfire).then(|| f.angle_at_fraction(&b, 0.5)),
                    mfb90_deg: (!b.misfire).then(|| f.angle_at_fraction(&b, 0.9)),
                }),
            });
            rises.push(rise);
        }
        let n_cyl = cylinders.len().max(1) as f64;
        let pmax_mean = cylinders.iter().map(|c| c.pmax_bar).sum::<f64>() / n_cyl;
        let krpm = speed / 1000.0;
        // Without pistons no gas force loads the crank train.
        let load = if pistons { pmax_mean } else { 0.0 };
        let r = p.fmep_reference_temperature_c;
        let part = |name: &str, present: bool| {
            if present {
                p.component(name).fmep_bar(krpm, load, op.oil_c, r)
            } else {
                0.0
            }
        };
        // The bearings' oil film runs warmer than the supply: between it and the shells.
        let film_c = p.bearing_shell_c(op.oil_c, speed, p.bearing_film_weight);
        let components_bar = [
            part("piston", pistons),
            part("valvetrain", p.stage.valvetrain()),
            p.bearing_fmep_bar(speed, load, film_c),
        ];
        let model_fmep_bar = components_bar[0] + components_bar[1] + components_bar[2];
        let mut friction_nm = model_fmep_bar * 1e5 * self.vd_total_m3 / (4.0 * PI);
        if n >= p.friction_step_cycle {
            friction_nm += p.friction_step_nm;
        }
        CycleState {
            speed_rpm: speed,
            time: TimeBase {
                t0_s: 0.0,
                t_rel: Vec::new(),
            },
            blend,
            friction_nm,
            model_fmep_bar,
            components_bar,
            op,
            offsets_bar,
            cylinders,
            rises,
        }
    }

    /// The time base of cycle `n` from the indicated torque at its nominal edges.
    fn build_time(&self, cur: &CycleState, n: u64) -> TimeBase {
        let e = self.e;
        let edges = 2 * e as usize;
        let first = e + 2 * e * n;
        let torque: Vec<f64> = (0..edges)
            .map(|x| {
                let i = first + x as u64;
                let ic = (i % (2 * e)) as usize;
                if self.p.stage.pistons() {
                    (0..self.cyls.len())
                        .map(|k| self.pressure_at_edge(cur, k, i).0 * self.cyls[k].dv_per_rad[ic])
                        .sum::<f64>()
                } else {
                    0.0
                }
            })
            .collect();
        let mean = torque.iter().sum::<f64>() / edges as f64;
        let step_rad = self.step_deg.to_radians();
        // Kinetic energy fluctuation at the edges 0..=2E (periodic: entry 2E equals entry 0).
        let mut energy = vec![0.0; edges + 1];
        for x in 0..edges {
            let t_next = torque[(x + 1) % edges];
            energy[x + 1] = energy[x] + 0.5 * (torque[x] + t_next - 2.0 * mean) * step_rad;
        }
        let e_mean = energy[..edges].iter().sum::<f64>() / edges as f64;
        let e_max = energy
            .iter()
            .map(|v| (v - e_mean).abs())
            .fold(0.0, f64::max);
        let a = self.p.speed_ripple_pct / 100.0;
        let omega = 6.0 * cur.speed_rpm;
        let inv_omega: Vec<f64> = energy
            .iter()
            .map(|v| {
                let eps = if e_max > 0.0 {
                    (v - e_mean) / e_max
                } else {
                    0.0
                };
                1.0 / (omega * (1.0 + a * eps))
            })
            .collect();
        let mut t_rel = vec![0.0; edges + 1];
        for x in 0..edges {
            t_rel[x + 1] = t_rel[x] + 0.5 * self.step_deg * (inv_omega[x] + inv_omega[x + 1]);
        }
        let t0_s = match &self.prev {
            None => T_START_S + t_rel[edges] - t_rel[e as usize],
            Some(prev) => prev.time.t0_s + prev.time.period_s(),
        };
        TimeBase { t0_s, t_rel }
    }

    /// Generates the next engine cycle: appends its raw records (for cycle 0 preceded by the
    /// lead-in revolution) to `out` in time order and returns its truth.
    pub fn next_cycle(&mut self, out: &mut Vec<Record>) -> CycleTruth {
        let n = self.cycle;
        let mut cur = self.make_cycle(n);
        cur.time = self.build_time(&cur, n);
        let e = self.e;
        let mut stats = EmitStats::default();
        if n == 0 {
            self.emit_revolution(0, e, &cur, out, &mut stats);
        }
        let first = e + 2 * e * n;
        self.emit_revolution(first, first + e, &cur, out, &mut stats);
        self.emit_revolution(first + e, first + 2 * e, &cur, out, &mut stats);

        let torque_nm = stats.window_torque_sum / (2 * e) as f64;
        let n_cyl = cur.cylinders.len().max(1) as f64;
        let imep_net = cur.cylinders.iter().map(|c| c.imep_net_bar).sum::<f64>() / n_cyl;
        let imep_gross = cur.cylinders.iter().map(|c| c.imep_gross_bar).sum::<f64>() / n_cyl;
        let bmep = 4.0 * PI * torque_nm / self.vd_total_m3 * 1e-5;
        let fmep = imep_net - bmep;
        let friction_torque = fmep * 1e5 * self.vd_total_m3 / (4.0 * PI);
        let speed_rpm = 120.0 / cur.time.period_s();
        let truth = CycleTruth {
            cycle: n,
            t_end_ns: stats.last_t_ns,
            speed_rpm,
            model_speed_rpm: cur.speed_rpm,
            imep_net_bar: imep_net,
            imep_gross_bar: imep_gross,
            pmep_bar: imep_net - imep_gross,
            pmax_bar: cur
                .cylinders
                .iter()
                .map(|c| c.pmax_bar)
                .fold(f64::MIN, f64::max),
            bmep_bar: bmep,
            fmep_bar: fmep,
            torque_nm,
            friction_torque_nm: friction_torque,
            friction_power_kw: 2.0 * PI * speed_rpm / 60.0 * friction_torque / 1000.0,
            model_fmep_bar: cur.model_fmep_bar,
            stage: self.p.stage,
            fmep_piston_bar: cur.components_bar[0],
            fmep_valvetrain_bar: cur.components_bar[1],
            fmep_bearing_bar: cur.components_bar[2],
            cam_torque_mean_nm: self.cam.friction_nm(self.valvetrain_torque_nm(&cur)),
            cam_torque_event_mean_nm: self
                .cam
                .event_mean_nm(self.valvetrain_torque_nm(&cur), self.p.cam_spring_torque_nm),
            friction_torque_piston_nm: cur.components_bar[0] * 1e5 * self.vd_total_m3 / (4.0 * PI),
            friction_torque_valvetrain_nm: cur.components_bar[1] * 1e5 * self.vd_total_m3
                / (4.0 * PI),
            friction_torque_bearing_nm: cur.components_bar[2] * 1e5 * self.vd_total_m3 / (4.0 * PI),
            schedule_step: cur.op.step,
            holding: cur.op.holding,
            tdc_offset_deg: self.p.encoder_offset_deg,
            oil_temperature_c: cur.op.oil_c,
            coolant_temperature_c: cur.op.coolant_c,
            manifold_pressure_bar: cur.op.intake_bar,
            cylinders: cur.cylinders.clone(),
            edges_emitted: stats.emitted,
            edges_lost: stats.lost,
            edges_extra: stats.extra,
        };
        self.prev = Some(cur);
        self.cycle += 1;
        truth
    }

    /// The state of the engine cycle with index `c` (clamped to the cycles kept).
    fn state_of<'a>(&'a self, cur: &'a CycleState, c: i64) -> &'a CycleState {
        if c < self.cycle as i64 {
            self.prev.as_ref().unwrap_or(cur)
        } else {
            cur
        }
    }

    /// True pressure (Pa) of cylinder `k` at nominal edge `i`, and the index of its window.
    fn pressure_at_edge(&self, cur: &CycleState, k: usize, i: u64) -> (f64, i64) {
        let cyl = &self.cyls[k];
        let window = (i as i64 - cyl.window0_edge).div_euclid(2 * self.e as i64);
        let st = self.state_of(cur, window);
        if !self.p.stage.pistons() {
            return (self.base.crankcase_pa, window);
        }
        let n = self.layouts[cyl.class].n;
        let j = (cyl.j0 + (i as usize % (2 * self.e as usize)) * self.fine_m) % n;
        let rise = st.rises[k].as_ref().map_or(0.0, |r| {
            r.at(self.theta_true0 + i as f64 * self.step_deg - cyl.phase_deg)
        });
        (st.blend.p(cyl.class, j) + rise, window)
    }

    /// True pressure (Pa) of cylinder `k` at true cylinder-1 angle `theta` (any angle).
    fn pressure_at_angle(&self, cur: &CycleState, k: usize, theta: f64) -> (f64, i64) {
        let cyl = &self.cyls[k];
        let rec_own = theta - self.p.encoder_offset_deg - cyl.phase_deg;
        let window = ((rec_own - self.start_deg) / 720.0).floor() as i64;
        let st = self.state_of(cur, window);
        if !self.p.stage.pistons() {
            return (self.base.crankcase_pa, window);
        }
        let own = theta - cyl.phase_deg;
        let p = motored_pa(&self.layouts[cyl.class], &st.blend, cyl.class, own);
        let rise = st.rises[k].as_ref().map_or(0.0, |r| r.at(own));
        (p + rise, window)
    }

    fn measured_pressure_bar(&mut self, cur: &CycleState, k: usize, p_pa: f64, window: i64) -> f64 {
        let off = self.state_of(cur, window).offsets_bar[k];
        let mut v = self.gains[k] * p_pa * 1e-5 + off;
        if self.p.pressure_noise_bar > 0.0 {
            v += self.p.pressure_noise_bar * self.rng_pressure.normal();
        }
        if self.p.adc_lsb_bar > 0.0 {
            v = (v / self.p.adc_lsb_bar).round() * self.p.adc_lsb_bar;
        }
        v
    }

    /// The raw value of every fast channel at one instant, appended to `vals` (one per
    /// channel), given the true pressures and the engine torque.
    fn fast_values(
        &mut self,
        cur: &CycleState,
        pressures: &[(f64, i64)],
        engine_torque_nm: f64,
        (theta_deg, cycle): (f64, i64),
        vals: &mut Vec<f32>,
    ) {
        for ci in 0..self.fast.len() {
            let ch = self.fast[ci];
            let v = match ch.what {
                Fast::Cylinder(k) => {
                    let (pp, w) = pressures[k];
                    self.measured_pressure_bar(cur, k, pp, w)
                }
                Fast::Manifold => {
                    cur.op.intake_bar + self.p.manifold_noise_bar * self.noise_or_zero_manifold()
                }
                Fast::Reference(k) => {
                    pressures[k].0 * 1e-5
                        + self.p.manifold_noise_bar * self.noise_or_zero_manifold()
                }
                Fast::Torque => {
                    let mut t = self.flange_sign * engine_torque_nm;
                    if self.p.torque_noise_nm > 0.0 {
                        t += self.p.torque_noise_nm * self.rng_torque.normal();
                    }
                    t
                }
                Fast::CamTorque => {
                    let vt = self.valvetrain_torque_nm(self.state_of(cur, cycle));
                    self.cam
                        .torque_nm(theta_deg, vt, self.p.cam_spring_torque_nm)
                }
                Fast::TdcProbe(k) => {
                    let mut v = if self.p.stage.pistons() {
                        self.probe.signal_v(theta_deg - self.cyls[k].phase_deg)
                    } else {
                        tdc_probe::ProbeModel::base_v()
                    };
                    if self.p.tdc_probe_noise_v > 0.0 {
                        v += self.p.tdc_probe_noise_v * self.rng_probe.normal();
                    }
                    v
                }
            };
            vals.push(((v - ch.offset) / ch.gain) as f32);
        }
    }

    /// The valve train's friction torque at the crank (N m) in a cycle's state.
    fn valvetrain_torque_nm(&self, st: &CycleState) -> f64 {
        st.components_bar[1] * 1e5 * self.vd_total_m3 / (4.0 * PI)
    }

    fn noise_or_zero_manifold(&mut self) -> f64 {
        if self.p.manifold_noise_bar > 0.0 {
            self.rng_pressure.normal()
        } else {
            0.0
        }
    }

    /// Emits the scalar ticks up to time `t_ns` into `pending`.
    fn slow_ticks(&mut self, cur: &CycleState, t_ns: i64, pending: &mut Vec<Record>) {
        if !self.slow.is_empty() {
            let period = 1e9 / self.p.temperature_rate_hz;
            loop {
                let tick = (self.next_slow_tick as f64 * period).round() as i64;
                if tick > t_ns {
                    break;
                }
                let a = if self.p.thermocouple_time_constant_s > 0.0 {
                    1.0 - (-(1.0 / self.p.temperature_rate_hz)
                        / self.p.thermocouple_time_constant_s)
                        .exp()
                } else {
                    1.0
                };
                for si in 0..self.slow.len() {
                    let (truth, noisy) = match self.slow[si].what {
                        Slow::Oil => (cur.op.oil_c, true),
                        Slow::Coolant => (cur.op.coolant_c, true),
                        Slow::Speed => (cur.speed_rpm, false),
                        Slow::Shell(f) => {
                            (self.p.bearing_shell_c(cur.op.oil_c, cur.speed_rpm, f), true)
                        }
                        Slow::OilPressure => {
                            (self.p.oil_pressure_bar(cur.speed_rpm, cur.op.oil_c), false)
                        }
                    };
                    let ch = &mut self.slow[si];
                    let mut v = if noisy {
                        ch.lagged += a * (truth - ch.lagged);
                        ch.lagged
                    } else {
                        truth
                    };
                    if noisy && self.p.temperature_noise_c > 0.0 {
                        v += self.p.temperature_noise_c * self.rng_slow.normal();
                    }
                    // An open thermocouple reads upscale burnout; the noise is drawn all the
                    // same, so the readings after the circuit closes are those of a run
                    // without the fault.
                    if ch.open_ns.iter().any(|&(a, b)| tick >= a && tick < b) {
                        v = self.p.thermocouple_burnout_c;
                    }
                    pending.push(Record::Scalar(ScalarSample {
                        t_ns: tick,
                        channel: ch.index,
                        value: (v - ch.offset) / ch.gain,
                    }));
                }
                self.next_slow_tick += 1;
            }
        }
    }

    /// Adds the engine torque `torque_nm` at the edge at `t_ns` to the CAN flange model and
    /// emits the CAN torque ticks up to that time into `pending`. Each tick carries the time
    /// mean of the torque (linear between edges) over the interval since the previous tick,
    /// as a measuring amplifier with a box filter would.
    fn can_edge(&mut self, t_ns: i64, torque_nm: f64, pending: &mut Vec<Record>) {
        if self.torque_channels.is_empty() {
            return;
        }
        let period = 1e9 / self.p.torque_can_rate_hz;
        let t = t_ns as f64;
        let Some((mut ta, mut qa)) = self.can_prev else {
            // The first edge: the first interval starts here.
            self.can_prev = Some((t, torque_nm));
            self.can_bin_start = t;
            self.next_can_tick = (t / period).floor() as u64 + 1;
            return;
        };
        loop {
            let tick = (self.next_can_tick as f64 * period).round();
            if tick > t {
                break;
            }
            let qt = qa + (torque_nm - qa) * ((tick - ta) / (t - ta)).clamp(0.0, 1.0);
            self.can_integral += 0.5 * (qa + qt) * (tick - ta);
            let span = tick - self.can_bin_start;
            let mean = if span > 0.0 {
                self.can_integral / span
            } else {
                qt
            };
            for ti in 0..self.torque_channels.len() {
                let (index, gain, offset) = self.torque_channels[ti];
                let mut v = self.flange_sign * mean;
                if self.p.torque_noise_nm > 0.0 {
                    v += self.p.torque_noise_nm * self.rng_torque.normal();
                }
                pending.push(Record::Scalar(ScalarSample {
                    t_ns: tick as i64,
                    channel: index,
                    value: (v - offset) / gain,
                }));
            }
            self.can_integral = 0.0;
            self.can_bin_start = tick;
            ta = tick;
            qa = qt;
            self.next_can_tick += 1;
        }
        self.can_integral += 0.5 * (qa + torque_nm) * (t - ta);
        self.can_prev = Some((t, torque_nm));
    }

    /// Emits the nominal edges `[i_start, i_end)` (one revolution) as records.
    fn emit_revolution(
        &mut self,
        i_start: u64,
        i_end: u64,
        cur: &CycleState,
        out: &mut Vec<Record>,
        stats: &mut EmitStats,
    ) {
        let e = self.e;
        let n_cyl = self.cyls.len();
        let n_fast = self.fast.len();
        let angle_mode = self.p.sampling == Sampling::Angle;
        let mut t_ns_v = Vec::with_capacity(e as usize + 4);
        let mut marks = Vec::with_capacity(e as usize + 4);
        // Sample-major while collecting; transposed to channel-major at the end.
        let mut vals: Vec<f32> = Vec::with_capacity((e as usize + 4) * n_fast);
        let mut pending: Vec<Record> = Vec::new();
        let mut pressures = vec![(0.0, 0i64); n_cyl];
        let mut edge_vals: Vec<f32> = Vec::with_capacity(n_fast);
        let mut last_nominal_t = self.last_t_ns;
        for i in i_start..i_end {
            let grid = self.m0 + i as i64;
            let (tb, x) = if i < e {
                (&cur.time, i as i64 - e as i64)
            } else {
                let c = (i - e) / (2 * e);
                (
                    &self.state_of(cur, c as i64).time,
                    (i - e - 2 * e * c) as i64,
                )
            };
            let t_edge = tb.time_at(x);
            let t_following = tb.time_at(x + 1);
            let mut t_ns = (t_edge * 1e9).round() as i64;
            if t_ns <= self.last_t_ns {
                t_ns = self.last_t_ns + 1;
            }
            let mut m = 0u8;
            if rem(grid, e as i64) == 0 {
                m |= mark::INDEX;
            }
            if rem(grid - self.cam_m, 2 * e as i64) == 0 {
                m |= mark::CAM;
            }
            let mut torque_ind = 0.0;
            let ic = (i % (2 * e)) as usize;
            for (k, pr) in pressures.iter_mut().enumerate() {
                *pr = self.pressure_at_edge(cur, k, i);
                if self.p.stage.pistons() {
                    torque_ind += pr.0 * self.cyls[k].dv_per_rad[ic];
                }
            }
            let cycle_of_edge = if i < e { 0 } else { (i - e) / (2 * e) };
            let friction = self.state_of(cur, cycle_of_edge as i64).friction_nm;
            let engine_torque = torque_ind - friction;
            if i >= e && cycle_of_edge == self.cycle {
                stats.window_torque_sum += engine_torque;
            }
            self.slow_ticks(cur, t_ns, &mut pending);
            self.can_edge(t_ns, engine_torque, &mut pending);
            let key = (cycle_of_edge, (i.wrapping_sub(e)) % (2 * e));
            let lost_random = self.p.missing_edge_probability > 0.0
                && i >= e
                && self.rng_edges.uniform() < self.p.missing_edge_probability;
            let lost = (i >= e && self.missing.contains(&key)) || lost_random;
            self.last_t_ns = t_ns;
            last_nominal_t = t_ns;
            // The samples of every nominal edge are drawn, lost or not, so that a lost edge
            // leaves the noise of all other samples unchanged.
            edge_vals.clear();
            if angle_mode {
                let theta = self.theta_true0 + i as f64 * self.step_deg;
                self.fast_values(
                    cur,
                    &pressures,
                    engine_torque,
                    (theta, cycle_of_edge as i64),
                    &mut edge_vals,
                );
            }
            if lost {
                stats.lost += 1;
            } else {
                t_ns_v.push(t_ns);
                marks.push(m);
                vals.extend_from_slice(&edge_vals);
                stats.emitted += 1;
                stats.last_t_ns = t_ns;
            }
            if i >= e && self.extra.contains(&key) {
                let t_next = (t_following * 1e9).round() as i64;
                let t_extra = (t_ns + (t_next - t_ns) / 2).max(t_ns + 1);
                t_ns_v.push(t_extra);
                marks.push(0);
                // An exact duplicate of the samples of this edge.
                vals.extend_from_slice(&edge_vals);
                self.last_t_ns = t_extra;
                stats.extra += 1;
                stats.emitted += 1;
                stats.last_t_ns = t_extra;
            }
        }
        pending.sort_by_key(|r| match r {
            Record::Scalar(s) => (s.t_ns, s.channel),
            _ => (i64::MAX, 0),
        });
        out.append(&mut pending);
        let count = t_ns_v.len();
        if count == 0 {
            return;
        }
        let first_edge = self.next_edge;
        self.next_edge += count as u64;
        out.push(Record::Encoder(EncoderBlock {
            first_edge,
            t_ns: t_ns_v,
            marks,
        }));
        if n_fast == 0 {
            return;
        }
        if angle_mode {
            let mut data = vec![0f32; count * n_fast];
            for s in 0..count {
                for c in 0..n_fast {
                    data[c * count + s] = vals[s * n_fast + c];
                }
            }
            out.push(Record::Samples(SampleBlock {
                seq: self.seq,
                clock: SampleClock::Angle { first_edge },
                channels: self.fast.iter().map(|c| c.index).collect(),
                samples_per_channel: count,
                data,
            }));
            self.seq += 1;
        } else {
            self.emit_time_block(cur, last_nominal_t, out);
        }
    }

    /// Emits the time-based samples up to `t_end_ns` as one block.
    fn emit_time_block(&mut self, cur: &CycleState, t_end_ns: i64, out: &mut Vec<Record>) {
        let n_fast = self.fast.len();
        let n_cyl = self.cyls.len();
        let s0 = self.next_time_sample;
        let mut vals: Vec<f32> = Vec::new();
        let mut pressures = vec![(0.0, 0i64); n_cyl];
        let mut s = s0;
        while s * self.dt_ns <= t_end_ns {
            let t = (s * self.dt_ns) as f64 * 1e-9;
            let (tb, c) = match &self.prev {
                Some(prev) if t < cur.time.t0_s => (&prev.time, self.cycle.saturating_sub(1)),
                _ => (&cur.time, self.cycle),
            };
            let global = (self.e + 2 * self.e * c) as f64 + tb.position_at(t);
            let theta = self.index_deg
                + (self.m0 as f64 + global) * self.step_deg
                + self.p.encoder_offset_deg;
            let mut torque_ind = 0.0;
            for (k, pr) in pressures.iter_mut().enumerate() {
                *pr = self.pressure_at_angle(cur, k, theta);
                if self.p.stage.pistons() {
                    let own = theta - self.cyls[k].phase_deg;
                    torque_ind += pr.0 * self.geometry.dvolume_m3_per_deg(own) * 180.0 / PI;
                }
            }
            let rec = theta - self.p.encoder_offset_deg;
            let c = ((rec - self.start_deg) / 720.0).floor() as i64;
            let friction = self.state_of(cur, c).friction_nm;
            self.fast_values(
                cur,
                &pressures,
                torque_ind - friction,
                (theta, c),
                &mut vals,
            );
            s += 1;
        }
        let count = (s - s0) as usize;
        self.next_time_sample = s;
        if count == 0 {
            return;
        }
        let mut data = vec![0f32; count * n_fast];
        for i in 0..count {
            for c in 0..n_fast {
                data[c * count + i] = vals[i * n_fast + c];
            }
        }
        out.push(Record::Samples(SampleBlock {
            seq: self.seq,
            clock: SampleClock::Time {
                t0_ns: s0 * self.dt_ns,
                dt_ns: self.dt_ns,
            },
            channels: self.fast.iter().map(|c| c.index).collect(),
            samples_per_channel: count,
            data,
        }));
        self.seq += 1;
    }
}

#[derive(Debug, Default)]
struct EmitStats {
    window_torque_sum: f64,
    last_t_ns: i64,
    emitted: u64,
    lost: u64,
    extra: u64,
}
