//! The `[sim]` table: simulator settings and their validation.

use serde::{Deserialize, Serialize};

use super::burn::FiredParams;

/// How the fast (pressure, torque) channels are sampled.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// One sample per encoder edge (`SampleClock::Angle`).
    #[default]
    Angle,
    /// Equidistant in time at `time_sample_rate_hz` (`SampleClock::Time`); edges are still
    /// emitted so the core can resample to angle.
    Time,
}

/// The strip-down stage of the simulated engine.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// The complete engine: piston group, valve train and bearings, with compression.
    #[default]
    Full,
    /// Stage 0: without pistons and conrods: valve train and bearings, no compression.
    NoPistons,
    /// The crankshaft alone: bearings only, no compression.
    NoValvetrain,
}

impl Stage {
    /// The config spelling (`points.stage` of a campaign uses the same words).
    pub fn name(self) -> &'static str {
        match self {
            Stage::Full => "full",
            Stage::NoPistons => "no_pistons",
            Stage::NoValvetrain => "no_valvetrain",
        }
    }
    /// Whether the pistons are in (compression, piston-group friction, gas loads).
    pub fn pistons(self) -> bool {
        self == Stage::Full
    }
    /// Whether the valve train is in.
    pub fn valvetrain(self) -> bool {
        self != Stage::NoValvetrain
    }
}

/// One step of `sim.schedule`: a ramp of `ramp_s` to this point, then a hold of `hold_s`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleStep {
    pub speed_rpm: f64,
    pub intake_pressure_bar: f64,
    pub oil_temperature_c: f64,
    pub coolant_temperature_c: f64,
    pub hold_s: f64,
    #[serde(default)]
    pub ramp_s: f64,
}

/// An open circuit of one thermocouple (`sim.open_thermocouples`): from `from_s` to `to_s` of
/// simulated time the channel's amplifier reads upscale burnout, `sim.thermocouple_burnout_c`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OpenCircuit {
    /// The temperature channel's name (`[[channels]] name`).
    pub channel: String,
    /// Simulated time at which the circuit opens (s from the start of the run).
    pub from_s: f64,
    /// Simulated time at which it closes again (s).
    pub to_s: f64,
}

/// The coefficients of one friction component.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Component {
    pub base_bar: f64,
    pub speed_bar_per_krpm: f64,
    pub speed2_bar_per_krpm2: f64,
    pub pmax_bar_per_bar: f64,
    pub viscosity_per_k: f64,
}

impl Component {
    /// FMEP (bar) at `krpm` (1000 rpm), gas load `pmax_bar` and oil temperature `oil_c`,
    /// with the viscosity factor 1 at `ref_c`.
    pub fn fmep_bar(&self, krpm: f64, pmax_bar: f64, oil_c: f64, ref_c: f64) -> f64 {
        (self.base_bar
            + self.speed_bar_per_krpm * krpm
            + self.speed2_bar_per_krpm2 * krpm * krpm
            + self.pmax_bar_per_bar * pmax_bar)
            * (self.viscosity_per_k * (ref_c - oil_c)).exp()
    }
}

