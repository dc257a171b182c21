//! DBC decoding: the shipped DBC, hand-computed frames in both byte orders, round trips,
//! and every kind of bad frame counted without a panic.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use frictiond::can_codec::dbc::{Dbc, DbcError, DecodeOutcome, SignalMap};
use frictiond::config::dbc_paths;
use frictiond::config::{Config, LoadError};
use frictiond::record::{can_flag, CanFrame, ScalarSample};
use proptest::prelude::*;

const DEMO: &str = include_str!("../../config/demo.toml");

/// The demo config with its own `[can]` table replaced by [`CAN`].
fn demo_with_can() -> String {
    let start = DEMO
        .find("\n[can]\n")
        .expect("the demo config has a [can] table");
    let end = start
        + DEMO[start + 1..]
            .find("\n[")
            .expect("a table follows [can]")
        + 1;
    format!("{}{}{CAN}", &DEMO[..start + 1], &DEMO[end..])
}

/// Channels for the signals the demo config has none for, and the mapping of every decoded
/// signal of the shipped DBC.
const CAN: &str = r#"
[[channels]]
name = "oil_gallery"
kind = "temperature"
unit = "c"

[[channels]]
name = "oil_sump"
kind = "temperature"
unit = "c"

[[channels]]
name = "bearing1"
kind = "temperature"
unit = "c"

[[channels]]
name = "bearing2"
kind = "temperature"
unit = "c"

[[channels]]
name = "dyno_speed"
kind = "speed"
unit = "rpm"

[[channels]]
name = "speed_demand"
kind = "speed"
unit = "rpm"

[[channels]]
name = "ambient"
kind = "temperature"
unit = "c"

[can]
dbc_files = ["frictiond.dbc"]
signals = [
    { message = "FLANGE_TORQUE", signal = "Torque", channel = "torque" },
    { message = "TEMPERATURES", signal = "OilSupply", channel = "oil_supply" },
    { message = "TEMPERATURES", signal = "CoolantOut", channel = "coolant_out" },
    { message = "ENGINE_SPEED", signal = "Speed", channel = "dyno_speed" },
    { message = "ENGINE_SPEED", signal = "SpeedDemand", channel = "speed_demand" },
    { message = "TEMP_MUX", signal = "OilGallery", channel = "oil_gallery" },
    { message = "TEMP_MUX", signal = "OilSump", channel = "oil_sump" },
    { message = "TEMP_MUX", signal = "MainBearing1", channel = "bearing1" },
    { message = "TEMP_MUX", signal = "MainBearing2", channel = "bearing2" },
    { message = "AMBIENT", signal = "AmbientTemperature", channel = "ambient" },
]
"#;

fn config_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/rig.toml")
}

fn load(text: &str) -> Result<Config, LoadError> {
    Config::from_toml_str(text, &config_path(), &[])
}

fn config() -> Config {
    load(&demo_with_can()).unwrap()
}

fn shipped() -> Dbc {
    let c = config();
    Dbc::load_all(&dbc_paths(&config_path(), &c.raw.can)).unwrap()
}

fn map() -> (Config, SignalMap) {
    let c = config();
    let m = c.signal_map(&shipped()).unwrap();
    (c, m)
}

/// A round-trip case: message, multiplexer switch value, signal, channel, LSB, values.
type Case = (
    &'static str,
    Option<f64>,
    &'static str,
    &'static str,
    f64,
    &'static [f64],
);

/// One map for the property tests, which run many cases.
fn shared() -> &'static (Config, SignalMap) {
    static MAP: OnceLock<(Config, SignalMap)> = OnceLock::new();
    MAP.get_or_init(map)
}

fn channel(c: &Config, name: &str) -> u16 {
    c.core
        .channels
        .iter()
        .position(|ch| ch.name == name)
        .unwrap() as u16
}

