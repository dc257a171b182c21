//! Tests of the Butterworth design (against closed forms and scipy's values) and of the zero-phase filter.

use super::*;

/// A deterministic test signal: a pressure-like offset, two tones and xorshift noise.
fn signal(n: usize, seed: u64) -> Vec<f64> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|k| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let noise = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            let t = k as f64;
            3.0 + (2.0 * std::f64::consts::PI * 0.004 * t).sin()
                + 0.5 * (2.0 * std::f64::consts::PI * 0.21 * t + 0.3).sin()
                + 0.2 * noise
        })
        .collect()
}

fn magnitude(sos: &Sos, w: f64) -> f64 {
    let (re, im) = sos.response(w);
    re.hypot(im)
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

const WNS: [f64; 6] = [0.001, 0.02, 0.1, 0.3, 0.7, 0.99];

#[test]
fn bad_orders_are_rejected_with_their_value() {
    for order in [0, 9, 100, u32::MAX] {
        assert_eq!(
            butter(order, 0.1, BandType::LowPass),
            Err(DesignError::Order { order })
        );
    }
    for order in 1..=MAX_ORDER {
        assert!(butter(order, 0.1, BandType::HighPass).is_ok());
    }
}

#[test]
fn bad_cutoffs_are_rejected_with_their_value() {
    for wn in [0.0, 1.0, -0.1, 1.5, f64::INFINITY, f64::NEG_INFINITY] {
        assert_eq!(
            butter(4, wn, BandType::LowPass),
            Err(DesignError::Wn { wn })
        );
    }
    match butter(4, f64::NAN, BandType::HighPass) {
        Err(DesignError::Wn { wn }) => assert!(wn.is_nan()),
        other => panic!("NaN cutoff gave {other:?}"),
    }
}

#[test]
fn low_pass_has_unity_gain_at_dc() {
    for order in 1..=MAX_ORDER {
        for wn in WNS {
            let sos = butter(order, wn, BandType::LowPass).expect("valid design");
            let (re, im) = sos.response(0.0);
            assert!(
                (re - 1.0).abs() < 1e-12 && im.abs() < 1e-12,
                "order {order} wn {wn}: H(1) = {re} + {im}j"
            );
        }
    }
}

#[test]
fn high_pass_has_unity_gain_at_nyquist() {
    for order in 1..=MAX_ORDER {
        for wn in WNS {
            let sos = butter(order, wn, BandType::HighPass).expect("valid design");
            let (re, im) = sos.response(std::f64::consts::PI);
            assert!(
                (re - 1.0).abs() < 1e-12 && im.abs() < 1e-9,
                "order {order} wn {wn}: H(-1) = {re} + {im}j"
            );
            // A high-pass blocks DC.
            assert!(magnitude(&sos, 0.0) < 1e-12, "order {order} wn {wn}");
        }
    }
}

#[test]
fn gain_is_minus_3_db_at_the_cutoff() {
    for order in 1..=MAX_ORDER {
        for wn in WNS {
            for band in [BandType::LowPass, BandType::HighPass] {
                let sos = butter(order, wn, band).expect("valid design");
                let m = magnitude(&sos, std::f64::consts::PI * wn);
                assert!(
                    (m * m - 0.5).abs() < 1e-10,
                    "order {order} wn {wn} {band:?}: |H|^2 = {}",
                    m * m
                );
            }
        }
    }
}

#[test]
fn odd_orders_have_one_first_order_section_first() {
    for order in 1..=MAX_ORDER {
        let sos = butter(order, 0.2, BandType::LowPass).expect("valid design");
        let s = sos.sections();
        assert_eq!(s.len(), order.div_ceil(2) as usize);
        assert_eq!(sos.order(), order as usize);
        for (i, row) in s.iter().enumerate() {
            let first_order = row[2] == 0.0 && row[5] == 0.0;
            assert_eq!(first_order, order % 2 == 1 && i == 0, "order {order}");
            assert_eq!(row[3], 1.0);
        }
        // Sections are sorted by increasing pole radius, the last closest to the circle.
        let radii: Vec<f64> = s.iter().map(section_pole_radius).collect();
        assert!(radii.windows(2).all(|w| w[0] <= w[1]), "{radii:?}");
    }
}

#[test]
fn speed_and_order_designs_convert_the_cutoff() {
    // At 3000 rpm and 720 samples per revolution fs is 36 kHz, so 3 kHz is wn = 1/6.
    let by_speed = design_lowpass_for_speed(4, 3000.0, 720, 3000.0).expect("valid");
    let direct = butter(4, 3000.0 / 18000.0, BandType::LowPass).expect("valid");
    assert_eq!(by_speed, direct);
    // Sixty orders at 720 samples per revolution are wn = 60 / 360.
    let by_orders = design_lowpass_orders(4, 60.0, 720).expect("valid");
    assert_eq!(by_orders, direct);

    assert_eq!(
        design_lowpass_for_speed(4, 18000.0, 720, 3000.0),
        Err(DesignError::CutoffHz {
            cutoff_hz: 18000.0,
            nyquist_hz: 18000.0
        })
    );
    assert_eq!(
        design_lowpass_for_speed(4, -1.0, 720, 3000.0),
        Err(DesignError::CutoffHz {
            cutoff_hz: -1.0,
            nyquist_hz: 18000.0
        })
    );
    assert_eq!(
        design_lowpass_for_speed(4, 100.0, 720, 0.0),
        Err(DesignError::Speed { speed_rpm: 0.0 })
    );
    assert_eq!(
        design_lowpass_for_speed(4, 100.0, 0, 3000.0),
        Err(DesignError::SamplesPerRev { samples_per_rev: 0 })
    );
    assert_eq!(
        design_lowpass_for_speed(9, 100.0, 720, 3000.0),
        Err(DesignError::Order { order: 9 })
    );
    assert_eq!(
        design_lowpass_orders(4, 360.0, 720),
        Err(DesignError::CutoffOrders {
            cutoff_orders: 360.0,
            nyquist_orders: 360.0
        })
    );
    assert_eq!(
        design_lowpass_orders(4, 10.0, 0),
        Err(DesignError::SamplesPerRev { samples_per_rev: 0 })
    );
}

#[test]
fn settle_len_covers_the_pole_radius_estimate() {
    for order in 1..=MAX_ORDER {
        for wn in [0.02, 0.1, 0.45] {
            let sos = butter(order, wn, BandType::LowPass).expect("valid design");
            let r = sos
                .sections()
                .iter()
                .map(section_pole_radius)
                .fold(0.0, f64::max);
            let base = (1e-12_f64.ln() / r.ln()).ceil() as usize;
            let n = sos.settle_len(1e-12);
            assert!(n >= base, "order {order} wn {wn}: {n} < {base}");
            assert!(sos.settle_len(1e-6) <= n);
            // The impulse response has decayed by then.
            let mut impulse = vec![0.0; n + 200];
            impulse[0] = 1.0;
            let h = sos.sosfilt(&impulse);
            let l1: f64 = h.iter().map(|v| v.abs()).sum();
            assert!(max_abs(&h[n..]) <= 1e-12 * l1, "order {order} wn {wn}");
        }
    }
    let sos = butter(4, 0.1, BandType::LowPass).expect("valid design");
    assert_eq!(sos.settle_len(1.0), 0);
    assert_eq!(sos.settle_len(f64::INFINITY), 0);
    assert!(sos.settle_len(f64::NAN) >= sos.settle_len(1e-300));
    assert!(sos.settle_len(-1.0) < usize::MAX);
}

/// Filters a long signal whole, then in consecutive windows of `cycle` samples with
/// `margin` samples either side, and returns the largest difference of the stitched
/// windows from the whole-signal result, relative to the largest output.
fn stitching_error(sos: &Sos, margin: usize, cycle: usize, cycles: usize) -> f64 {
    let total = cycles * cycle + 2 * margin;
    let x = signal(total, 7);
    let whole = sos.sosfiltfilt(&x).expect("long enough");
    let scale = max_abs(&whole);
    let mut out = vec![0.0; cycle];
    let mut scratch = Vec::new();
    let mut worst = 0.0_f64;
    for k in 0..cycles {
        let start = k * cycle;
        let window = &x[start..start + cycle + 2 * margin];
        sos.filtfilt_window(window, margin, &mut out, &mut scratch)
            .expect("well-sized window");
        let reference = &whole[start + margin..start + margin + cycle];
        for (a, b) in out.iter().zip(reference) {
            worst = worst.max((a - b).abs() / scale);
        }
    }
    worst
}

#[test]
fn stitched_windows_equal_the_whole_signal_filter() {
    let designs = [
        (4, 0.05, BandType::LowPass),
        (4, 0.2, BandType::LowPass),
        (8, 0.02, BandType::LowPass),
        (3, 0.1, BandType::LowPass),
        (1, 0.01, BandType::LowPass),
        (4, 0.05, BandType::HighPass),
        (7, 0.3, BandType::HighPass),
    ];
    for (order, wn, band) in designs {
        let sos = butter(order, wn, band).expect("valid design");
        let margin = sos.settle_len(1e-12);
        let err = stitching_error(&sos, margin, 1440, 8);
        println!("order {order} wn {wn} {band:?}: margin {margin}, stitched error {err:.3e}");
        assert!(
            err <= 1e-9,
            "order {order} wn {wn} {band:?} margin {margin}: stitched error {err:e}"
        );
        // The comparison is sensitive: a margin far too short shows the transients.
        let short = stitching_error(&sos, margin / 10, 1440, 8);
        assert!(
            short > 1e-6,
            "order {order} wn {wn} {band:?}: short margin error only {short:e}"
        );
    }
}

fn multi_matches_single<const N: usize>(sos: &Sos, len: usize, margin: usize) {
    let inputs: Vec<Vec<f64>> = (0..N).map(|c| signal(len, 100 + c as u64)).collect();
    let wanted = len - 2 * margin;
    let mut scratch = Vec::new();
    let mut single = vec![vec![0.0; wanted]; N];
    for (x, o) in inputs.iter().zip(single.iter_mut()) {
        sos.filtfilt_window(x, margin, o, &mut scratch)
            .expect("well-sized window");
    }
    let mut multi = vec![vec![0.0; wanted]; N];
    let xs: [&[f64]; N] = std::array::from_fn(|c| inputs[c].as_slice());
    let mut iter = multi.iter_mut();
    let outs: [&mut [f64]; N] =
        std::array::from_fn(|_| iter.next().expect("N outputs").as_mut_slice());
    sos.filtfilt_window_multi(xs, margin, outs, &mut scratch)
        .expect("well-sized window");
    for c in 0..N {
        for (j, (a, b)) in single[c].iter().zip(&multi[c]).enumerate() {
            assert_eq!(a.to_bits(), b.to_bits(), "N {N} channel {c} sample {j}");
        }
    }
}

#[test]
fn multi_channel_equals_single_channel_bit_for_bit() {
    for order in 1..=MAX_ORDER {
        let sos = butter(order, 0.07, BandType::LowPass).expect("valid design");
        let margin = sos.settle_len(1e-12);
        multi_matches_single::<4>(&sos, 1440 + 2 * margin, margin);
        multi_matches_single::<2>(&sos, 1000 + 2 * margin, margin);
        multi_matches_single::<3>(&sos, 17, 3);
        multi_matches_single::<4>(&sos, 5, 0);
    }
    let sos = butter(4, 0.05, BandType::HighPass).expect("valid design");
    multi_matches_single::<4>(&sos, 3000, 400);
}

#[test]
fn empty_and_short_inputs_do_not_panic() {
    let sos = butter(4, 0.1, BandType::LowPass).expect("valid design");
    let pad = sos.padlen();
    assert_eq!(pad, 15);
    assert_eq!(
        butter(3, 0.1, BandType::LowPass).map(|s| s.padlen()),
        Ok(12)
    );

    assert!(sos.sosfilt(&[]).is_empty());
    assert_eq!(sos.sosfilt(&[2.0]).len(), 1);
    assert_eq!(
        sos.sosfiltfilt(&[]),
        Err(FilterError::TooShort {
            len: 0,
            min: pad + 1
        })
    );
    assert_eq!(
        sos.sosfiltfilt(&vec![1.0; pad]),
        Err(FilterError::TooShort {
            len: pad,
            min: pad + 1
        })
    );
    // The shortest accepted input keeps a constant constant.
    let y = sos.sosfiltfilt(&vec![2.5; pad + 1]).expect("long enough");
    assert!(y.iter().all(|v| (v - 2.5).abs() < 1e-12), "{y:?}");

    let mut scratch = Vec::new();
    let mut out: Vec<f64> = Vec::new();
    assert_eq!(sos.filtfilt_window(&[], 0, &mut out, &mut scratch), Ok(()));
    assert_eq!(
        sos.filtfilt_window(&[1.0; 5], 3, &mut out, &mut scratch),
        Err(FilterError::TooShort { len: 5, min: 6 })
    );
    assert_eq!(
        sos.filtfilt_window(&[1.0; 5], usize::MAX, &mut out, &mut scratch),
        Err(FilterError::TooShort {
            len: 5,
            min: usize::MAX
        })
    );
    assert_eq!(
        sos.filtfilt_window(&[1.0; 6], 3, &mut out, &mut scratch),
        Ok(())
    );
    assert_eq!(
        sos.filtfilt_window(&[1.0; 7], 3, &mut out, &mut scratch),
        Err(FilterError::OutputLength {
            channel: 0,
            out_len: 0,
            expected: 1
        })
    );
    let mut one = [0.0];
    assert_eq!(
        sos.filtfilt_window(&[4.0], 0, &mut one, &mut scratch),
        Ok(())
    );
    assert!((one[0] - 4.0).abs() < 1e-12);

    let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
    assert_eq!(
        sos.filtfilt_window_multi([&[1.0; 4], &[1.0; 3]], 1, [&mut a, &mut b], &mut scratch),
        Err(FilterError::ChannelLength {
            channel: 1,
            len: 3,
            expected: 4
        })
    );
    let none: [&[f64]; 0] = [];
    assert_eq!(sos.filtfilt_window_multi(none, 0, [], &mut scratch), Ok(()));

    // Non-finite samples propagate instead of panicking.
    let y = sos.sosfilt(&[f64::NAN, f64::INFINITY, 1.0]);
    assert_eq!(y.len(), 3);
    let mut out3 = [0.0; 3];
    let x = [1.0, f64::NAN, 2.0, 3.0, f64::INFINITY];
    assert_eq!(sos.filtfilt_window(&x, 1, &mut out3, &mut scratch), Ok(()));
}

#[test]
fn sosfilt_zi_matches_the_cascade_steady_state() {
    for (band, dc_gain) in [(BandType::LowPass, 1.0), (BandType::HighPass, 0.0)] {
        for order in 1..=MAX_ORDER {
            let sos = butter(order, 0.15, band).expect("valid design");
            let zi = sos.sosfilt_zi();
            assert_eq!(zi.len(), sos.sections().len());
            // Started in zi * v, a constant input v comes out as the DC gain times v.
            let v = -1.25;
            let mut z: Vec<[f64; 2]> = zi.iter().map(|s| [s[0] * v, s[1] * v]).collect();
            for _ in 0..20 {
                let mut y = v;
                for (c, zs) in sos.sections().iter().zip(z.iter_mut()) {
                    y = tdf2_step(c, zs, y);
                }
                assert!((y - dc_gain * v).abs() < 1e-13, "{band:?} {order}: {y}");
            }
        }
    }
}