/// Simulator settings, the `[sim]` table of the config.
///
/// Every key carries its unit in its name; every key may be left out. The defaults describe a
/// pressurized-motored 2.0 l diesel at 2000 rpm with about 100 bar peak pressure and realistic
/// sensor noise. [`SimParams::noise_free`] switches every random element off for exact tests.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimParams {
    /// Master switch of all randomness: `false` zeroes every noise, drift, gain error,
    /// quantisation and random edge loss below, whatever their values.
    pub noise: bool,
    /// Seed of every random stream; the same seed gives bit-identical records.
    pub seed: u64,

    // Operating point.
    /// Mean crankshaft speed (rpm).
    pub speed_rpm: f64,
    /// Standard deviation of the per-cycle speed random walk (rpm), mean-reverting to
    /// `speed_rpm` (each cycle keeps 98 % of the previous deviation).
    pub speed_drift_rpm: f64,
    /// Amplitude of the instantaneous speed ripple at the firing frequency (percent of the mean).
    pub speed_ripple_pct: f64,
    /// Intake manifold pressure (bar absolute).
    pub intake_pressure_bar: f64,
    /// Intake air temperature (C).
    pub intake_temperature_c: f64,
    /// Exhaust back pressure (bar absolute).
    pub exhaust_pressure_bar: f64,
    /// Temperature of gas flowing back from the exhaust manifold (C).
    pub exhaust_temperature_c: f64,
    /// Crankcase pressure, the sink of the blow-by (bar absolute).
    pub crankcase_pressure_bar: f64,
    /// Oil gallery temperature (C): drives the friction model and the piston wall temperature.
    pub oil_temperature_c: f64,
    /// Coolant temperature (C): drives the head and liner wall temperatures.
    pub coolant_temperature_c: f64,
    /// Oil supply (gallery) pressure, read by an `oil_pressure` channel (bar gauge):
    /// `base + per_krpm * n`, thinner oil passing more easily (`exp(-0.01 (T_oil - 90 C))`),
    /// capped by the relief valve.
    pub oil_pressure_base_bar: f64,
    pub oil_pressure_bar_per_krpm: f64,
    pub oil_pressure_relief_bar: f64,
    /// Main-bearing shell temperature above the oil supply (K per 1000 rpm): the film's shear
    /// heating. Temperature channels whose name contains "bearing" read the supply plus this
    /// rise, spread by -10 % to +10 % from the first such channel to the last.
    pub bearing_shell_rise_k_per_krpm: f64,
    /// The bearing friction's viscosity is taken at the film temperature
    /// `(1 - w) T_supply + w T_shell` (the shells' mean rise), not at the supply.
    pub bearing_film_weight: f64,

    // Cylinder model.
    /// Effective blow-by orifice area per cylinder (mm^2); 0 switches blow-by off.
    pub blowby_area_mm2: f64,
    /// Multiplier on the Woschni heat transfer coefficient (0 = adiabatic). The default 2 brings
    /// Woschni's motored correlation to the level of Hohenberg's, which motored measurements
    /// favour, and gives thermodynamic loss angles of about 0.5 to 0.7 deg.
    pub heat_transfer_factor: f64,
    /// Constant ratio of specific heats; absent means air with a temperature-dependent cp.
    pub gamma: Option<f64>,
    /// Largest step of the fine integration grid (deg); the grid step is the encoder step
    /// divided by the smallest integer that brings it to this value or below.
    pub fine_grid_deg: f64,

    // Friction model: three components, each
    //   FMEP_c = (base + speed * n + speed2 * n^2 + pmax * p_load) * exp(viscosity * (ref - oil)),
    // with n in 1000 rpm and p_load the mean peak cylinder pressure (bar; 0 in the stages
    // without pistons, where no gas force reaches the crank train). The defaults split the
    // demo engine's motored FMEP at 2000 rpm, 100 bar, 90 C oil supply (1.53 bar) into piston
    // group 0.69 bar (45 %), crankshaft bearings 0.46 bar (30 %, their film 3 K above the
    // supply) and valve train 0.38 bar (25 %).
    /// Piston group (rings, skirt, pin: the part removed with pistons and conrods) (bar).
    pub fmep_piston_base_bar: f64,
    pub fmep_piston_speed_bar_per_krpm: f64,
    pub fmep_piston_speed2_bar_per_krpm2: f64,
    /// Dependence on the mean peak cylinder pressure (bar per bar).
    pub fmep_piston_pmax_bar_per_bar: f64,
    /// Exponential oil-temperature (viscosity) coefficient (1/K).
    pub fmep_piston_viscosity_per_k: f64,
    /// Valve train (camshafts, followers, drive) (bar).
    pub fmep_valvetrain_base_bar: f64,
    pub fmep_valvetrain_speed_bar_per_krpm: f64,
    pub fmep_valvetrain_speed2_bar_per_krpm2: f64,
    pub fmep_valvetrain_pmax_bar_per_bar: f64,
    pub fmep_valvetrain_viscosity_per_k: f64,
    /// Crankshaft main and conrod bearings and seals (bar).
    pub fmep_bearing_base_bar: f64,
    pub fmep_bearing_speed_bar_per_krpm: f64,
    pub fmep_bearing_speed2_bar_per_krpm2: f64,
    pub fmep_bearing_pmax_bar_per_bar: f64,
    pub fmep_bearing_viscosity_per_k: f64,
    /// Oil temperature at which every viscosity factor is 1 (C).
    pub fmep_reference_temperature_c: f64,
    /// The strip-down stage: `"full"`, `"no_pistons"` (no piston-group friction and no
    /// compression: the pressure sensors read the crankcase pressure) or `"no_valvetrain"`
    /// (the crankshaft alone: bearings only).
    pub stage: Stage,
    /// Operating points driven in turn: linear ramps of `ramp_s` from the previous point (the
    /// first from the values above), then holds of `hold_s`; after the last step its values
    /// stay. Empty: the values above, constant.
    pub schedule: Vec<ScheduleStep>,
    /// Step added to the friction torque from `friction_step_cycle` on (N m).
    pub friction_step_nm: f64,
    /// First engine cycle with the friction step.
    pub friction_step_cycle: u64,

    // Torque flange.
    /// Gaussian noise on every torque sample (N m).
    pub torque_noise_nm: f64,
    /// Send torque as 1 kHz-style CAN scalars (`Record::Scalar`) instead of angle-clocked.
    pub torque_over_can: bool,
    /// Amplitude of each valve spring lobe on a `cam_torque` channel (N m at the camshaft): the
    /// springs' torque over a lobe, +A sin while the valve opens and back while it closes,
    /// cancels over the lobe; the valve-train friction adds its mean.
    pub cam_spring_torque_nm: f64,
    /// Rate of the CAN torque scalars (Hz); each is the mean torque over its interval.
    pub torque_can_rate_hz: f64,

    // Pressure sensors.
    /// Gaussian noise on every cylinder pressure sample (bar).
    pub pressure_noise_bar: f64,
    /// Offset of the (relative, piezoelectric) pressure sensors in cycle 0 (bar).
    pub pressure_offset_bar: f64,
    /// Standard deviation of the per-cycle random walk of each sensor offset (bar).
    pub pressure_drift_bar: f64,
    /// Standard deviation of the per-cylinder sensor gain error (fraction, 0.01 = 1 %).
    pub pressure_gain_error: f64,
    /// ADC quantisation step of the cylinder pressure (bar); 0 switches it off.
    pub adc_lsb_bar: f64,
    /// Gaussian noise of the absolute manifold and reference pressure sensors (bar).
    pub manifold_noise_bar: f64,

    // TDC probe (a `tdc_probe` channel).
    /// The simulated probe's true angle offset (deg): the true TDC lies this far after the TDC
    /// its signal indicates; `tdc.probe_offset_deg` (its calibration sheet) should equal it.
    pub tdc_probe_offset_deg: f64,
    /// Gaussian noise on every TDC probe sample (V).
    pub tdc_probe_noise_v: f64,
    /// Gap between the piston crown and the probe face at TDC (mm).
    pub tdc_probe_gap_mm: f64,

    // Thermocouples.
    /// Gaussian noise of the thermocouples (C).
    pub temperature_noise_c: f64,
    /// First-order lag of the thermocouples (s).
    pub thermocouple_time_constant_s: f64,
    /// Rate of the temperature (and speed) scalars (Hz).
    pub temperature_rate_hz: f64,
    /// Thermocouple open circuits, each a channel and a time window.
    pub open_thermocouples: Vec<OpenCircuit>,
    /// What an open thermocouple reads (C): upscale burnout drives the amplifier to its full
    /// scale. The default is type K's top of range; through the rig's DBC (16 bits, 0.01 C,
    /// -40 C) it saturates at the field's full scale, raw 0xFFFF = 615.35 C, outside the
    /// signal's range of -40 to 200 C.
    pub thermocouple_burnout_c: f64,

    // Encoder and sampling.
    /// True minus recorded crank angle (deg); `tdc.offset_deg` must equal it.
    pub encoder_offset_deg: f64,
    /// Edges lost on the wire, as `[cycle, edge_in_cycle]` (edge 0 is the first edge of
    /// cylinder 1's window of that cycle).
    pub missing_edges: Vec<[u64; 2]>,
    /// Probability that any edge of cycle 0 or later is lost.
    pub missing_edge_probability: f64,
    /// Spurious edges, as `[cycle, edge_in_cycle]`: an extra edge half-way after that edge,
    /// carrying a duplicate of its samples.
    pub extra_edges: Vec<[u64; 2]>,
    /// `"angle"` (one sample per edge) or `"time"`.
    pub sampling: Sampling,
    /// Sample rate of `sampling = "time"` (Hz); the sample interval is rounded to whole ns.
    pub time_sample_rate_hz: f64,
    /// The fuel burn where the engine is fired (`engine.fired = true`), `[sim.fired]`.
    pub fired: FiredParams,
}