/// The decoder's outcomes, counted by kind; unknown identifiers also by value.
#[derive(Default)]
struct Tally {
    frames: u64,
    decoded: u64,
    samples: u64,
    out_of_range: u64,
    unknown_id: u64,
    wrong_length: u64,
    mux_without_signals: u64,
    error_frames: u64,
    rtr: u64,
    unknown_ids: std::collections::BTreeSet<(u32, bool)>,
}

impl Tally {
    /// Counts one outcome; true the first time an unknown identifier is seen.
    fn count(&mut self, outcome: &DecodeOutcome) -> bool {
        self.frames += 1;
        match *outcome {
            DecodeOutcome::Decoded {
                samples,
                out_of_range,
            } => {
                self.decoded += 1;
                self.samples += samples as u64;
                self.out_of_range += u64::from(out_of_range);
            }
            DecodeOutcome::UnknownId { id, extended } => {
                self.unknown_id += 1;
                return self.unknown_ids.insert((id, extended));
            }
            DecodeOutcome::WrongLength { .. } => self.wrong_length += 1,
            DecodeOutcome::MuxWithoutSignals { .. } => self.mux_without_signals += 1,
            DecodeOutcome::ErrorFrame => self.error_frames += 1,
            DecodeOutcome::Rtr => self.rtr += 1,
        }
        false
    }
}

fn frame(id: u32, flags: u8, data: &[u8]) -> CanFrame {
    CanFrame {
        interface: "vcan0".into(),
        id,
        flags,
        data: data.to_vec(),
        t_ns: 42,
        hw_t_ns: None,
    }
}

fn decode(m: &SignalMap, f: &CanFrame) -> (DecodeOutcome, Vec<ScalarSample>) {
    let mut out = Vec::new();
    let o = m.decode(f, &mut out);
    (o, out)
}

fn value_of(c: &Config, samples: &[ScalarSample], name: &str) -> f64 {
    let k = channel(c, name);
    samples.iter().find(|s| s.channel == k).unwrap().value
}

#[test]
fn the_shipped_dbc_loads_with_every_message() {
    let dbc = shipped();
    let names: Vec<&str> = dbc.message_names().collect();
    for n in [
        "FLANGE_TORQUE",
        "TEMPERATURES",
        "ENGINE_SPEED",
        "TEMP_MUX",
        "AMBIENT",
        "RESULTS_MEP",
        "RESULTS_STATE",
        "RESULTS_FMEP_STATS",
        "RESULTS_TORQUE_STATS",
        "RESULTS_MEP_STATS",
    ] {
        assert!(names.contains(&n), "{n} missing from {names:?}");
    }
    // The file's text is kept for the recording's attachments.
    let sources = dbc.sources();
    assert_eq!(sources.len(), 1);
    assert!(sources[0].0.ends_with("config/frictiond.dbc"));
    assert!(sources[0].1.starts_with("VERSION \"frictiond 1\""));
    let results = dbc.signal_names("RESULTS_MEP").unwrap();
    assert_eq!(results, ["FMEP", "IMEPn", "BMEP", "CycleCounter"]);
    let (_, m) = map();
    assert_eq!(m.mapped_signals(), 10);
}

#[test]
fn intel_frames_decode_to_hand_computed_values() {
    let (c, m) = map();
    // -1234.567 N m is raw -1234567 = 0xFFED2979 in 32 bits, least significant byte first.
    let (o, s) = decode(&m, &frame(0x100, 0, &[0x79, 0x29, 0xED, 0xFF, 7, 0, 0, 0]));
    assert_eq!(
        o,
        DecodeOutcome::Decoded {
            samples: 1,
            out_of_range: false
        }
    );
    assert!((value_of(&c, &s, "torque") + 1234.567).abs() < 1e-9);
    assert_eq!(s[0].t_ns, 42);
    // Raw 0x2710 = 10000 is 10000 * 0.01 - 40 = 60 C; raw 0x3A98 = 15000 is 110 C.
    let (_, s) = decode(&m, &frame(0x200, 0, &[0x10, 0x27, 0x98, 0x3A]));
    assert!((value_of(&c, &s, "oil_supply") - 60.0).abs() < 1e-9);
    assert!((value_of(&c, &s, "coolant_out") - 110.0).abs() < 1e-9);
}

