//! TDC without a loss angle on the motored tuning reference (its own thermodynamics,
//! Hohenberg heat transfer, blow-by and a crevice volume; see `reference/motored.rs`), over a
//! grid of speed, intake pressure, compression ratio, heat transfer, resolution and noise.
//!
//! The method's constants (search window, crevice fallback, systematic term, and for a stated
//! crevice the heat-loss shape, the wall temperature's angle and the refit's search range)
//! were fitted on this grid, so its figures are in-family: they show that the fit and its
//! stated U keep what they were tuned to, and that at least [`MIN_ACCEPTED`] of the
//! [`cases::CYCLES`] cycles of every case give an estimate.

use crate::reference;

use frictiond::core::kinematics::Geometry;
use frictiond::core::tdc::{self, TdcEstimator};
use reference::cases::{self, mean_std, median, trace, Case};
use reference::motored::{Cycle, Engine};

/// The fewest cycles of a case's 100 that must give an estimate: a method that refuses most
/// cycles and calibrates on the rest would otherwise pass.
const MIN_ACCEPTED: usize = 80;

/// What the model fit gives on one case of the grid.
struct Outcome {
    /// Median and mean over the cycles of (estimate - truth), deg.
    median_error_deg: f64,
    mean_error_deg: f64,
    std_deg: f64,
    /// The expanded uncertainty (k = 2) that `calibrate-tdc` states for the mean.
    u_deg: f64,
    /// Mean implied loss angle minus the true one, and its stated expanded uncertainty.
    loss_error_deg: f64,
    u_loss_deg: f64,
    loss_true_deg: f64,
    accepted: usize,
    refused: String,
    /// Mean error of the loss-angle method run with the implied loss angle.
    loss_method_error_deg: f64,
}

/// The tuning engine's crevice, as a fraction of the clearance volume (`Engine::yanmar`).
const CREVICE_FRACTION: f64 = 0.02;

/// The case's geometry with a stated crevice of `crevice_fraction` of its clearance volume.
fn geometry_with_crevice(case: &Case, crevice_fraction: f64) -> Geometry {
    let g = case.geometry();
    g.with_crevice_volume_cm3(crevice_fraction * g.clearance_m3() * 1e6)
        .expect("a crevice smaller than the clearance volume")
}

/// The model fit on one case, with a stated crevice of `crevice_fraction` of the clearance
/// volume (0: none stated, the crevice-free fit).
fn run(case: &Case, seed: u64, crevice_fraction: f64, systematic: impl Fn(f64) -> f64) -> Outcome {
    let loss_true = -case.nominal().peak_true_deg();
    let g = geometry_with_crevice(case, crevice_fraction);
    let recs = cases::record(case, seed);
    let step = case.step_deg;
    let mut est = TdcEstimator::new(cases::CYCLES);
    let mut errors = Vec::new();
    for r in &recs {
        let c = tdc::model_fit(&trace(&r.pressure_bar, step), &g, 0.0);
        if let Ok(c) = c {
            errors.push(c.offset_deg - case.tdc_offset_deg);
        }
        est.push(c);
    }
    let e = est.estimate().expect("the model fit gives estimates");
    assert!(e.cycles >= tdc::MIN_CALIBRATION_CYCLES);
    let sys = systematic(e.loss_angle_deg);
    let loss_method: Vec<f64> = recs
        .iter()
        .filter_map(|r| {
            tdc::loss_angle_offset_deg(&trace(&r.pressure_bar, step), e.loss_angle_deg).ok()
        })
        .map(|x| x - case.tdc_offset_deg)
        .collect();
    let (mean, std) = mean_std(&errors);
    Outcome {
        median_error_deg: median(&errors),
        mean_error_deg: mean,
        std_deg: std,
        u_deg: e.expanded_uncertainty_deg(sys),
        loss_error_deg: e.loss_angle_deg - loss_true,
        u_loss_deg: e.loss_angle_expanded_uncertainty_deg(sys),
        loss_true_deg: loss_true,
        accepted: e.cycles,
        refused: est
            .refusals()
            .nonzero()
            .map(|(r, k)| format!("{k} {}", r.name()))
            .collect::<Vec<_>>()
            .join(", "),
        loss_method_error_deg: mean_std(&loss_method).0,
    }
}

