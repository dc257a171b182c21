//! `calibrate-tdc`: the TDC offset of every cylinder from motored cycles, and the config lines.

use anyhow::anyhow;
use frictiond::config::Config;
use frictiond::core::spec::TdcMethod;
use frictiond::core::{tdc, Core};
use frictiond::sim::Simulator;

use crate::args::{ConfigArgs, InputArgs, TdcMethodArg, TraceArgs};
use crate::failure::{runtime, usage, Failure};
use crate::trace_input::{stopped, Input};

pub fn calibrate_tdc(
    cfg: &ConfigArgs,
    input: &InputArgs,
    trace: &TraceArgs,
    method: TdcMethodArg,
    cycles: u64,
) -> Result<(), Failure> {
    let method_name = match method {
        TdcMethodArg::LossAngle => "loss_angle",
        TdcMethodArg::ModelFit => "model_fit",
        TdcMethodArg::Probe => "probe",
    };
    // Run the automatic method over the whole data with a window that holds every cycle.
    let sets = vec![
        format!("tdc.method=\"{method_name}\""),
        "tdc.window_cycles=100000".to_string(),
    ];
    let mut results = Vec::new();
    let (config, mut core) = if input.csv.is_some() || !input.mdf4.is_empty() {
        let mut input = Input::open(cfg, input, trace, &sets)?;
        let mut core = Core::new(&input.config.core).map_err(usage)?;
        stopped(input.each_record(|r| core.push(r, &mut results))?)?;
        (input.into_inner().config, core)
    } else {
        let mut all = cfg.sets.clone();
        all.extend(sets);
        let config = Config::load(&cfg.config, &all).map_err(usage)?;
        let mut sim = Simulator::new(&config.core, &config.sim).map_err(usage)?;
        let mut core = Core::new(&config.core).map_err(usage)?;
        let mut records = Vec::new();
        for _ in 0..cycles {
            records.clear();
            sim.next_cycle(&mut records);
            for r in &records {
                core.push(r, &mut results);
            }
        }
        (config, core)
    };
    debug_assert!(config.core.tdc.method != TdcMethod::Static);
    core.finish(&mut results);
    if results.is_empty() {
        return Err(runtime(anyhow!("no complete cycle in the data")));
    }
    // The systematic standard uncertainty of the method: the model fit's own (from the
    // independent reference), or the stated uncertainty of the given loss angle.
    let systematic_deg = |e: &tdc::TdcEstimate| match method {
        TdcMethodArg::ModelFit => tdc::model_fit_systematic_deg(e.loss_angle_deg),
        TdcMethodArg::LossAngle | TdcMethodArg::Probe => config.core.tdc.uncertainty_deg,
    };
    println!(
        "TDC by {method_name} over {} cycles{}:",
        results.len(),
        if method_name == "loss_angle" {
            format!(" (loss angle {} deg)", config.core.tdc.loss_angle_deg)
        } else {
            String::new()
        }
    );
    let mut offsets = Vec::new();
    let mut losses = Vec::new();
    let mut failed = Vec::new();
    for (number, est) in core.tdc_estimators() {
        let (est, shift_deg) = est.expect("calibrate-tdc runs an automatic method");
        let refusals = est.refusals();
        let refused = refusals
            .nonzero()
            .map(|(r, n)| format!("{n} {} ({r})", r.name()))
            .collect::<Vec<_>>()
            .join(", ");
        let total = est.accepted() + refusals.total();
        let estimate = est.estimate().map(|mut e| {
            e.offset_deg += shift_deg;
            e
        });
        match estimate {
            Some(e) if e.cycles >= tdc::MIN_CALIBRATION_CYCLES => {
                let sensitivity = results
                    .last()
                    .and_then(|r| r.cylinders.iter().find(|c| c.cylinder == number))
                    .and_then(|c| c.tdc_sensitivity_bar_per_deg);
                let sys = systematic_deg(&e);
                match report_calibration(number, &e, total, &refused, method, sys, sensitivity) {
                    Ok((offset, loss)) => {
                        offsets.push(offset);
                        losses.push(loss);
                    }
                    Err(why) => failed.push(why),
                }
            }
            e => failed.push(no_calibration(
                number,
                e.map_or(0, |e| e.cycles),
                total,
                &refused,
            )),
        }
    }
    if !failed.is_empty() {
        return Err(runtime(anyhow!(
            "no TDC calibration (no config lines printed) for {}",
            failed.join(", ")
        )));
    }
    println!(
        "\nconfig lines (static offset):\n[tdc]\nmethod = \"static\"\noffset_deg = [{}]",
        offsets.join(", ")
    );
    if method_name == "model_fit" {
        let loss = losses.iter().map(|l| l.0).sum::<f64>() / losses.len() as f64;
        let u_std = losses.iter().map(|l| l.1).fold(0.0, f64::max);
        println!(
            "\nor, to follow the offset live by the loss-angle method with the implied loss angle:\n[tdc]\nmethod = \"loss_angle\"\nloss_angle_deg = {loss:.3}\nuncertainty_deg = {u_std:.3}"
        );
    }
    Ok(())
}

