//! Friction campaigns on the simulated rig: a `sim.schedule` through the core, its results into
//! the `PointDetector`, compared with the simulator's truth of the holds; the strip-down stage
//! `no_pistons` against the truth's valve train + bearings; the turbocharger bench analysis
//! against its model.

use std::collections::BTreeMap;
use std::path::Path;

use frictiond::config::{Config, DbcSource};
use frictiond::core::operating_point::PointDetector;
use frictiond::core::turbo;
use frictiond::daemon::Observer;
use frictiond::result::{CycleResult, OperatingPoint};
use frictiond::sim::bearings::{BearingTable, BEARING_CSV_HEADER};
use frictiond::sim::CycleTruth;
use frictiond::simulated::{self, SimulatedOptions};

const DEMO: &str = include_str!("../../config/demo.toml");

/// Holds at 1500 and 2500 rpm, a lower load, then hotter oil and coolant.
const SCHEDULE: &str = "sim.schedule=[\
    {speed_rpm = 1500.0, intake_pressure_bar = 2.0, oil_temperature_c = 90.0, coolant_temperature_c = 90.0, hold_s = 14.0, ramp_s = 0.0},\
    {speed_rpm = 2500.0, intake_pressure_bar = 2.0, oil_temperature_c = 90.0, coolant_temperature_c = 90.0, hold_s = 12.0, ramp_s = 2.0},\
    {speed_rpm = 2500.0, intake_pressure_bar = 1.5, oil_temperature_c = 90.0, coolant_temperature_c = 90.0, hold_s = 12.0, ramp_s = 2.0},\
    {speed_rpm = 2500.0, intake_pressure_bar = 1.5, oil_temperature_c = 100.0, coolant_temperature_c = 95.0, hold_s = 16.0, ramp_s = 5.0}]";
const HOLDS: usize = 4;
const DURATION_S: f64 = 14.0 + 14.0 + 14.0 + 21.0;

fn config(stage: &str) -> Config {
    let dbc = [DbcSource {
        name: "frictiond.dbc".into(),
        origin: "frictiond.dbc".into(),
        text: include_str!("../../config/frictiond.dbc").into(),
    }];
    Config::from_toml_str_with_dbc(
        DEMO,
        Path::new("demo.toml"),
        &[
            SCHEDULE.into(),
            format!("sim.stage=\"{stage}\""),
            format!("points.stage=\"{stage}\""),
            "points.cycles=60".into(),
            "steady.cycles=30".into(),
        ],
        &dbc,
    )
    .unwrap()
}

#[derive(Default)]
struct Collect {
    results: Vec<CycleResult>,
    truth: Vec<CycleTruth>,
}

impl Observer for Collect {
    fn result(&mut self, r: &CycleResult, _: std::time::Instant) {
        self.results.push(r.clone());
    }
    fn truth(&mut self, t: &CycleTruth) {
        self.truth.push(t.clone());
    }
}

/// Runs the schedule through the core; the points of its results and the truth by cycle.
fn run(stage: &str) -> (Vec<OperatingPoint>, BTreeMap<u64, CycleTruth>, Collect) {
    let c = config(stage);
    let mut out = Collect::default();
    simulated::run(
        &c,
        &SimulatedOptions {
            duration_s: Some(DURATION_S),
            record: None,
        },
        &frictiond::daemon::Shutdown::new(),
        &mut out,
    )
    .unwrap();
    let mut d = PointDetector::new(c.raw.points.clone(), c.raw.steady.clone());
    let points: Vec<OperatingPoint> = out.results.iter().filter_map(|r| d.push(r)).collect();
    let truth = out.truth.iter().map(|t| (t.cycle, t.clone())).collect();
    (points, truth, out)
}

/// Every point lies inside one hold (all its cycles hold the same step), and the holds
/// `want` give exactly one point each, the others none.
fn check_points_in_holds(
    points: &[OperatingPoint],
    truth: &BTreeMap<u64, CycleTruth>,
    want: &[u32],
) {
    let mut steps = Vec::new();
    for p in points {
        let step = truth[&p.first_cycle].schedule_step.unwrap();
        for c in p.first_cycle..=p.last_cycle {
            let t = &truth[&c];
            assert!(
                t.holding && t.schedule_step == Some(step),
                "point {} (cycles {}..={}) reaches cycle {c}, which is {} step {:?}",
                p.point,
                p.first_cycle,
                p.last_cycle,
                if t.holding { "holding" } else { "ramping to" },
                t.schedule_step
            );
        }
        steps.push(step);
    }
    assert_eq!(steps, want, "one point per hold: {points:#?}");
}

