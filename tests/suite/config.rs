//! Config loading: every problem is reported with its key path, value and unit.

use std::path::Path;

use frictiond::config::{Config, LoadError};
use frictiond::core::spec::{Pegging, TdcMethod};

const DEMO: &str = include_str!("../../config/demo.toml");

fn load(text: &str, sets: &[&str]) -> Result<Config, LoadError> {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::from_toml_str(text, Path::new("rig.toml"), &sets)
}

#[test]
fn shipped_configs_are_valid() {
    let demo = load(DEMO, &[]).unwrap();
    assert_eq!(demo.core.engine.cylinders, 4);
    assert!((demo.core.engine.displacement_total_m3() - 1.998e-3).abs() < 1e-5);
    assert_eq!(
        demo.core.engine.tdc_phase_deg,
        vec![0.0, 540.0, 180.0, 360.0]
    );
    assert_eq!(demo.core.encoder.edges_per_rev, 720);
    assert!(matches!(demo.core.pegging, Pegging::Manifold { .. }));
    let yanmar = Config::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("config/yanmar-l100v.toml"),
        &[],
    )
    .unwrap();
    assert!((yanmar.core.engine.geometry.displacement_m3() - 435.6e-6).abs() < 1e-6);
}

#[test]
fn impossible_geometry_names_key_value_and_unit() {
    let text = DEMO.replace("conrod_mm = 145.0", "conrod_mm = 30.0");
    let err = load(&text, &[]).unwrap_err().to_string();
    assert!(
        err.contains("engine.conrod_mm = 30: must exceed the crank radius 43 mm"),
        "{err}"
    );
}

#[test]
fn crevice_volume_is_read_and_checked() {
    let demo = load(DEMO, &[]).unwrap();
    assert_eq!(demo.core.engine.geometry.crevice_m3(), 0.0);
    let c = load(DEMO, &["engine.crevice_volume_cm3=0.9"]).unwrap();
    assert!((c.core.engine.geometry.crevice_m3() - 0.9e-6).abs() < 1e-15);
    for bad in ["-1.0", "1000.0", "nan"] {
        let err = load(DEMO, &[&format!("engine.crevice_volume_cm3={bad}")])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("engine.crevice_volume_cm3 = ")
                && err.contains("smaller than the clearance volume"),
            "{bad}: {err}"
        );
    }
}

#[test]
fn every_problem_is_reported_at_once() {
    let text = DEMO
        .replace("conrod_mm = 145.0", "conrod_mm = 30.0")
        .replace("compression_ratio = 16.5", "compression_ratio = 0.5")
        .replace("order = 4", "order = 11")
        .replace("firing_order = [1, 3, 4, 2]", "firing_order = [1, 3, 3, 2]");
    let LoadError::Invalid { problems, path } = load(&text, &[]).unwrap_err() else {
        panic!("expected an invalid config");
    };
    assert_eq!(path, Path::new("rig.toml"));
    let keys: Vec<&str> = problems.0.iter().map(|p| p.key.as_str()).collect();
    for k in [
        "engine.conrod_mm",
        "engine.compression_ratio",
        "filter.pressure.order",
        "engine.firing_order",
    ] {
        assert!(keys.contains(&k), "{k} missing from {keys:?}");
    }
}

#[test]
fn misspelt_key_names_file_line_and_key() {
    let text = DEMO.replace("bore_mm = 86.0", "bor_mm = 86.0");
    let err = load(&text, &[]).unwrap_err();
    let line = DEMO.lines().position(|l| l.starts_with("bore_mm")).unwrap() + 1;
    match &err {
        LoadError::Key { line: l, key, .. } => {
            assert_eq!(*l, line);
            assert!(key.contains("bor_mm"), "{key}");
        }
        other => panic!("unexpected {other}"),
    }
    let msg = err.to_string();
    assert!(msg.starts_with(&format!("rig.toml:{line}:")), "{msg}");
    assert!(msg.contains("unknown field `bor_mm`"), "{msg}");
}

#[test]
fn unknown_key_in_a_nested_table() {
    let text = DEMO.replace("cutoff_hz = 4000.0", "cutof_hz = 4000.0");
    let msg = load(&text, &[]).unwrap_err().to_string();
    assert!(msg.contains("filter.pressure"), "{msg}");
    assert!(msg.contains("cutof_hz"), "{msg}");
}

#[test]
fn wrong_type_names_the_key() {
    let text = DEMO.replace("cylinders = 4", "cylinders = \"four\"");
    let msg = load(&text, &[]).unwrap_err().to_string();
    assert!(msg.contains("engine.cylinders"), "{msg}");
}

#[test]
fn syntax_error_names_line_and_column() {
    let text = DEMO.replace("bore_mm = 86.0", "bore_mm = = 86.0");
    match load(&text, &[]).unwrap_err() {
        LoadError::Syntax { line, column, .. } => {
            assert_eq!(
                line,
                DEMO.lines().position(|l| l.starts_with("bore_mm")).unwrap() + 1
            );
            assert!(column > 1);
        }
        other => panic!("unexpected {other}"),
    }
}