/// The grid's figures for one stated crevice: cases within 0.1 deg, cases whose error U
/// covers, and the worst absolute median error (deg). Asserts what holds for every case.
fn grid_figures(crevice_fraction: f64) -> (usize, usize, f64) {
    let grid = cases::grid();
    let mut within = 0;
    let mut covered = 0;
    let mut loss_covered = 0;
    let mut worst: f64 = 0.0;
    eprintln!(
        "stated crevice: {:.1} % of the clearance volume",
        crevice_fraction * 100.0
    );
    eprintln!(
        "case                                                   loss   median   mean    std      U  | loss err  U_loss | cycles"
    );
    for (i, case) in grid.iter().enumerate() {
        let o = run(
            case,
            100 + i as u64,
            crevice_fraction,
            tdc::model_fit_systematic_deg,
        );
        worst = worst.max(o.median_error_deg.abs());
        let ok_tol = o.median_error_deg.abs() <= 0.1;
        let ok_u = o.median_error_deg.abs() <= o.u_deg && o.mean_error_deg.abs() <= o.u_deg;
        within += ok_tol as usize;
        covered += ok_u as usize;
        loss_covered += (o.loss_error_deg.abs() <= o.u_loss_deg) as usize;
        eprintln!(
            "{:2} {}  {:5.3}  {:+.3}  {:+.3}  {:.3}  {:.3}  |  {:+.3}   {:.3}  | {}{}{}",
            i,
            case.label(),
            o.loss_true_deg,
            o.median_error_deg,
            o.mean_error_deg,
            o.std_deg,
            o.u_deg,
            o.loss_error_deg,
            o.u_loss_deg,
            o.accepted,
            if o.refused.is_empty() {
                ""
            } else {
                ", refused "
            },
            o.refused
        );
        // The loss-angle method with the implied loss angle finds the fit's offset again. This
        // is an identity of the two code paths (the implied loss angle is defined so), a check
        // that they agree, not a result on accuracy.
        assert!(
            (o.loss_method_error_deg - o.mean_error_deg).abs() < 0.01,
            "case {i}: loss-angle method {} vs fit {}",
            o.loss_method_error_deg,
            o.mean_error_deg
        );
        assert!(
            o.accepted >= MIN_ACCEPTED,
            "case {i}: only {} of {} cycles gave an estimate (refused {})",
            o.accepted,
            cases::CYCLES,
            o.refused
        );
        // Every case is within 0.1 deg or covered by the stated uncertainty.
        assert!(
            ok_tol || ok_u,
            "case {i}: error {} > U {}",
            o.median_error_deg,
            o.u_deg
        );
    }
    let n = grid.len();
    eprintln!(
        "{within} of {n} cases within 0.1 deg (median), worst {worst:.3} deg; U covers the error on {covered} of {n}, U_loss the loss-angle error on {loss_covered} of {n}"
    );
    // Coverage: the stated U holds on at least 95 % of the cases.
    assert!(covered as f64 >= 0.95 * n as f64, "{covered} of {n}");
    assert!(
        loss_covered as f64 >= 0.95 * n as f64,
        "{loss_covered} of {n}"
    );
    (within, covered, worst)
}

#[test]
fn model_fit_holds_on_the_independent_reference() {
    let (within, _, worst) = grid_figures(0.0);
    // Without a stated crevice the fit is the crevice-free one: 10 of 16 within 0.1 deg, the
    // strongest heat loss +0.52 deg late.
    assert!(within >= 10, "{within} of 16 within 0.1 deg");
    assert!(worst < 0.55, "worst {worst} deg");
}

#[test]
fn a_stated_crevice_removes_most_of_the_shortfall() {
    // With the tuning engine's crevice stated (2 % of the clearance volume) the fit accounts
    // for the crevice's gas and takes Hohenberg's heat-loss shape: the large-loss cases come
    // out less late, and more cases fall within 0.1 deg than without.
    let (within, _, worst) = grid_figures(CREVICE_FRACTION);
    assert!(within >= 12, "{within} of 16 within 0.1 deg");
    assert!(worst < 0.3, "worst {worst} deg");
}

#[test]
fn a_constant_uncertainty_would_not_cover_the_reference() {
    // The loss-angle term of the stated uncertainty is needed: 0.05 deg alone does not cover
    // the cases with strong heat loss, so the coverage check above can fail.
    let grid = cases::grid();
    let uncovered = grid
        .iter()
        .enumerate()
        .filter(|(i, case)| {
            let o = run(case, 100 + *i as u64, 0.0, |_| 0.05);
            o.mean_error_deg.abs() > o.u_deg
        })
        .count();
    eprintln!(
        "constant 0.05 deg: {uncovered} of {} cases not covered",
        grid.len()
    );
    assert!(uncovered as f64 > 0.05 * grid.len() as f64);
}

/// The model fit's error (deg) and implied loss angle on one noiseless cycle of the tuning
/// engine at 0.1 deg, with the given blow-by area (mm²) and crevice (fraction of the
/// clearance volume).
fn noiseless(
    engine: (f64, f64, f64),
    heat_scale: f64,
    blowby_mm2: f64,
    crevice_fraction: f64,
) -> (f64, f64) {
    noiseless_stated(engine, heat_scale, blowby_mm2, crevice_fraction, 0.0)
}