fn truth_mean(
    p: &OperatingPoint,
    truth: &BTreeMap<u64, CycleTruth>,
    f: impl Fn(&CycleTruth) -> f64,
) -> f64 {
    let v: Vec<f64> = (p.first_cycle..=p.last_cycle)
        .map(|c| f(&truth[&c]))
        .collect();
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn scheduled_holds_become_points_with_the_truths_fmep() {
    let (points, truth, out) = run("full");
    // Ramps are in the truth, and the truth's FMEP is the sum of its components.
    assert!(out.truth.iter().any(|t| !t.holding));
    for t in out.truth.iter().filter(|t| t.holding && t.cycle > 0) {
        let sum = t.fmep_piston_bar + t.fmep_valvetrain_bar + t.fmep_bearing_bar;
        assert!((t.model_fmep_bar - sum).abs() < 1e-12);
        assert!((t.fmep_bar - sum).abs() < 0.02, "{} vs {sum}", t.fmep_bar);
    }
    check_points_in_holds(&points, &truth, &[0, 1, 2, 3]);
    for p in &points {
        assert_eq!(p.stage.as_deref(), Some("full"));
        let f = p.fmep_bar.unwrap();
        let u = p.fmep_uncertainty_bar.unwrap();
        let want = truth_mean(p, &truth, |t| t.fmep_bar);
        assert!(
            (f.mean - want).abs() <= u,
            "point {}: FMEP {:.4} ± {u:.4} bar, truth {want:.4}",
            p.point,
            f.mean
        );
        // The set point is what the point measured.
        let step = truth[&p.first_cycle].clone();
        assert!((p.speed_rpm.unwrap().mean - step.model_speed_rpm).abs() < 5.0);
        let oil = p.temperatures_c["oil_supply"].mean;
        // The thermocouple (2 s lag) may still settle within the steady band.
        assert!((oil - step.oil_temperature_c).abs() < 1.0, "{oil}");
        // The camshaft drive torque: its cycle mean is the valve train's drag at the camshaft,
        // its event mean adds the valve springs' share, and referred to the crank it measures
        // the valve train's FMEP.
        let cam = p.cam_torque_mean_nm.unwrap();
        let want = truth_mean(p, &truth, |t| t.cam_torque_mean_nm);
        assert!(
            (cam.mean - want).abs() < 0.02 + cam.ci95,
            "{cam:?} vs {want}"
        );
        let event = p.cam_torque_event_mean_nm.unwrap();
        let want_event = truth_mean(p, &truth, |t| t.cam_torque_event_mean_nm);
        assert!(
            (event.mean - want_event).abs() < 0.1,
            "{event:?} vs {want_event}"
        );
        assert!(
            (event.mean - cam.mean).abs() > 0.1,
            "the springs show in the event"
        );
        let fmep_cam = p.cam_drive_fmep_bar.unwrap().mean;
        let want_vt = truth_mean(p, &truth, |t| t.fmep_valvetrain_bar);
        assert!(
            (fmep_cam - want_vt).abs() < 0.002,
            "{fmep_cam} vs {want_vt}"
        );
    }
    // The split at 2500 rpm, 2.0 bar, 90 C is plausible: piston group the largest part.
    let t = &truth[&points[1].first_cycle];
    let total = t.model_fmep_bar;
    assert!(t.fmep_piston_bar / total > 0.35 && t.fmep_piston_bar / total < 0.55);
    assert!(t.fmep_bearing_bar / total > 0.2 && t.fmep_bearing_bar / total < 0.4);
    assert!(t.fmep_valvetrain_bar / total > 0.15 && t.fmep_valvetrain_bar / total < 0.35);
    // Hotter oil: less friction.
    assert!(points[3].fmep_bar.unwrap().mean < points[2].fmep_bar.unwrap().mean);
}

#[test]
fn no_pistons_stage_measures_valve_train_plus_bearings() {
    let (points, truth, out) = run("no_pistons");
    // Without compression the load step (hold 1 to hold 2) leaves the peak pressure at the
    // crankcase's; the intake pressure band tells the two holds apart.
    check_points_in_holds(&points, &truth, &[0, 1, 2, 3]);
    let intake = |i: usize| points[i].intake_pressure_bar.unwrap().mean;
    assert!((intake(1) - 2.0).abs() < 0.02 && (intake(2) - 1.5).abs() < 0.02);
    for t in &out.truth {
        assert_eq!(t.fmep_piston_bar, 0.0);
        assert_eq!(t.imep_net_bar, 0.0);
    }
    for p in &points {
        assert_eq!(p.stage.as_deref(), Some("no_pistons"));
        // No compression: IMEP about 0, the friction is all at the flange.
        assert!(
            p.imep_net_bar.unwrap().mean.abs() < 0.01,
            "{:?}",
            p.imep_net_bar
        );
        let f = p.fmep_bar.unwrap();
        let u = p.fmep_uncertainty_bar.unwrap();
        let want = truth_mean(p, &truth, |t| t.fmep_valvetrain_bar + t.fmep_bearing_bar);
        assert!(
            (f.mean - want).abs() <= u,
            "point {}: FMEP {:.4} ± {u:.4} bar, valve train + bearings {want:.4}",
            p.point,
            f.mean
        );
    }
    // The bearing table: one row per hold, the stated uncertainty covers the truth.
    let mut table = BearingTable::new();
    for t in &out.truth {
        table.push(t);
    }
    let csv = table.csv();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some(BEARING_CSV_HEADER));
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    assert_eq!(rows.len(), HOLDS);
    for r in &rows {
        assert_eq!(r[0], "no_pistons");
        let (sim, u, truth): (f64, f64, f64) = (
            r[7].parse().unwrap(),
            r[8].parse().unwrap(),
            r[9].parse().unwrap(),
        );
        assert!((sim - truth).abs() <= u && sim > 0.1, "{r:?}");
    }
}

