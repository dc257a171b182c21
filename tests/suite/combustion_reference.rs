//! The combustion stage on the fired reference (`reference/fired.rs`): the motored reference
//! engine with a cosine fuel burn of known MFB50, over speed, load and phasing. The library
//! was never tuned on it.
//!
//! The reference knows three releases of each cycle: the fuel's burn; the fuel's heat less the
//! heat lost to the walls; and the *single-zone apparent* release, what the first law makes of
//! its exact pressure with the gas's own c_p(T, composition) (its charge turns into the lean
//! products of its fuel as it burns) and its exact pressure derivative. The last is what a
//! net apparent method would give if it knew the gas perfectly; it differs from the fuel burn
//! by what the method leaves in by definition: the wall heat (MFB50 early, by up to 1.5 deg for
//! 55 deg burns that start well before TDC), and the gas the crevices store while the pressure
//! rises and give back as it falls, and blow-by (MFB50 late, most at part load, where they
//! weigh most against the heat released). Over the cases that bias of the method lies between
//! [`METHOD_BIAS_DEG`]`[0]` and `[1]`: the test states it case by case.
//!
//! The stage is held to the single-zone apparent release: its MFB50 within
//! [`SINGLE_ZONE_DEG`] in every case. What is left is its own: air's c_p(T) for the charge's,
//! the temperature of the mass trapped at IVC (the crevices hold part of it near TDC) and the
//! 0.5 deg grid. Against the fuel burn itself it lies within [`MFB50_TOLERANCE_DEG`]. Issue 27
//! asks for 0.5 deg against the fuel burn; no net apparent method reaches that here, since the
//! exact one does not. (With Brunt's gamma(T) of stoichiometric burnt gas the stage lay up to
//! 2.7 deg from the single-zone release, and 2.1 deg from the fuel burn.)

use crate::reference::fired::FuelBurn;
use crate::reference::motored::{Cycle, Engine};

use frictiond::core::combustion::{self, Burn, CombustionSpec, HeatRelease};
use frictiond::core::kinematics::Geometry;
use frictiond::core::trace::VolumeTable;

/// The stage's MFB50 within this of the reference's single-zone apparent release (deg).
const SINGLE_ZONE_DEG: f64 = 0.6;

/// The single-zone apparent release's MFB50 less the fuel burn's lies in this range (deg):
/// the net method's own bias on the reference.
const METHOD_BIAS_DEG: [f64; 2] = [-1.0, 1.6];

/// The stage's MFB50 within this of the fuel burn's (deg).
const MFB50_TOLERANCE_DEG: f64 = 2.0;

/// The recorded grid: one sample per edge of a 720 ppr encoder.
const STEP_DEG: f64 = 0.5;

struct Case {
    rpm: f64,
    energy_j: f64,
    mfb50_deg: f64,
    duration_deg: f64,
}

fn cases() -> Vec<Case> {
    let mut out = Vec::new();
    for rpm in [1200.0, 1800.0, 3000.0] {
        for energy_j in [250.0, 600.0, 1000.0] {
            for mfb50_deg in [-2.0, 6.0, 14.0] {
                for duration_deg in [30.0, 55.0] {
                    out.push(Case {
                        rpm,
                        energy_j,
                        mfb50_deg,
                        duration_deg,
                    });
                }
            }
        }
    }
    out
}

fn engine(case: &Case) -> Engine {
    let mut e = Engine::yanmar(17.0, case.rpm, 1.0, 1.0);
    e.fuel = Some(FuelBurn::centred(
        case.energy_j,
        case.mfb50_deg,
        case.duration_deg,
    ));
    e
}

fn geometry() -> Geometry {
    Geometry::new(86.0, 75.0, 118.0, 0.0, 17.0).expect("a valid engine")
}

/// The stage's burn of one recorded cycle (true TDC, no noise): the spec's defaults with the
/// reference's charge temperature at valve closing.
fn burn_of(e: &Engine) -> Burn {
    let cycle = Cycle::integrate(e, e.p_intake_bar, e.t_ivc_k);
    let p = cycle.record(0.0, STEP_DEG, 0.0, || 0.0);
    let vol = VolumeTable::new(&geometry(), -360.0, STEP_DEG, p.len());
    let spec = CombustionSpec {
        ivc_temperature_c: e.t_ivc_k - 273.15,
        ..CombustionSpec::default()
    };
    combustion::analyze(&p, &vol.view(), None, &spec, &mut HeatRelease::default())
        .expect("a window")
}