impl Default for SimParams {
    fn default() -> Self {
        SimParams {
            noise: true,
            seed: 1,
            speed_rpm: 2000.0,
            speed_drift_rpm: 0.2,
            speed_ripple_pct: 0.3,
            intake_pressure_bar: 2.3,
            intake_temperature_c: 40.0,
            exhaust_pressure_bar: 2.2,
            exhaust_temperature_c: 80.0,
            crankcase_pressure_bar: 1.0,
            oil_temperature_c: 90.0,
            coolant_temperature_c: 90.0,
            oil_pressure_base_bar: 0.6,
            oil_pressure_bar_per_krpm: 1.4,
            oil_pressure_relief_bar: 5.0,
            bearing_shell_rise_k_per_krpm: 3.0,
            bearing_film_weight: 0.5,
            blowby_area_mm2: 0.25,
            heat_transfer_factor: 2.0,
            gamma: None,
            fine_grid_deg: 0.05,
            fmep_piston_base_bar: 0.10,
            fmep_piston_speed_bar_per_krpm: 0.15,
            fmep_piston_speed2_bar_per_krpm2: 0.01,
            fmep_piston_pmax_bar_per_bar: 0.0025,
            fmep_piston_viscosity_per_k: 0.012,
            fmep_valvetrain_base_bar: 0.25,
            fmep_valvetrain_speed_bar_per_krpm: 0.0,
            fmep_valvetrain_speed2_bar_per_krpm2: 0.02,
            fmep_valvetrain_pmax_bar_per_bar: 0.0005,
            fmep_valvetrain_viscosity_per_k: 0.006,
            fmep_bearing_base_bar: 0.05,
            fmep_bearing_speed_bar_per_krpm: 0.10,
            fmep_bearing_speed2_bar_per_krpm2: 0.03,
            fmep_bearing_pmax_bar_per_bar: 0.001,
            fmep_bearing_viscosity_per_k: 0.010,
            fmep_reference_temperature_c: 90.0,
            stage: Stage::Full,
            schedule: Vec::new(),
            friction_step_nm: 0.0,
            friction_step_cycle: 0,
            torque_noise_nm: 0.5,
            torque_over_can: false,
            cam_spring_torque_nm: 12.0,
            torque_can_rate_hz: 1000.0,
            pressure_noise_bar: 0.05,
            pressure_offset_bar: 0.3,
            pressure_drift_bar: 0.005,
            pressure_gain_error: 0.0,
            adc_lsb_bar: 0.004,
            manifold_noise_bar: 0.002,
            tdc_probe_offset_deg: 0.0,
            tdc_probe_noise_v: 0.005,
            tdc_probe_gap_mm: 1.0,
            temperature_noise_c: 0.05,
            thermocouple_time_constant_s: 2.0,
            temperature_rate_hz: 10.0,
            open_thermocouples: Vec::new(),
            thermocouple_burnout_c: 1372.0,
            encoder_offset_deg: 0.0,
            missing_edges: Vec::new(),
            missing_edge_probability: 0.0,
            extra_edges: Vec::new(),
            sampling: Sampling::Angle,
            time_sample_rate_hz: 200_000.0,
            fired: FiredParams::default(),
        }
    }
}