#[test]
fn motorola_frames_decode_to_hand_computed_values() {
    let (c, m) = map();
    // Speed is 7|16@0+: start bit 7 is the most significant bit of byte 0, so the signal is
    // bytes 0 and 1, most significant first. 0x1F40 = 8000 is 8000 * 0.25 = 2000 rpm.
    // SpeedDemand is 23|16@0-: bytes 2 and 3; 0xFC18 = -1000 is -250 rpm.
    let (_, s) = decode(&m, &frame(0x280, 0, &[0x1F, 0x40, 0xFC, 0x18]));
    assert!((value_of(&c, &s, "dyno_speed") - 2000.0).abs() < 1e-9);
    assert!((value_of(&c, &s, "speed_demand") + 250.0).abs() < 1e-9);
}

#[test]
fn only_the_signals_of_the_current_multiplexer_value_are_decoded() {
    let (c, m) = map();
    // Group 1: MainBearing1 is 15|16@0-, bytes 1 and 2; 0xFF38 = -200 is -20 C. MainBearing2
    // is 31|16@0-, bytes 3 and 4; 0x05DC = 1500 is 150 C.
    let (o, s) = decode(&m, &frame(0x300, 0, &[1, 0xFF, 0x38, 0x05, 0xDC, 0, 0, 0]));
    assert_eq!(
        o,
        DecodeOutcome::Decoded {
            samples: 2,
            out_of_range: false
        }
    );
    assert!((value_of(&c, &s, "bearing1") + 20.0).abs() < 1e-9);
    assert!((value_of(&c, &s, "bearing2") - 150.0).abs() < 1e-9);
    // Group 0: OilGallery 8|16@1+ and OilSump 24|16@1+, Intel; 0x2710 is 60 C.
    let (_, s) = decode(&m, &frame(0x300, 0, &[0, 0x10, 0x27, 0x10, 0x27, 0, 0, 0]));
    assert_eq!(s.len(), 2);
    assert!((value_of(&c, &s, "oil_gallery") - 60.0).abs() < 1e-9);
    assert!((value_of(&c, &s, "oil_sump") - 60.0).abs() < 1e-9);
    // Group 2 is reserved: no signals.
    let (o, s) = decode(&m, &frame(0x300, 0, &[2, 0, 0, 0, 0, 0, 0, 0]));
    assert_eq!(o, DecodeOutcome::MuxWithoutSignals { value: 2 });
    assert!(s.is_empty());
}

#[test]
fn extended_identifiers_are_told_from_standard_ones() {
    let (c, m) = map();
    // AmbientTemperature is 16|12@1-: -5.5 C is raw -55 = 0xFC9 in 12 bits, so byte 2 is
    // 0xC9 and the low nibble of byte 3 is 0xF.
    let f = frame(
        0x18FF_5010,
        can_flag::EXTENDED,
        &[0, 0, 0xC9, 0x0F, 0, 0, 0, 0],
    );
    let (_, s) = decode(&m, &f);
    assert!((value_of(&c, &s, "ambient") + 5.5).abs() < 1e-9);
    // The same number as a standard identifier, which is too wide for 11 bits and is not
    // masked, and 0x100 as an extended identifier are unknown.
    let (o, _) = decode(&m, &frame(0x18FF_5010, 0, &f.data));
    assert_eq!(
        o,
        DecodeOutcome::UnknownId {
            id: 0x18FF_5010,
            extended: false
        }
    );
    let (o, _) = decode(&m, &frame(0x100, can_flag::EXTENDED, &[0; 8]));
    assert_eq!(
        o,
        DecodeOutcome::UnknownId {
            id: 0x100,
            extended: true
        }
    );
    let e = m
        .encode("AMBIENT", &[("AmbientTemperature", -5.5)])
        .unwrap();
    assert_eq!(e.id, 0x18FF_5010);
    assert_eq!(e.flags, can_flag::EXTENDED);
    assert_eq!(e.data, f.data);
}

