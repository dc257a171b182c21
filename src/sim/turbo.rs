//! The simulated turbocharger bearing-friction bench (`[turbo_sim]`): rotor speed steps, a
//! bearing friction model, and the five time-stamped channels of [`crate::core::turbo`].
//!
//! Friction model of the rotor bearings (floating bushings, hydrodynamic):
//! `M_f = (base + speed * n + speed2 * n^2) * exp(viscosity * (ref - T_oil))` (N mm, n in
//! 1000 rpm): it rises with speed and falls with the oil inlet temperature. The drag-torque
//! sensor (range `[turbo].torque_range_nmm`, 100 N mm) adds Gaussian noise and clips at its
//! range; the speed pickup, the thermocouple and the pressure transducers add noise of their
//! own. Every channel is sampled at `sample_rate_hz`.

use serde::{Deserialize, Serialize};

use crate::core::turbo::{friction_power_w, CH_OIL_P, CH_OIL_T, CH_SPEED, CH_THRUST, CH_TORQUE};
use crate::record::ScalarSample;
use crate::sim::rng::Rng;

/// One step of `turbo_sim.steps`: a linear ramp of `ramp_s` (from the previous step, the
/// first from `start_speed_rpm` and `start_oil_temperature_c`), then a hold of `hold_s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TurboStep {
    pub rotor_speed_rpm: f64,
    pub oil_temperature_c: f64,
    pub hold_s: f64,
    #[serde(default)]
    pub ramp_s: f64,
}

/// `[turbo_sim]`: the simulated bench.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TurboSimParams {
    /// `false` switches every noise off.
    pub noise: bool,
    pub seed: u64,
    /// Sample rate of every channel (Hz).
    pub sample_rate_hz: f64,
    pub start_speed_rpm: f64,
    pub start_oil_temperature_c: f64,
    /// Oil inlet pressure (bar gauge) and thrust load (N), constant.
    pub oil_pressure_bar: f64,
    pub thrust_load_n: f64,
    /// The friction model (N mm, n in 1000 rpm).
    pub friction_base_nmm: f64,
    pub friction_speed_nmm_per_krpm: f64,
    pub friction_speed2_nmm_per_krpm2: f64,
    /// Exponential oil-temperature (viscosity) coefficient (1/K).
    pub friction_viscosity_per_k: f64,
    /// Oil temperature at which the viscosity factor is 1 (C).
    pub friction_reference_temperature_c: f64,
    /// Noise of the channels.
    pub speed_noise_rpm: f64,
    pub torque_noise_nmm: f64,
    pub temperature_noise_c: f64,
    pub pressure_noise_bar: f64,
    pub thrust_noise_n: f64,
    /// Range of the drag-torque sensor: samples are clipped to +/- this (N mm).
    pub torque_range_nmm: f64,
    pub steps: Vec<TurboStep>,
}

impl Default for TurboSimParams {
    fn default() -> Self {
        TurboSimParams {
            noise: true,
            seed: 1,
            sample_rate_hz: 200.0,
            start_speed_rpm: 0.0,
            start_oil_temperature_c: 90.0,
            oil_pressure_bar: 3.0,
            thrust_load_n: 20.0,
            friction_base_nmm: 2.0,
            friction_speed_nmm_per_krpm: 0.12,
            friction_speed2_nmm_per_krpm2: 0.0002,
            friction_viscosity_per_k: 0.015,
            friction_reference_temperature_c: 90.0,
            speed_noise_rpm: 50.0,
            torque_noise_nmm: 0.3,
            temperature_noise_c: 0.05,
            pressure_noise_bar: 0.01,
            thrust_noise_n: 0.5,
            torque_range_nmm: 100.0,
            steps: Vec::new(),
        }
    }
}

/// Checks `[turbo_sim]`; each problem as (key below `turbo_sim.`, message).
pub fn validate(p: &TurboSimParams) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut range = |key: String, v: f64, lo: f64, hi: f64, unit: &str| {
        if !(v.is_finite() && v >= lo && v <= hi) {
            out.push((
                key,
                format!("= {v} {unit}: must be between {lo} and {hi} {unit}"),
            ));
        }
    };
    range(
        "sample_rate_hz".into(),
        p.sample_rate_hz,
        1.0,
        100_000.0,
        "Hz",
    );
    range(
        "start_speed_rpm".into(),
        p.start_speed_rpm,
        0.0,
        400_000.0,
        "rpm",
    );
    for (key, v) in [
        ("speed_noise_rpm", p.speed_noise_rpm),
        ("torque_noise_nmm", p.torque_noise_nmm),
        ("temperature_noise_c", p.temperature_noise_c),
        ("pressure_noise_bar", p.pressure_noise_bar),
        ("thrust_noise_n", p.thrust_noise_n),
    ] {
        range(key.into(), v, 0.0, 1000.0, "");
    }
    range(
        "friction_viscosity_per_k".into(),
        p.friction_viscosity_per_k,
        0.0,
        0.1,
        "1/K",
    );
    range(
        "torque_range_nmm".into(),
        p.torque_range_nmm,
        1.0,
        10_000.0,
        "N mm",
    );
    for (i, s) in p.steps.iter().enumerate() {
        range(
            format!("steps[{i}].rotor_speed_rpm"),
            s.rotor_speed_rpm,
            0.0,
            400_000.0,
            "rpm",
        );
        range(
            format!("steps[{i}].oil_temperature_c"),
            s.oil_temperature_c,
            -30.0,
            160.0,
            "C",
        );
        range(format!("steps[{i}].hold_s"), s.hold_s, 0.0, 1e6, "s");
        range(format!("steps[{i}].ramp_s"), s.ramp_s, 0.0, 1e6, "s");
    }
    out
}