impl SimParams {
    /// The main-bearing shells' mean temperature rise above the oil supply (K).
    pub fn bearing_shell_rise_k(&self, speed_rpm: f64) -> f64 {
        self.bearing_shell_rise_k_per_krpm * speed_rpm / 1000.0
    }

    /// A main-bearing shell's temperature (C): the supply plus `factor` times the mean rise.
    pub fn bearing_shell_c(&self, oil_c: f64, speed_rpm: f64, factor: f64) -> f64 {
        oil_c + factor * self.bearing_shell_rise_k(speed_rpm)
    }

    /// The oil supply pressure (bar gauge) at a speed and oil temperature.
    pub fn oil_pressure_bar(&self, speed_rpm: f64, oil_c: f64) -> f64 {
        let flow = self.oil_pressure_base_bar + self.oil_pressure_bar_per_krpm * speed_rpm / 1000.0;
        (flow * (-0.01 * (oil_c - 90.0)).exp()).min(self.oil_pressure_relief_bar)
    }

    /// The crankshaft bearings' friction (bar) at a speed, a mean peak cylinder pressure (0
    /// without pistons) and the bearings' film temperature (C): the friction model that the
    /// simulated rig runs, and what a bearing simulation handed the rig's inputs stands in for.
    pub fn bearing_fmep_bar(&self, speed_rpm: f64, pmax_bar: f64, film_c: f64) -> f64 {
        self.component("bearing").fmep_bar(
            speed_rpm / 1000.0,
            pmax_bar,
            film_c,
            self.fmep_reference_temperature_c,
        )
    }