#[test]
fn the_apparent_mfb50_lies_close_to_the_single_zone_release_and_the_fuel_burn() {
    let (mut worst_stage, mut worst_fuel): (f64, f64) = (0.0, 0.0);
    let mut bias = [f64::INFINITY, f64::NEG_INFINITY];
    for case in cases() {
        let e = engine(&case);
        let fuel = e.fuel.unwrap();
        let b = burn_of(&e);
        assert!(!b.misfire, "a fired case taken for a misfire: {b:?}");
        let cycle = Cycle::integrate(&e, e.p_intake_bar, e.t_ivc_k);
        // The reference's releases over the stage's window.
        let spec = CombustionSpec::default();
        let window = [spec.start_deg, spec.end_deg];
        let single_zone = cycle.apparent_mfb_deg(window, &[0.5])[0];
        let less_wall = cycle.fuel_less_wall_mfb_deg(window, &[0.5])[0];
        let mfb = |i: usize| b.mfb_deg[i].expect("burn angles");
        let f50 = fuel.mfb_deg(0.5);
        let (d_stage, d_fuel, d_method) = (mfb(2) - single_zone, mfb(2) - f50, single_zone - f50);
        println!(
            "fired reference {:>4} rpm {:>5} J MFB50 {:>+5.1} deg over {:>2} deg: stage MFB10 {:+.2} MFB50 {:+.2} MFB90 {:+.2} deg (fuel {:+.2} {:+.2} {:+.2}), heat released {:.1} % of the fuel's; MFB50 against the single-zone release {d_stage:+.3} deg, against the fuel {d_fuel:+.3}; the method's bias {d_method:+.3} deg (of it the wall heat {:+.3})",
            case.rpm,
            case.energy_j,
            case.mfb50_deg,
            case.duration_deg,
            mfb(1),
            mfb(2),
            mfb(3),
            fuel.mfb_deg(0.1),
            f50,
            fuel.mfb_deg(0.9),
            100.0 * b.heat_release_j / case.energy_j,
            less_wall - f50,
        );
        worst_stage = worst_stage.max(d_stage.abs());
        worst_fuel = worst_fuel.max(d_fuel.abs());
        bias = [bias[0].min(d_method), bias[1].max(d_method)];
        let name = format!(
            "{} rpm, {} J, MFB50 {} deg over {} deg",
            case.rpm, case.energy_j, case.mfb50_deg, case.duration_deg
        );
        assert!(
            d_stage.abs() <= SINGLE_ZONE_DEG,
            "{name}: MFB50 {:.3} deg, the single-zone release's {single_zone:.3}",
            mfb(2)
        );
        assert!(
            d_fuel.abs() <= MFB50_TOLERANCE_DEG,
            "{name}: MFB50 {:.3} deg, the fuel's {f50:.3}",
            mfb(2)
        );
        assert!(
            (METHOD_BIAS_DEG[0]..=METHOD_BIAS_DEG[1]).contains(&d_method),
            "{name}: the single-zone release's MFB50 {d_method:+.3} deg from the fuel's"
        );
    }
    println!(
        "fired reference: the stage's MFB50 within {worst_stage:.3} deg of the single-zone release (tolerance {SINGLE_ZONE_DEG}) and {worst_fuel:.3} deg of the fuel burn (tolerance {MFB50_TOLERANCE_DEG}); the method's bias {:+.3} to {:+.3} deg",
        bias[0], bias[1]
    );
}

#[test]
fn a_motored_cycle_of_the_reference_is_a_misfire() {
    for rpm in [1200.0, 3000.0] {
        let e = Engine::yanmar(17.0, rpm, 1.0, 1.0);
        let b = burn_of(&e);
        println!(
            "motored reference {rpm} rpm: pressure ratio at most {:.4}, apparent heat released {:.1} J",
            b.pressure_ratio_max, b.heat_release_j
        );
        assert!(b.misfire, "{rpm} rpm motored: {b:?}");
        assert_eq!(b.mfb_deg, [None; 4]);
        assert_eq!(b.soc_deg, None);
    }
}

#[test]
fn a_weak_late_burn_is_still_found() {
    // 60 J, a tenth of the part load, burning late: the pressure ratio still shows it.
    let mut e = Engine::yanmar(17.0, 1800.0, 1.0, 1.0);
    e.fuel = Some(FuelBurn::centred(60.0, 20.0, 40.0));
    let b = burn_of(&e);
    println!(
        "weak late burn: pressure ratio {:.3} (the first at the misfire threshold or above), heat released {:.1} J, MFB50 {:?} deg",
        b.pressure_ratio_max, b.heat_release_j, b.mfb_deg[2]
    );
    assert!(!b.misfire, "{b:?}");
}

/// The shared fired Yanmar trace (`../shared/data/`), frictiond's `analyze` against the numpy
/// evaluation of `tests/reference/heat_release.py`, cycle by cycle.
mod yanmar {
    use std::path::Path;

    use serde_json::Value;

    use crate::common::{frictiond, python3};