impl TurboSimParams {
    /// The model's drag torque (N mm) at rotor speed `n_rpm` and oil temperature `oil_c`.
    pub fn drag_torque_nmm(&self, n_rpm: f64, oil_c: f64) -> f64 {
        let k = n_rpm / 1000.0;
        (self.friction_base_nmm
            + self.friction_speed_nmm_per_krpm * k
            + self.friction_speed2_nmm_per_krpm2 * k * k)
            * (self.friction_viscosity_per_k * (self.friction_reference_temperature_c - oil_c))
                .exp()
    }

    /// Total length of the steps (s).
    pub fn duration_s(&self) -> f64 {
        self.steps.iter().map(|s| s.ramp_s + s.hold_s).sum()
    }

    /// Set point (speed, oil temperature), step and whether it holds at time `t_s`.
    pub fn set_point(&self, t_s: f64) -> (f64, f64, Option<usize>, bool) {
        let mut prev = (self.start_speed_rpm, self.start_oil_temperature_c);
        let mut t0 = 0.0;
        for (i, s) in self.steps.iter().enumerate() {
            let to = (s.rotor_speed_rpm, s.oil_temperature_c);
            let ramp_end = t0 + s.ramp_s;
            if t_s < ramp_end {
                let x = ((t_s - t0) / s.ramp_s).clamp(0.0, 1.0);
                return (
                    prev.0 + x * (to.0 - prev.0),
                    prev.1 + x * (to.1 - prev.1),
                    Some(i),
                    false,
                );
            }
            prev = to;
            t0 = ramp_end + s.hold_s;
            if t_s < t0 {
                return (to.0, to.1, Some(i), true);
            }
        }
        (prev.0, prev.1, self.steps.len().checked_sub(1), true)
    }

    /// The truth of every hold.
    pub fn holds(&self) -> Vec<TurboTruth> {
        let mut t0 = 0.0;
        let mut out = Vec::new();
        for (i, s) in self.steps.iter().enumerate() {
            let start = t0 + s.ramp_s;
            t0 = start + s.hold_s;
            let m = self.drag_torque_nmm(s.rotor_speed_rpm, s.oil_temperature_c);
            out.push(TurboTruth {
                step: i as u32,
                t_start_ns: (start * 1e9).round() as i64,
                t_end_ns: (t0 * 1e9).round() as i64,
                rotor_speed_rpm: s.rotor_speed_rpm,
                oil_temperature_c: s.oil_temperature_c,
                drag_torque_nmm: m,
                friction_power_w: friction_power_w(s.rotor_speed_rpm, m),
            });
        }
        out
    }

    /// Every sample of the run, in time order (all channels at each instant).
    pub fn samples(&self) -> Vec<ScalarSample> {
        let noise = |v: f64| if self.noise { v } else { 0.0 };
        let mut rng = Rng::new(self.seed, 11);
        let dt = 1.0 / self.sample_rate_hz;
        let n = (self.duration_s() * self.sample_rate_hz).floor() as u64;
        let mut out = Vec::with_capacity(n as usize * 5);
        for k in 0..n {
            let t = k as f64 * dt;
            let t_ns = (t * 1e9).round() as i64;
            let (speed, oil, _, _) = self.set_point(t);
            let m = self.drag_torque_nmm(speed, oil);
            let values = [
                (CH_SPEED, speed + noise(self.speed_noise_rpm) * rng.normal()),
                (
                    CH_TORQUE,
                    (m + noise(self.torque_noise_nmm) * rng.normal())
                        .clamp(-self.torque_range_nmm, self.torque_range_nmm),
                ),
                (
                    CH_OIL_T,
                    oil + noise(self.temperature_noise_c) * rng.normal(),
                ),
                (
                    CH_OIL_P,
                    self.oil_pressure_bar + noise(self.pressure_noise_bar) * rng.normal(),
                ),
                (
                    CH_THRUST,
                    self.thrust_load_n + noise(self.thrust_noise_n) * rng.normal(),
                ),
            ];
            for (channel, value) in values {
                out.push(ScalarSample {
                    t_ns,
                    channel,
                    value,
                });
            }
        }
        out
    }
}

/// The truth of one hold of the turbo bench.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TurboTruth {
    pub step: u32,
    pub t_start_ns: i64,
    pub t_end_ns: i64,
    pub rotor_speed_rpm: f64,
    pub oil_temperature_c: f64,
    pub drag_torque_nmm: f64,
    pub friction_power_w: f64,
}