    /// The coefficients of the friction component `"piston"`, `"valvetrain"` or `"bearing"`.
    pub fn component(&self, name: &str) -> Component {
        match name {
            "piston" => Component {
                base_bar: self.fmep_piston_base_bar,
                speed_bar_per_krpm: self.fmep_piston_speed_bar_per_krpm,
                speed2_bar_per_krpm2: self.fmep_piston_speed2_bar_per_krpm2,
                pmax_bar_per_bar: self.fmep_piston_pmax_bar_per_bar,
                viscosity_per_k: self.fmep_piston_viscosity_per_k,
            },
            "valvetrain" => Component {
                base_bar: self.fmep_valvetrain_base_bar,
                speed_bar_per_krpm: self.fmep_valvetrain_speed_bar_per_krpm,
                speed2_bar_per_krpm2: self.fmep_valvetrain_speed2_bar_per_krpm2,
                pmax_bar_per_bar: self.fmep_valvetrain_pmax_bar_per_bar,
                viscosity_per_k: self.fmep_valvetrain_viscosity_per_k,
            },
            _ => Component {
                base_bar: self.fmep_bearing_base_bar,
                speed_bar_per_krpm: self.fmep_bearing_speed_bar_per_krpm,
                speed2_bar_per_krpm2: self.fmep_bearing_speed2_bar_per_krpm2,
                pmax_bar_per_bar: self.fmep_bearing_pmax_bar_per_bar,
                viscosity_per_k: self.fmep_bearing_viscosity_per_k,
            },
        }
    }

    /// The default operating point with every random element off (`noise = false`, and every
    /// noise, drift, gain error, quantisation and edge-loss probability set to zero). The
    /// deterministic sensor offset, speed ripple and encoder offset keep their values.
    pub fn noise_free() -> Self {
        SimParams {
            noise: false,
            ..SimParams::default()
        }
        .effective()
    }