/// Prints one cylinder's calibration and returns its config offset and its loss angle with the
/// loss angle's standard uncertainty; or, where the model fit's U is above the bound it is
/// checked to, says so and returns the reason.
fn report_calibration(
    number: u32,
    e: &tdc::TdcEstimate,
    total: u64,
    refused: &str,
    method: TdcMethodArg,
    sys: f64,
    sensitivity: Option<f64>,
) -> Result<(String, (f64, f64)), String> {
    let n = e.cycles as f64;
    let u_offset = e.expanded_uncertainty_deg(sys);
    let u_loss = e.loss_angle_expanded_uncertainty_deg(sys);
    println!(
        "  cylinder {number}: offset {:+.3} deg (std {:.3} deg per cycle, standard error {:.4} deg, U {:.3} deg at k = 2), {} of {total} cycles",
        e.offset_deg,
        e.std_deg,
        e.std_deg / n.sqrt(),
        u_offset,
        e.cycles,
    );
    // The probe measures no loss angle.
    if !matches!(method, TdcMethodArg::Probe) {
        println!(
            "      loss angle {:+.3} deg (peak before TDC; std {:.3} deg per cycle, U {:.3} deg at k = 2)",
            e.loss_angle_deg, e.loss_angle_std_deg, u_loss,
        );
    }
    if !refused.is_empty() {
        println!("      refused: {refused}");
    }
    if let Some(s) = sensitivity {
        println!("      dIMEPn/dtheta {s:.3} bar/deg");
    }
    // Beyond its bound the model fit is not known to be right within U.
    if matches!(method, TdcMethodArg::ModelFit) && u_offset > tdc::MODEL_FIT_MAX_U_DEG {
        println!(
            "      no calibration: U {u_offset:.3} deg is above the {} deg the model fit is checked to; its bias grows with the implied loss angle's distance from {} deg (strong heat loss, a large crevice): use a TDC probe, or the loss-angle method with a known loss angle",
            tdc::MODEL_FIT_MAX_U_DEG,
            tdc::MODEL_FIT_UNBIASED_LOSS_DEG,
        );
        return Err(format!(
            "cylinder {number} (U {u_offset:.3} deg above {} deg at a loss angle of {:.3} deg)",
            tdc::MODEL_FIT_MAX_U_DEG,
            e.loss_angle_deg
        ));
    }
    Ok((
        format!("{:.3}", e.offset_deg),
        (e.loss_angle_deg, u_loss / 2.0),
    ))
}

/// Prints why a cylinder has too few estimates for a calibration and returns the reason.
fn no_calibration(number: u32, got: usize, total: u64, refused: &str) -> String {
    println!(
        "  cylinder {number}: no calibration: {got} of {total} cycles gave an estimate, at least {} are needed; refused: {}",
        tdc::MIN_CALIBRATION_CYCLES,
        if refused.is_empty() { "none" } else { refused },
    );
    format!(
        "cylinder {number} ({got} of {total} cycles{}{})",
        if refused.is_empty() {
            ""
        } else {
            "; refused: "
        },
        refused
    )
}