#[test]
fn set_overrides_a_key() {
    let c = load(DEMO, &["tdc.offset_deg=0.4", "tdc.method=loss_angle"]).unwrap();
    assert_eq!(c.core.tdc.offset_deg, vec![0.4; 4]);
    assert_eq!(c.core.tdc.method, TdcMethod::LossAngle);
    let c = load(DEMO, &["tdc.offset_deg=[0.1, 0.2, 0.3, 0.4]"]).unwrap();
    assert_eq!(c.core.tdc.offset_deg, vec![0.1, 0.2, 0.3, 0.4]);
    // A table that the file does not have is created.
    let c = load(DEMO, &["limits.speed_min_rpm=100"]).unwrap();
    assert_eq!(c.core.limits.speed_min_rpm, 100.0);
}

#[test]
fn set_of_an_unknown_key_is_an_error() {
    let err = load(DEMO, &["tdc.ofset_deg=0.4"]).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, LoadError::Override { .. }), "{msg}");
    assert!(msg.contains("--set tdc.ofset_deg=0.4"), "{msg}");
    assert!(load(DEMO, &["tdc.offset_deg"]).is_err());
    assert!(load(DEMO, &["=1"]).is_err());
}

#[test]
fn set_of_an_invalid_value_is_reported_like_the_file() {
    let msg = load(DEMO, &["engine.bore_mm=-86"]).unwrap_err().to_string();
    assert!(
        msg.contains("engine.bore_mm = -86: must be a positive number of mm"),
        "{msg}"
    );
}

#[test]
fn channel_problems_name_the_index() {
    let text = DEMO.replacen("unit = \"bar\"", "unit = \"psi\"", 1);
    let msg = load(&text, &[]).unwrap_err().to_string();
    assert!(msg.contains("channels[0].unit"), "{msg}");
    let text = DEMO.replace("torque_channel = \"torque\"", "torque_channel = \"torq\"");
    let msg = load(&text, &[]).unwrap_err().to_string();
    assert!(
        msg.contains("friction.torque_channel = \"torq\": no channel of that name"),
        "{msg}"
    );
}

/// The demo config with a sampled encoder and index pulse in place of its encoder edges.
fn sampled(extra: &str) -> String {
    format!(
        "{DEMO}\n[[channels]]\nname = \"ENC\"\nkind = \"encoder_signal\"\nunit = \"v\"\n\n[[channels]]\nname = \"TDC\"\nkind = \"index_signal\"\nunit = \"v\"\n{extra}"
    )
    .replace("phase = \"cam\"", "phase = \"pressure\"")
}

#[test]
fn a_sampled_encoder_compiles_into_the_signal_spec() {
    let c = load(&sampled(""), &["encoder.interpolate=2"]).unwrap();
    let s = c.signals.expect("a signal spec");
    assert_eq!(c.core.encoder.edges_per_rev, 1440);
    assert_eq!((s.edges_per_rev, s.interpolate), (1440, 2));
    assert_eq!(c.core.channels[s.encoder.channel as usize].name, "ENC");
    assert_eq!(s.index.unwrap().name, "TDC");
    assert!(load(DEMO, &[]).unwrap().signals.is_none());
}

#[test]
fn sampled_encoder_problems_name_their_keys() {
    let err = load(
        &sampled("threshold = 1.0\n"),
        &[
            "encoder.edge=\"both\"",
            "encoder.missing_teeth=400",
            "encoder.phase=\"cam\"",
            "encoder.interpolate=0",
            "encoder.hysteresis=-1",
            "csv.layout=\"times\"",
        ],
    )
    .unwrap_err()
    .to_string();
    for line in [
        "encoder.interpolate = 0: must be 1 to 64 slots per edge interval",
        "encoder.edges_per_pulse = 1: encoder.edge = \"both\" counts two edges per pulse: set 2",
        "encoder.hysteresis = -1: must be a finite, non-negative level difference in V",
        "encoder.missing_teeth = 400: a wheel of encoder.ppr = 720 positions keeps most of its teeth",
        "encoder.missing_teeth: the gap of the missing teeth is the index: drop the index_signal channel",
        "encoder.phase = \"cam\": the sampled encoder has no cam_signal channel",
        "csv.layout = \"times\": must be \"wide\", \"long\" or \"time\"",
    ] {
        assert!(err.contains(line), "{line:?} missing from:\n{err}");
    }
    // Signal keys without a sampled encoder, and a marker key on another kind.
    let text = DEMO.replacen(
        "unit = \"bar\"\nrange",
        "unit = \"bar\"\nthreshold = 1.0\nrange",
        1,
    );
    let err = load(&text, &["encoder.missing_teeth=2"])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(
            "encoder.missing_teeth: applies to a sampled encoder: add an encoder_signal channel"
        ),
        "{err}"
    );
    assert!(
        err.contains("\"p_cyl1\": threshold, hysteresis and edge belong to index_signal and cam_signal channels"),
        "{err}"
    );
}