    const DATA: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/yanmar-l100v-fired-1800rpm-18nm.txt"
    );

    /// The same method in two codes: heat released within this fraction, burn angles within
    /// this many degrees. They differ in dV/dtheta only: numpy's is a central difference,
    /// frictiond's the exact derivative of the slider-crank.
    const SAME_METHOD_HEAT: f64 = 1e-4;
    const SAME_METHOD_DEG: f64 = 0.01;

    /// Another method: Rassweiler and Withrow's pressure-rise method with a fixed polytropic
    /// exponent (1.32) against the first law with gamma(T), frictiond's default. Early in the
    /// burn the two agree (MFB10 within RW_MFB10_DEG on average and RW_MFB10_MAX_DEG in every
    /// cycle), and MFB50 within RW_MFB50_DEG on average and RW_MFB50_MAX_DEG in any cycle:
    /// the first law's gamma(T) of air falls as the charge heats (1.376 at 600 K, 1.309 at
    /// 1500 K), where the fixed exponent weighs every part of the burn alike. (With
    /// Brunt's gamma(T), 1.27 in the hot charge, these bounds were 3 deg on average and 4 in
    /// any cycle.) MFB90 is left out: on this unfiltered trace the end of the burn is a flat,
    /// noisy tail where either method's maximum wanders by tens of degrees.
    const RW_MFB10_DEG: f64 = 0.5;
    const RW_MFB10_MAX_DEG: f64 = 1.0;
    const RW_MFB50_DEG: f64 = 0.6;
    const RW_MFB50_MAX_DEG: f64 = 2.5;

    fn ours(sets: &[&str]) -> Vec<Value> {
        let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/yanmar-l100v.toml");
        let mut args = vec![
            "analyze",
            "-c",
            config.to_str().unwrap(),
            "--csv",
            DATA,
            "--set",
            "engine.fired=true",
            // The authors' estimate of the charge temperature at IVC, 307.5 K.
            "--set",
            "combustion.ivc_temperature_c=34.35",
        ];
        for s in sets {
            args.extend(["--set", s]);
        }
        let o = frictiond(&args);
        assert!(
            o.status.success(),
            "analyze: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8(o.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    fn theirs() -> Vec<Value> {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/heat_release.py");
        let args = [
            script.to_str().unwrap(),
            DATA,
            "--bore-mm",
            "86",
            "--stroke-mm",
            "75",
            "--conrod-mm",
            "118",
            "--cr",
            "21.2",
        ];
        let args: Vec<&std::ffi::OsStr> = args.iter().map(std::ffi::OsStr::new).collect();
        String::from_utf8(python3(&args, "numpy"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    fn num(v: &Value, key: &str) -> f64 {
        v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("no number {key} in {v}"))
    }

    #[test]
    fn heat_release_and_burn_angles_equal_an_evaluation_in_numpy() {
        let ours = ours(&["combustion.gamma=1.35"]);
        let theirs = theirs();
        assert_eq!(ours.len(), theirs.len(), "cycles");
        let mut worst = (0.0f64, 0.0f64);
        for (a, b) in ours.iter().zip(&theirs) {
            let c = &a["cylinders"][0];
            let q = num(c, "heat_release_j");
            let want = num(b, "heat_release_j");
            let dq = (q - want) / want;
            worst.0 = worst.0.max(dq.abs());
            assert!(
                dq.abs() <= SAME_METHOD_HEAT,
                "cycle {}: {q} J, numpy {want} J",
                a["cycle"]
            );
            for key in ["mfb10_deg", "mfb50_deg", "mfb90_deg"] {
                let d = num(c, key) - num(&b["first_law"], key);
                worst.1 = worst.1.max(d.abs());
                assert!(
                    d.abs() <= SAME_METHOD_DEG,
                    "cycle {}: {key} {d:+.3} deg from numpy's",
                    a["cycle"]
                );
            }
        }
        println!(
            "Yanmar L100V fired, {} cycles, gamma 1.35: heat released within {:.3} % of numpy's, MFB10/50/90 within {:.3} deg",
            ours.len(),
            worst.0 * 100.0,
            worst.1
        );
    }

    #[test]
    fn burn_angles_agree_with_the_rassweiler_withrow_method() {
        let ours = ours(&[]);
        let theirs = theirs();
        let mut d10 = Vec::new();
        let mut d50 = Vec::new();
        for (a, b) in ours.iter().zip(&theirs) {
            let c = &a["cylinders"][0];
            let rw = &b["rassweiler_withrow"];
            d10.push(num(c, "mfb10_deg") - num(rw, "mfb10_deg"));
            d50.push(num(c, "mfb50_deg") - num(rw, "mfb50_deg"));
        }
        let stats = |d: &[f64]| {
            let mean = d.iter().sum::<f64>() / d.len() as f64;
            let max = d.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            (mean, max)
        };
        let ((m10, x10), (m50, x50)) = (stats(&d10), stats(&d50));
        println!(
            "Yanmar L100V fired, {} cycles, gamma(T) against Rassweiler-Withrow (n = 1.32): MFB10 {m10:+.3} deg on average, at most {x10:.3} deg apart; MFB50 {m50:+.3} deg, at most {x50:.3} deg",
            ours.len()
        );
        assert!(
            m10.abs() <= RW_MFB10_DEG && x10 <= RW_MFB10_MAX_DEG,
            "MFB10: mean {m10}, max {x10}"
        );
        assert!(
            m50.abs() <= RW_MFB50_DEG && x50 <= RW_MFB50_MAX_DEG,
            "MFB50: mean {m50}, max {x50}"
        );
    }
}

/// A generated run of the fired reference with known misfired and partly burnt cycles.
mod misfires {
    use std::fmt::Write;
    use std::path::Path;

    use serde_json::Value;

    use crate::common::frictiond;
    use crate::reference::fired::FuelBurn;
    use crate::reference::motored::{Cycle, Engine, Rng};

    const CYCLES: usize = 40;
    const MISFIRES: [usize; 3] = [7, 19, 30];
    const PARTIAL: usize = 12;

    /// The wide file of the run: -180 to 539.8 deg in 0.2 deg steps, as the Yanmar config
    /// reads it, one column per cycle of `columns`.
    fn wide_file(dir: &Path, name: &str, columns: &[usize]) -> String {
        let mut rng = Rng::new(27);
        let cycles: Vec<Cycle> = (0..CYCLES)
            .map(|k| {
                let mut e = Engine::yanmar(21.2, 1800.0, 1.0, 1.0);
                let energy = if k == PARTIAL { 250.0 } else { 800.0 };
                let mfb50 = 8.0 + 1.5 * rng.normal();
                e.fuel = (!MISFIRES.contains(&k)).then(|| FuelBurn::centred(energy, mfb50, 45.0));
                Cycle::integrate(&e, e.p_intake_bar, e.t_ivc_k)
            })
            .collect();
        let mut text = String::new();
        for j in 0..3600 {
            let th = -180.0 + j as f64 * 0.2;
            write!(text, "{th:.6}").unwrap();
            for &k in columns {
                write!(text, "\t{:.6}", cycles[k].pressure_bar(th)).unwrap();
            }
            text.push('\n');
        }
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path.to_str().unwrap().to_string()
    }

    fn analyze(file: &str) -> Vec<Value> {
        let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/yanmar-l100v.toml");
        let o = frictiond(&[
            "analyze",
            "-c",
            config.to_str().unwrap(),
            "--csv",
            file,
            "--set",
            "engine.fired=true",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    fn flags(r: &Value) -> Vec<String> {
        r["flags"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f.as_str().unwrap().to_string())
            .collect()
    }

    #[test]
    fn every_misfire_is_flagged_and_kept_out_of_the_friction_statistics() {
        let dir = tempfile::tempdir().unwrap();
        let all: Vec<usize> = (0..CYCLES).collect();
        let burnt: Vec<usize> = all
            .iter()
            .copied()
            .filter(|k| !MISFIRES.contains(k) && *k != PARTIAL)
            .collect();
        let with = analyze(&wide_file(dir.path(), "all.txt", &all));
        let without = analyze(&wide_file(dir.path(), "burnt.txt", &burnt));
        assert_eq!(with.len(), CYCLES);
        for (k, r) in with.iter().enumerate() {
            let f = flags(r);
            let want: &[&str] = if MISFIRES.contains(&k) {
                &["misfire"]
            } else if k == PARTIAL {
                &["partial_burn"]
            } else {
                &[]
            };
            assert_eq!(f, want, "cycle {k}: {r}");
            assert_eq!(r["valid"], want.is_empty(), "cycle {k}");
            let c = &r["cylinders"][0];
            if MISFIRES.contains(&k) {
                assert!(
                    c["mfb50_deg"].is_null(),
                    "a misfire has no burn angles: {c}"
                );
            } else {
                assert!(c["mfb50_deg"].is_number(), "cycle {k}: {c}");
            }
        }
        let (a, b) = (
            &with[CYCLES - 1]["stats"],
            &without[burnt.len() - 1]["stats"],
        );
        println!(
            "misfires: {} of {CYCLES} cycles flagged misfire, 1 partial_burn; FMEP statistics with them {} cycles, mean {} bar; without them {} cycles, mean {} bar; COV of IMEPn {} % with them, {} % without",
            MISFIRES.len(),
            a["cycles"],
            a["fmep_mean_bar"],
            b["cycles"],
            b["fmep_mean_bar"],
            with[CYCLES - 1]["imep_net_cov_pct"],
            without[burnt.len() - 1]["imep_net_cov_pct"],
        );
        assert_eq!(
            a, b,
            "the FMEP statistics differ with the misfired cycles in the run"
        );
    }
}