    /// The parameters as the simulator uses them: with `noise = false` every random element
    /// is zeroed.
    pub fn effective(&self) -> Self {
        let mut p = self.clone();
        if !p.noise {
            p.speed_drift_rpm = 0.0;
            p.torque_noise_nm = 0.0;
            p.pressure_noise_bar = 0.0;
            p.pressure_drift_bar = 0.0;
            p.pressure_gain_error = 0.0;
            p.adc_lsb_bar = 0.0;
            p.manifold_noise_bar = 0.0;
            p.tdc_probe_noise_v = 0.0;
            p.temperature_noise_c = 0.0;
            p.missing_edge_probability = 0.0;
            p.fired = p.fired.noise_free();
        }
        p
    }
}

/// A problem in `[sim]`, named by its key below `sim.`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimProblem {
    pub key: String,
    pub message: String,
}

struct Checker(Vec<SimProblem>);

impl Checker {
    fn range(&mut self, key: &str, v: f64, lo: f64, hi: f64, unit: &str) {
        if !(v.is_finite() && v >= lo && v <= hi) {
            let unit = if unit.is_empty() {
                String::new()
            } else {
                format!(" {unit}")
            };
            self.0.push(SimProblem {
                key: key.into(),
                message: format!("= {v}{unit}: must be between {lo} and {hi}{unit}"),
            });
        }
    }
    fn push(&mut self, key: &str, message: String) {
        self.0.push(SimProblem {
            key: key.into(),
            message,
        });
    }
}

/// Checks the `[sim]` table; every problem names its key (below `sim.`), value and unit.
pub fn validate(p: &SimParams) -> Vec<SimProblem> {
    let mut c = Checker(Vec::new());
    check_conditions(p, &mut c);
    check_components(p, &mut c);
    check_schedule(p, &mut c);
    check_sampling_and_faults(p, &mut c);
    check_fired(&p.fired, &mut c);
    c.0
}

/// The operating conditions: speed, gas states, temperatures, the gas model.
fn check_conditions(p: &SimParams, c: &mut Checker) {
    c.range("speed_rpm", p.speed_rpm, 500.0, 8000.0, "rpm");
    c.range("speed_drift_rpm", p.speed_drift_rpm, 0.0, 50.0, "rpm");
    c.range("speed_ripple_pct", p.speed_ripple_pct, 0.0, 20.0, "%");
    c.range(
        "intake_pressure_bar",
        p.intake_pressure_bar,
        0.3,
        6.0,
        "bar",
    );
    c.range(
        "intake_temperature_c",
        p.intake_temperature_c,
        -30.0,
        200.0,
        "C",
    );
    c.range(
        "exhaust_pressure_bar",
        p.exhaust_pressure_bar,
        0.3,
        6.0,
        "bar",
    );
    c.range(
        "exhaust_temperature_c",
        p.exhaust_temperature_c,
        -30.0,
        800.0,
        "C",
    );
    c.range(
        "crankcase_pressure_bar",
        p.crankcase_pressure_bar,
        0.3,
        3.0,
        "bar",
    );
    c.range("oil_temperature_c", p.oil_temperature_c, -30.0, 160.0, "C");
    c.range(
        "coolant_temperature_c",
        p.coolant_temperature_c,
        -30.0,
        130.0,
        "C",
    );
    c.range(
        "oil_pressure_base_bar",
        p.oil_pressure_base_bar,
        0.0,
        10.0,
        "bar",
    );
    c.range(
        "oil_pressure_bar_per_krpm",
        p.oil_pressure_bar_per_krpm,
        0.0,
        10.0,
        "bar/krpm",
    );
    c.range(
        "oil_pressure_relief_bar",
        p.oil_pressure_relief_bar,
        0.0,
        20.0,
        "bar",
    );
    c.range(
        "bearing_shell_rise_k_per_krpm",
        p.bearing_shell_rise_k_per_krpm,
        0.0,
        20.0,
        "K/krpm",
    );
    c.range("bearing_film_weight", p.bearing_film_weight, 0.0, 1.0, "");
    c.range("blowby_area_mm2", p.blowby_area_mm2, 0.0, 5.0, "mm^2");
    c.range(
        "heat_transfer_factor",
        p.heat_transfer_factor,
        0.0,
        5.0,
        "(factor)",
    );
    if let Some(g) = p.gamma {
        if !(g.is_finite() && g > 1.05 && g < 1.7) {
            c.push(
                "gamma",
                format!("= {g}: a ratio of specific heats between 1.05 and 1.7"),
            );
        }
    }
    c.range("fine_grid_deg", p.fine_grid_deg, 0.005, 0.05, "deg");
}