#[test]
fn encode_then_decode_is_within_one_lsb_for_every_signal_type() {
    let (c, m) = map();
    // (message, switch, signal, channel, LSB, values): Intel signed, Intel with an offset,
    // Motorola unsigned and signed, multiplexed Intel and Motorola, a 12-bit extended one.
    let cases: &[Case] = &[
        (
            "FLANGE_TORQUE",
            None,
            "Torque",
            "torque",
            0.001,
            &[-4999.9995, -0.0004, 0.0, 123.4567, 5000.0],
        ),
        (
            "TEMPERATURES",
            None,
            "OilSupply",
            "oil_supply",
            0.01,
            &[-40.0, -12.345, 0.0, 99.999, 200.0],
        ),
        (
            "TEMPERATURES",
            None,
            "CoolantOut",
            "coolant_out",
            0.01,
            &[-39.995, 85.123],
        ),
        (
            "ENGINE_SPEED",
            None,
            "Speed",
            "dyno_speed",
            0.25,
            &[0.0, 800.1, 4321.9, 10000.0],
        ),
        (
            "ENGINE_SPEED",
            None,
            "SpeedDemand",
            "speed_demand",
            0.25,
            &[-8000.0, -0.1, 7999.9],
        ),
        (
            "TEMP_MUX",
            Some(0.0),
            "OilGallery",
            "oil_gallery",
            0.01,
            &[-40.0, 120.456],
        ),
        (
            "TEMP_MUX",
            Some(0.0),
            "OilSump",
            "oil_sump",
            0.01,
            &[20.0, 199.99],
        ),
        (
            "TEMP_MUX",
            Some(1.0),
            "MainBearing1",
            "bearing1",
            0.1,
            &[-50.0, -0.05, 399.9],
        ),
        (
            "TEMP_MUX",
            Some(1.0),
            "MainBearing2",
            "bearing2",
            0.1,
            &[-12.34, 400.0],
        ),
        (
            "AMBIENT",
            None,
            "AmbientTemperature",
            "ambient",
            0.1,
            &[-40.0, -0.04, 59.99],
        ),
    ];
    for &(msg, switch, sig, ch, lsb, values) in cases {
        for &v in values {
            let mut vals = vec![(sig, v)];
            if let Some(g) = switch {
                vals.push(("SensorGroup", g));
            }
            let f = m.encode(msg, &vals).unwrap();
            let (o, s) = decode(&m, &f);
            assert!(
                matches!(
                    o,
                    DecodeOutcome::Decoded {
                        out_of_range: false,
                        ..
                    }
                ),
                "{msg}.{sig} = {v}: {o:?}"
            );
            let got = value_of(&c, &s, ch);
            assert!(
                (got - v).abs() <= lsb,
                "{msg}.{sig}: {v} came back as {got}"
            );
        }
    }
}

#[test]
fn the_results_messages_encode() {
    let (_, m) = map();
    // FMEP is 0|16@1- at 0.001 bar: -1.5 bar is raw -1500 = 0xFA24.
    let f = m
        .encode("RESULTS_MEP", &[("FMEP", -1.5), ("CycleCounter", 7.0)])
        .unwrap();
    assert_eq!(f.id, 0x500);
    assert_eq!(f.data, [0x24, 0xFA, 0, 0, 0, 0, 7, 0]);
    let f = m.encode("RESULTS_STATE", &[("Valid", 1.0)]).unwrap();
    assert_eq!(f.data[6], 1);
}