#[test]
fn turbo_bench_recovers_friction_power_over_speed() {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/turbo.toml")).unwrap();
    assert!(frictiond::config::turbo::is_turbo_config(&text));
    let c = frictiond::config::turbo::TurboConfig::from_toml_str(&text, "turbo.toml").unwrap();
    let samples = c.turbo_sim.samples();
    let a = turbo::analyze(&samples, &c.turbo);
    let holds = c.turbo_sim.holds();
    assert_eq!(a.points.len(), holds.len(), "{:#?}", a.points);
    let mut within_ci = 0;
    for (p, h) in a.points.iter().zip(&holds) {
        // Each point lies inside its hold.
        assert!(
            p.t_start_ns >= h.t_start_ns && p.t_end_ns <= h.t_end_ns,
            "{p:?} {h:?}"
        );
        assert!(p.windows >= 10, "{p:?}");
        let pf = p.friction_power_w;
        let err = (pf.mean - h.friction_power_w).abs();
        // The window means scatter like independent samples: the truth lies within the 95 %
        // interval at most points and within twice it at all.
        assert!(err <= 2.0 * pf.ci95, "{p:?} vs {h:?}");
        if err <= pf.ci95 {
            within_ci += 1;
        }
        assert!((p.drag_torque_nmm.mean - h.drag_torque_nmm).abs() <= 2.0 * p.drag_torque_nmm.ci95);
        assert!((p.speed_rpm.mean - h.rotor_speed_rpm).abs() <= 2.0 * p.speed_rpm.ci95.max(1.0));
        assert!((p.oil_temperature_c.mean - h.oil_temperature_c).abs() < 0.05);
    }
    assert!(
        within_ci * 4 >= holds.len() * 3,
        "{within_ci} of {}",
        holds.len()
    );
    // Friction power rises with speed and falls with oil temperature.
    let cold_300 = &a.points[5];
    let hot_300 = &a.points[11];
    assert!(cold_300.friction_power_w.mean > hot_300.friction_power_w.mean);
    assert!(a.points[4].friction_power_w.mean < cold_300.friction_power_w.mean);
    assert!(hot_300.drag_torque_nmm.mean < 100.0 && hot_300.friction_power_w.mean > 1000.0);
    let table = turbo::table_csv(&a.points);
    assert_eq!(table.lines().count(), holds.len() + 1);
}