/// The friction components' parameters.
fn check_components(p: &SimParams, c: &mut Checker) {
    for comp in ["piston", "valvetrain", "bearing"] {
        let f = p.component(comp);
        c.range(
            &format!("fmep_{comp}_base_bar"),
            f.base_bar,
            -5.0,
            10.0,
            "bar",
        );
        c.range(
            &format!("fmep_{comp}_speed_bar_per_krpm"),
            f.speed_bar_per_krpm,
            -5.0,
            5.0,
            "bar/krpm",
        );
        c.range(
            &format!("fmep_{comp}_speed2_bar_per_krpm2"),
            f.speed2_bar_per_krpm2,
            -5.0,
            5.0,
            "bar/krpm^2",
        );
        c.range(
            &format!("fmep_{comp}_pmax_bar_per_bar"),
            f.pmax_bar_per_bar,
            -0.1,
            0.1,
            "bar/bar",
        );
        c.range(
            &format!("fmep_{comp}_viscosity_per_k"),
            f.viscosity_per_k,
            0.0,
            0.1,
            "1/K",
        );
    }
}

/// The operating-point schedule.
fn check_schedule(p: &SimParams, c: &mut Checker) {
    for (i, st) in p.schedule.iter().enumerate() {
        let k = |name: &str| format!("schedule[{i}].{name}");
        c.range(&k("speed_rpm"), st.speed_rpm, 500.0, 8000.0, "rpm");
        c.range(
            &k("intake_pressure_bar"),
            st.intake_pressure_bar,
            0.3,
            6.0,
            "bar",
        );
        c.range(
            &k("oil_temperature_c"),
            st.oil_temperature_c,
            -30.0,
            160.0,
            "C",
        );
        c.range(
            &k("coolant_temperature_c"),
            st.coolant_temperature_c,
            -30.0,
            130.0,
            "C",
        );
        c.range(&k("hold_s"), st.hold_s, 0.0, 1e6, "s");
        c.range(&k("ramp_s"), st.ramp_s, 0.0, 1e6, "s");
    }
}