#[test]
fn encode_errors_name_the_message_and_signal() {
    let (_, m) = map();
    let e = m.encode("NOPE", &[]).unwrap_err().to_string();
    assert!(e.contains("NOPE"), "{e}");
    let e = m
        .encode("FLANGE_TORQUE", &[("Nope", 1.0)])
        .unwrap_err()
        .to_string();
    assert!(e.contains("Nope"), "{e}");
    let e = m.encode("TEMP_MUX", &[("MainBearing1", 1.0)]).unwrap_err();
    assert!(e.to_string().contains("multiplexer value 1"), "{e}");
    let e = m
        .encode("TEMP_MUX", &[("MainBearing1", 1.0), ("SensorGroup", 0.0)])
        .unwrap_err();
    assert!(e.to_string().contains("multiplexer value 1"), "{e}");
    assert!(m.encode("FLANGE_TORQUE", &[("Torque", f64::NAN)]).is_err());
}

#[test]
fn bad_frames_are_counted_and_never_panic() {
    let (c, m) = map();
    let mut n = Tally::default();
    let mut out = Vec::new();
    // A short frame: Torque needs bytes 0 to 3.
    let o = m.decode(&frame(0x100, 0, &[1, 2]), &mut out);
    assert_eq!(o, DecodeOutcome::WrongLength { need: 4, got: 2 });
    n.count(&o);
    // An unknown id is reported the first time only.
    let o = m.decode(&frame(0x7FF, 0, &[0; 8]), &mut out);
    assert!(n.count(&o));
    assert!(!n.count(&m.decode(&frame(0x7FF, 0, &[0; 8]), &mut out)));
    // A multiplexer value without signals.
    n.count(&m.decode(&frame(0x300, 0, &[3, 0, 0, 0, 0, 0, 0, 0]), &mut out));
    // Out of range: raw 0xFFFF is 655.35 - 40 = 615.35 C, beyond 200 C; decoded but flagged.
    let o = m.decode(&frame(0x200, 0, &[0xFF, 0xFF, 0x10, 0x27]), &mut out);
    assert_eq!(
        o,
        DecodeOutcome::Decoded {
            samples: 2,
            out_of_range: true
        }
    );
    n.count(&o);
    assert!((value_of(&c, &out, "oil_supply") - 615.35).abs() < 1e-9);
    // An error frame and a remote request.
    n.count(&m.decode(&frame(0x100, can_flag::ERROR, &[0; 8]), &mut out));
    n.count(&m.decode(&frame(0x100, can_flag::RTR, &[]), &mut out));
    // A frame of a message without mapped signals decodes to nothing.
    let o = m.decode(&frame(0x500, 0, &[]), &mut out);
    assert_eq!(
        o,
        DecodeOutcome::Decoded {
            samples: 0,
            out_of_range: false
        }
    );
    n.count(&o);
    assert_eq!(out.len(), 2);
    assert_eq!(n.frames, 8);
    assert_eq!(n.wrong_length, 1);
    assert_eq!(n.unknown_id, 2);
    assert_eq!(n.unknown_ids.len(), 1);
    assert_eq!(n.mux_without_signals, 1);
    assert_eq!(n.out_of_range, 1);
    assert_eq!(n.error_frames, 1);
    assert_eq!(n.rtr, 1);
    assert_eq!(n.decoded, 2);
    assert_eq!(n.samples, 2);
}

#[test]
fn a_mapping_to_a_missing_channel_names_its_key_path() {
    let text = demo_with_can().replace("channel = \"bearing2\"", "channel = \"bearing9\"");
    let err = load(&text).unwrap_err().to_string();
    assert!(
        err.contains("can.signals[8].channel = \"bearing9\": no channel of that name"),
        "{err}"
    );
}