/// [`noiseless`] with a crevice of `stated_fraction` of the clearance volume given to the fit.
fn noiseless_stated(
    (rpm, p_intake_bar, compression_ratio): (f64, f64, f64),
    heat_scale: f64,
    blowby_mm2: f64,
    crevice_fraction: f64,
    stated_fraction: f64,
) -> (f64, f64) {
    let mut e = Engine::yanmar(compression_ratio, rpm, p_intake_bar, heat_scale);
    e.blowby_mm2 = blowby_mm2;
    e.crevice_fraction = crevice_fraction;
    let cycle = Cycle::integrate(&e, e.p_intake_bar, e.t_ivc_k);
    let p = cycle.record(0.0, 0.1, 0.3, || 0.0);
    let g = Geometry::new(86.0, 75.0, 118.0, 0.0, compression_ratio).expect("a valid engine");
    let g = g
        .with_crevice_volume_cm3(stated_fraction * g.clearance_m3() * 1e6)
        .expect("a crevice smaller than the clearance volume");
    let c = tdc::model_fit(&trace(&p, 0.1), &g, 0.0).expect("a noiseless cycle gives an estimate");
    (c.offset_deg, c.loss_angle_deg)
}

#[test]
fn the_crevice_and_strong_heat_loss_cause_the_shortfall() {
    // The cause of the loss-angle shortfall, found by switching the reference's losses off one
    // at a time on noiseless cycles: the crevice makes the fit early at weak heat loss and late
    // at strong, blow-by hardly matters, and with both the error follows the straight line in
    // the implied loss angle that `model_fit_systematic_deg` states.
    let engines = [
        (800.0, 1.0, 21.2),
        (800.0, 3.0, 15.0),
        (2000.0, 1.0, 21.2),
        (4000.0, 3.0, 22.0),
    ];
    eprintln!("engine                 heat  error  implied  no blow-by  no crevice  line");
    for engine in engines {
        for heat in [0.5, 1.0, 2.0, 3.0] {
            let (err, implied) = noiseless(engine, heat, 0.15, 0.02);
            let (no_blowby, _) = noiseless(engine, heat, 0.0, 0.02);
            let (no_crevice, _) = noiseless(engine, heat, 0.15, 0.0);
            let line = 0.28 * (implied - tdc::MODEL_FIT_UNBIASED_LOSS_DEG);
            eprintln!(
                "{:4} rpm {} bar CR {:4}  x{heat:.1}  {err:+.3}  {implied:.3}    {no_blowby:+.3}      {no_crevice:+.3}     {line:+.3}",
                engine.0, engine.1, engine.2
            );
            assert!(
                (err - no_blowby).abs() < 0.035,
                "blow-by: {err} vs {no_blowby}"
            );
            assert!((err - line).abs() < 0.03, "line: {err} vs {line}");
            if heat == 0.5 {
                assert!(
                    err < no_crevice - 0.02,
                    "crevice early: {err} vs {no_crevice}"
                );
            }
            if heat == 3.0 {
                assert!(
                    err > no_crevice + 0.04,
                    "crevice late: {err} vs {no_crevice}"
                );
            }
        }
    }
}

#[test]
fn a_stated_crevice_fixes_the_noiseless_cycles_of_the_cause_check() {
    // The engines of the cause check above, noiseless, with their crevice stated: the error
    // at three times the heat transfer falls from up to +0.32 deg to below 0.1 deg.
    let engines = [
        (800.0, 1.0, 21.2),
        (800.0, 3.0, 15.0),
        (2000.0, 1.0, 21.2),
        (4000.0, 3.0, 22.0),
    ];
    eprintln!("engine                 heat  crevice-free fit  stated crevice");
    let mut worst: f64 = 0.0;
    for engine in engines {
        for heat in [0.5, 1.0, 2.0, 3.0] {
            let (free, _) = noiseless(engine, heat, 0.15, CREVICE_FRACTION);
            let (stated, _) =
                noiseless_stated(engine, heat, 0.15, CREVICE_FRACTION, CREVICE_FRACTION);
            eprintln!(
                "{:4} rpm {} bar CR {:4}  x{heat:.1}  {free:+.3}            {stated:+.3}",
                engine.0, engine.1, engine.2
            );
            worst = worst.max(stated.abs());
            if heat == 3.0 {
                assert!(stated < free - 0.02, "x3 heat: {stated} vs {free}");
            }
        }
    }
    eprintln!("worst error with the crevice stated: {worst:.3} deg");
    assert!(worst < 0.1, "{worst}");
}

#[test]
fn a_stated_crevice_does_not_depend_much_on_the_prior() {
    // The window and the pressure offset are chosen at the prior, and the crevice-aware refit
    // searches near the crevice-free offset: the estimate must still not follow the prior.
    let grid = cases::grid();
    let mut worst: f64 = 0.0;
    for i in [0, 9, 15] {
        let case = &grid[i];
        let g = geometry_with_crevice(case, CREVICE_FRACTION);
        let step = case.step_deg;
        for r in cases::record(case, 100 + i as u64).iter().take(10) {
            let t = trace(&r.pressure_bar, step);
            let at = |prior: f64| tdc::model_fit(&t, &g, prior).map(|c| c.offset_deg);
            let base = at(case.tdc_offset_deg).expect("an estimate at the true offset");
            for shift in [-1.5, -0.5, 0.5, 1.5] {
                let x = at(case.tdc_offset_deg + shift).expect("an estimate");
                worst = worst.max((x - base).abs());
            }
        }
    }
    eprintln!("largest change with the prior: {worst:.4} deg");
    assert!(worst < 0.05, "{worst}");
}