/// The sampling rates and the injected faults.
fn check_sampling_and_faults(p: &SimParams, c: &mut Checker) {
    c.range(
        "fmep_reference_temperature_c",
        p.fmep_reference_temperature_c,
        -30.0,
        160.0,
        "C",
    );
    c.range(
        "friction_step_nm",
        p.friction_step_nm,
        -1000.0,
        1000.0,
        "N m",
    );
    c.range("torque_noise_nm", p.torque_noise_nm, 0.0, 100.0, "N m");
    c.range(
        "torque_can_rate_hz",
        p.torque_can_rate_hz,
        1.0,
        100_000.0,
        "Hz",
    );
    c.range("pressure_noise_bar", p.pressure_noise_bar, 0.0, 10.0, "bar");
    c.range(
        "pressure_offset_bar",
        p.pressure_offset_bar,
        -100.0,
        100.0,
        "bar",
    );
    c.range("pressure_drift_bar", p.pressure_drift_bar, 0.0, 1.0, "bar");
    c.range(
        "pressure_gain_error",
        p.pressure_gain_error,
        0.0,
        0.2,
        "(fraction)",
    );
    c.range("adc_lsb_bar", p.adc_lsb_bar, 0.0, 1.0, "bar");
    c.range("manifold_noise_bar", p.manifold_noise_bar, 0.0, 1.0, "bar");
    c.range(
        "tdc_probe_offset_deg",
        p.tdc_probe_offset_deg,
        -5.0,
        5.0,
        "deg",
    );
    c.range("tdc_probe_noise_v", p.tdc_probe_noise_v, 0.0, 1.0, "V");
    c.range("tdc_probe_gap_mm", p.tdc_probe_gap_mm, 0.1, 20.0, "mm");
    c.range("temperature_noise_c", p.temperature_noise_c, 0.0, 10.0, "C");
    c.range(
        "thermocouple_time_constant_s",
        p.thermocouple_time_constant_s,
        0.0,
        600.0,
        "s",
    );
    c.range(
        "temperature_rate_hz",
        p.temperature_rate_hz,
        0.1,
        1000.0,
        "Hz",
    );
    for (i, o) in p.open_thermocouples.iter().enumerate() {
        c.range(
            &format!("open_thermocouples[{i}].from_s"),
            o.from_s,
            0.0,
            1e9,
            "s",
        );
        if !(o.to_s.is_finite() && o.to_s > o.from_s) {
            c.push(
                &format!("open_thermocouples[{i}].to_s"),
                format!("= {} s: must be later than from_s ({} s)", o.to_s, o.from_s),
            );
        }
    }
    c.range(
        "thermocouple_burnout_c",
        p.thermocouple_burnout_c,
        -300.0,
        5000.0,
        "C",
    );
    check_encoder_and_sampling(p, c);
}

/// The encoder's faults and the time-sampled rate of `[sim]`.
fn check_encoder_and_sampling(p: &SimParams, c: &mut Checker) {
    c.range(
        "encoder_offset_deg",
        p.encoder_offset_deg,
        -90.0,
        90.0,
        "deg",
    );
    if !(p.missing_edge_probability.is_finite() && (0.0..0.5).contains(&p.missing_edge_probability))
    {
        c.push(
            "missing_edge_probability",
            format!(
                "= {}: must be a probability in [0, 0.5)",
                p.missing_edge_probability
            ),
        );
    }
    c.range(
        "time_sample_rate_hz",
        p.time_sample_rate_hz,
        1000.0,
        100_000_000.0,
        "Hz",
    );
    for (key, list) in [
        ("missing_edges", &p.missing_edges),
        ("extra_edges", &p.extra_edges),
    ] {
        let mut sorted = list.clone();
        sorted.sort_unstable();
        if sorted.windows(2).any(|w| w[0] == w[1]) {
            c.push(key, format!("= {list:?}: an edge is listed twice"));
        }
    }
}

/// The fuel burn of `[sim.fired]` (checked whether or not the engine is fired).
fn check_fired(f: &FiredParams, c: &mut Checker) {
    c.range("fired.heat_j", f.heat_j, 0.0, 20_000.0, "J");
    c.range("fired.mfb50_deg", f.mfb50_deg, -30.0, 60.0, "deg");
    c.range("fired.duration_deg", f.duration_deg, 5.0, 150.0, "deg");
    c.range("fired.wiebe_m", f.wiebe_m, 0.0, 5.0, "");
    c.range("fired.gamma", f.gamma, 1.1, 1.45, "");
    c.range("fired.mfb50_std_deg", f.mfb50_std_deg, 0.0, 10.0, "deg");
    c.range("fired.heat_cov_pct", f.heat_cov_pct, 0.0, 30.0, "%");
    c.range("fired.misfire_rate", f.misfire_rate, 0.0, 1.0, "");
    if let Some([_, k]) = f.misfires.iter().find(|[_, k]| *k == 0) {
        c.push(
            "fired.misfires",
            format!("names cylinder {k}: cylinders count from 1"),
        );
    }
}