#[test]
fn a_mapping_to_a_missing_message_or_signal_names_its_key_path() {
    let dbc = shipped();
    let c = load(&demo_with_can().replace(
        "\"ENGINE_SPEED\", signal = \"Speed\"",
        "\"ENGINE_SPD\", signal = \"Speed\"",
    ))
    .unwrap();
    let e = c.signal_map(&dbc).unwrap_err();
    assert!(matches!(e, DbcError::UnknownMessage { .. }), "{e}");
    assert!(
        e.to_string()
            .contains("can.signals[3].message = \"ENGINE_SPD\""),
        "{e}"
    );
    let c = load(&demo_with_can().replace("signal = \"OilSump\"", "signal = \"OilPan\"")).unwrap();
    let e = c.signal_map(&dbc).unwrap_err().to_string();
    assert!(
        e.contains("can.signals[6].signal = \"OilPan\": message TEMP_MUX"),
        "{e}"
    );
}

#[test]
fn an_unknown_can_key_is_rejected() {
    let text = demo_with_can().replace("dbc_files =", "dbc_file =");
    let err = load(&text).unwrap_err().to_string();
    assert!(err.contains("dbc_file"), "{err}");
}

#[test]
fn dbc_files_resolve_against_the_config_folder() {
    let c = config();
    let p = dbc_paths(Path::new("/rigs/a/rig.toml"), &c.raw.can);
    assert_eq!(p, [PathBuf::from("/rigs/a/frictiond.dbc")]);
    let mut can = c.raw.can.clone();
    can.dbc_files = vec!["/etc/x.dbc".into()];
    assert_eq!(
        dbc_paths(Path::new("rig.toml"), &can),
        [PathBuf::from("/etc/x.dbc")]
    );
}

#[test]
fn load_errors_name_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.dbc");
    std::fs::write(
        &bad,
        "VERSION \"\"\n\nBU_: A\n\nBO_ 1 M: 8 A\n SG_ S : 0|8@1+ (1,0) [0|1] \"\" A\nBO_ oops\n",
    )
    .unwrap();
    let e = Dbc::load(&bad).unwrap_err();
    let text = e.to_string();
    assert!(
        text.starts_with(&format!("{}:7:5: expected", bad.display())),
        "{text}"
    );
    let e = Dbc::load(&dir.path().join("missing.dbc")).unwrap_err();
    assert!(matches!(e, DbcError::Io { .. }), "{e}");
    // The same file twice defines every id twice.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/frictiond.dbc");
    let e = Dbc::load_all(&[shipped.clone(), shipped]).unwrap_err();
    assert!(e.to_string().contains("defined twice"), "{e}");
}

proptest! {
    #[test]
    fn random_frames_never_panic(
        id in prop_oneof![
            Just(0x100u32), Just(0x200), Just(0x280), Just(0x300), Just(0x18FF_5010),
            Just(0x500), any::<u32>()
        ],
        flags in any::<u8>(),
        data in proptest::collection::vec(any::<u8>(), 0..=64),
    ) {
        let (c, m) = shared();
        let mut out = Vec::new();
        let mut n = Tally::default();
        n.count(&m.decode(&frame(id, flags, &data), &mut out));
        prop_assert_eq!(n.frames, 1);
        for s in &out {
            prop_assert!((s.channel as usize) < c.core.channels.len());
            prop_assert!(s.value.is_finite());
        }
    }

    #[test]
    fn random_values_round_trip_within_one_lsb(torque in -5000.0f64..5000.0, bearing in -50.0f64..400.0, speed in 0.0f64..10000.0) {
        let (c, m) = shared();
        let f = m.encode("FLANGE_TORQUE", &[("Torque", torque)]).unwrap();
        let (_, s) = decode(m, &f);
        prop_assert!((value_of(c, &s, "torque") - torque).abs() <= 0.001);
        let f = m.encode("TEMP_MUX", &[("SensorGroup", 1.0), ("MainBearing2", bearing)]).unwrap();
        let (_, s) = decode(m, &f);
        prop_assert!((value_of(c, &s, "bearing2") - bearing).abs() <= 0.1);
        let f = m.encode("ENGINE_SPEED", &[("Speed", speed)]).unwrap();
        let (_, s) = decode(m, &f);
        prop_assert!((value_of(c, &s, "dyno_speed") - speed).abs() <= 0.25);
    }
}
