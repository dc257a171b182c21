//! The compilers of the config's sections, one per table: each checks its raw table, pushes
//! every problem with its key path, and returns the validated spec (with a stand-in where a
//! value was bad, so that later sections can still be checked).

use super::raw::{self, RawConfig, ScalarOrList};
use super::{DbcSource, Problems};
use crate::can_codec::dbc::Dbc;
use crate::core::kinematics::{Geometry, GeometryError};
use crate::core::spec::{
    Channel, ChannelKind, Cutoff, CycleSpec, Encoder, FilterSpec, FrictionSpec, Limits, Pegging,
    Phase, TdcMethod, TdcSpec,
};

/// Checks `[engine]`: the geometry (an error when it cannot be built), the firing order and
/// each cylinder's firing TDC in cylinder 1's angle.
pub(super) fn compile_engine(
    e: &raw::RawEngine,
    p: &mut Problems,
) -> (Result<Geometry, GeometryError>, Vec<u32>, Vec<f64>) {
    if e.strokes != 4 {
        p.push(
            "engine.strokes",
            format!("= {}: only four-stroke engines are supported", e.strokes),
        );
    }
    if e.cylinders == 0 || e.cylinders > 24 {
        p.push(
            "engine.cylinders",
            format!("= {}: must be between 1 and 24", e.cylinders),
        );
    }
    p.positive("engine.bore_mm", e.bore_mm, "mm");
    p.positive("engine.stroke_mm", e.stroke_mm, "mm");
    let r_mm = e.stroke_mm / 2.0;
    if !(e.conrod_mm.is_finite() && e.conrod_mm > r_mm + e.pin_offset_mm.abs()) {
        p.push(
            "engine.conrod_mm",
            format!(
                "= {}: must exceed the crank radius {} mm{}",
                e.conrod_mm,
                r_mm,
                if e.pin_offset_mm != 0.0 {
                    format!(" plus the pin offset {} mm", e.pin_offset_mm.abs())
                } else {
                    String::new()
                }
            ),
        );
    }
    if !(e.compression_ratio.is_finite() && e.compression_ratio > 1.0) {
        p.push(
            "engine.compression_ratio",
            format!("= {}: must be greater than 1", e.compression_ratio),
        );
    }
    if !e.pin_offset_mm.is_finite() {
        p.push("engine.pin_offset_mm", "must be a finite number of mm");
    }
    let geometry = Geometry::new(
        e.bore_mm,
        e.stroke_mm,
        e.conrod_mm,
        e.pin_offset_mm,
        e.compression_ratio,
    );
    let geometry = geometry.and_then(|g| {
        g.with_crevice_volume_cm3(e.crevice_volume_cm3)
            .inspect_err(|err| {
                p.push(
                    "engine.crevice_volume_cm3",
                    format!("= {}: {err}", e.crevice_volume_cm3),
                );
            })
    });
    let n_cyl = e.cylinders.clamp(1, 24);
    let firing_order = e
        .firing_order
        .clone()
        .unwrap_or_else(|| (1..=n_cyl).collect());
    {
        let mut sorted = firing_order.clone();
        sorted.sort_unstable();
        if sorted != (1..=e.cylinders).collect::<Vec<_>>() {
            p.push(
                "engine.firing_order",
                format!(
                    "= {firing_order:?}: must name each of the {} cylinders once",
                    e.cylinders
                ),
            );
        }
    }
    let firing_angles: Vec<f64> = match &e.firing_angles_deg {
        Some(a) => {
            if a.len() != firing_order.len() {
                p.push(
                    "engine.firing_angles_deg",
                    format!(
                        "has {} entries: must have one per cylinder ({})",
                        a.len(),
                        firing_order.len()
                    ),
                );
            }
            if a.first().copied().unwrap_or(0.0) != 0.0
                || a.windows(2)
                    .any(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater))
                || a.iter().any(|x| !(0.0..720.0).contains(x))
            {
                p.push(
                    "engine.firing_angles_deg",
                    format!("= {a:?}: must start at 0 and rise strictly within [0, 720) deg"),
                );
            }
            a.clone()
        }
        None => (0..firing_order.len())
            .map(|i| i as f64 * 720.0 / firing_order.len() as f64)
            .collect(),
    };
    let mut tdc_phase_deg = vec![0.0; n_cyl as usize];
    for (pos, &cyl) in firing_order.iter().enumerate() {
        if (1..=n_cyl).contains(&cyl) {
            tdc_phase_deg[cyl as usize - 1] = firing_angles.get(pos).copied().unwrap_or(0.0);
        }
    }
    (geometry, firing_order, tdc_phase_deg)
}

/// Checks `[encoder]`.
pub(super) fn compile_encoder(enc: &raw::RawEncoder, p: &mut Problems) -> Encoder {
    if enc.ppr < 36 || enc.ppr > 7200 {
        p.push(
            "encoder.ppr",
            format!(
                "= {}: must be between 36 and 7200 pulses per revolution",
                enc.ppr
            ),
        );
    }
    if ![1, 2, 4].contains(&enc.edges_per_pulse) {
        p.push(
            "encoder.edges_per_pulse",
            format!("= {}: must be 1, 2 or 4", enc.edges_per_pulse),
        );
    }
    if !(1..=64).contains(&enc.interpolate) {
        p.push(
            "encoder.interpolate",
            format!(
                "= {}: must be 1 to 64 slots per edge interval",
                enc.interpolate
            ),
        );
    }
    let edges_per_rev = enc.ppr.max(1) * enc.edges_per_pulse.max(1) * enc.interpolate.clamp(1, 64);
    let phase = match enc.phase.as_str() {
        "cam" => Phase::Cam,
        "pressure" => Phase::Pressure,
        other => {
            p.push(
                "encoder.phase",
                format!("= {other:?}: must be \"cam\" or \"pressure\""),
            );
            Phase::Cam
        }
    };
    for (k, v) in [
        ("encoder.index_deg", enc.index_deg),
        ("encoder.cam_deg", enc.cam_deg),
    ] {
        if !v.is_finite() {
            p.push(k, format!("= {v}: must be a finite angle in deg"));
        }
    }
    Encoder {
        ppr: enc.ppr,
        edges_per_rev,
        step_deg: 360.0 / edges_per_rev as f64,
        index_deg: enc.index_deg.rem_euclid(360.0),
        phase,
        cam_deg: enc.cam_deg.rem_euclid(720.0),
    }
}

/// Checks `[[channels]]`; `cylinders` is the engine's.
pub(super) fn compile_channels(
    raw_channels: &[raw::RawChannel],
    cylinders: u32,
    p: &mut Problems,
) -> Vec<Channel> {
    let mut channels = Vec::new();
    for (i, c) in raw_channels.iter().enumerate() {
        let key = |k: &str| format!("channels[{i}].{k}");
        let kind = match parse_channel_kind(&c.kind) {
            Some((kind, unit)) => {
                if c.unit != unit {
                    p.push(
                        key("unit"),
                        format!(
                            "= {:?}: a {} channel is in {unit:?} after gain and offset",
                            c.unit, c.kind
                        ),
                    );
                }
                kind
            }
            None => {
                p.push(key("kind"), format!("= {:?}: must be one of cylinder_pressure, manifold_pressure, reference_pressure, torque, temperature, speed, cam_torque, tdc_probe, oil_pressure, encoder_signal, index_signal, cam_signal", c.kind));
                ChannelKind::Temperature
            }
        };
        if c.name.is_empty() {
            p.push(key("name"), "must not be empty");
        }
        if raw_channels[..i].iter().any(|o| o.name == c.name) {
            p.push(key("name"), format!("= {:?}: used twice", c.name));
        }
        if kind == ChannelKind::CamTorque && raw_channels[..i].iter().any(|o| o.kind == c.kind) {
            p.push(
                key("kind"),
                "= \"cam_torque\": only one camshaft torque channel",
            );
        }
        if matches!(kind, ChannelKind::CylinderPressure | ChannelKind::TdcProbe) {
            match c.cylinder {
                Some(k) if (1..=cylinders).contains(&k) => {}
                other => p.push(
                    key("cylinder"),
                    format!(
                        "= {other:?}: a {} channel needs a cylinder 1..={}",
                        c.kind, cylinders
                    ),
                ),
            }
        }
        if !(c.gain.is_finite() && c.gain != 0.0) {
            p.push(
                key("gain"),
                format!("= {}: must be finite and non-zero", c.gain),
            );
        }
        if !c.offset.is_finite() {
            p.push(key("offset"), format!("= {}: must be finite", c.offset));
        }
        if let Some(ms) = c.interval_ms {
            if !(ms.is_finite() && ms > 0.0 && ms <= 3_600_000.0) {
                p.push(
                    key("interval_ms"),
                    format!("= {ms}: must be a positive interval up to 3600000 ms"),
                );
            }
        }
        if let Some([lo, hi]) = c.range {
            if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) {
                p.push(
                    key("range"),
                    format!("= [{lo}, {hi}]: low must be below high"),
                );
            }
        }
        channels.push(Channel {
            name: c.name.clone(),
            kind,
            cylinder: c.cylinder,
            gain: c.gain,
            offset: c.offset,
            range: c.range,
            interval_ns: c.interval_ms.map(|ms| (ms * 1e6).round() as i64),
        });
    }
    for k in 1..=cylinders {
        let n = channels
            .iter()
            .filter(|c| c.kind == ChannelKind::CylinderPressure && c.cylinder == Some(k))
            .count();
        if n > 1 {
            p.push(
                "channels",
                format!("cylinder {k} has {n} cylinder_pressure channels: at most one"),
            );
        }
        let probes = channels
            .iter()
            .filter(|c| c.kind == ChannelKind::TdcProbe && c.cylinder == Some(k))
            .count();
        if probes > 1 {
            p.push(
                "channels",
                format!("cylinder {k} has {probes} tdc_probe channels: at most one"),
            );
        }
    }
    channels
}

/// Checks `[filter.pressure]`; `None` when the filter is off (order 0).
pub(super) fn compile_filter(
    f: &raw::RawPressureFilter,
    edges_per_rev: u32,
    p: &mut Problems,
) -> Option<FilterSpec> {
    if f.order == 0 {
        None
    } else {
        if f.order > 8 {
            p.push(
                "filter.pressure.order",
                format!("= {}: must be 0 (off) to 8", f.order),
            );
        }
        let cutoff = match (f.cutoff_hz, f.cutoff_orders) {
            (Some(hz), None) => {
                p.positive("filter.pressure.cutoff_hz", hz, "Hz");
                Cutoff::Hz(hz)
            }
            (None, Some(o)) => {
                p.positive("filter.pressure.cutoff_orders", o, "engine orders");
                let nyquist_orders = edges_per_rev as f64 / 2.0;
                if o >= nyquist_orders {
                    p.push(
                        "filter.pressure.cutoff_orders",
                        format!("= {o}: must be below the Nyquist order {nyquist_orders}"),
                    );
                }
                Cutoff::Orders(o)
            }
            _ => {
                p.push(
                    "filter.pressure",
                    "give exactly one of cutoff_hz and cutoff_orders when order > 0",
                );
                Cutoff::Orders(1.0)
            }
        };
        p.positive(
            "filter.pressure.redesign_tolerance_pct",
            f.redesign_tolerance_pct,
            "percent",
        );
        Some(FilterSpec {
            order: f.order.min(8),
            cutoff,
            redesign_tolerance_pct: f.redesign_tolerance_pct,
        })
    }
}

/// Checks `[tdc]` against the channels and the number of cylinders.
pub(super) fn compile_tdc(
    t: &raw::RawTdc,
    channels: &[Channel],
    cylinders: u32,
    p: &mut Problems,
) -> TdcSpec {
    let n_cyl = cylinders.clamp(1, 24);
    let method = match t.method.as_str() {
        "static" => TdcMethod::Static,
        "loss_angle" => TdcMethod::LossAngle,
        "model_fit" => TdcMethod::ModelFit,
        "probe" => TdcMethod::Probe,
        other => {
            p.push(
                "tdc.method",
                format!(
                    "= {other:?}: must be \"static\", \"loss_angle\", \"model_fit\" or \"probe\""
                ),
            );
            TdcMethod::Static
        }
    };
    if method == TdcMethod::Probe && !channels.iter().any(|c| c.kind == ChannelKind::TdcProbe) {
        p.push(
            "tdc.method",
            "= \"probe\": needs a channel of kind tdc_probe ([[channels]] with kind = \"tdc_probe\", unit = \"v\" and the cylinder it sits in)",
        );
    }
    if !(t.probe_offset_deg.is_finite() && t.probe_offset_deg.abs() <= 5.0) {
        p.push(
            "tdc.probe_offset_deg",
            format!("= {}: must be within +/-5 deg", t.probe_offset_deg),
        );
    }
    let offset_deg = match &t.offset_deg {
        ScalarOrList::Scalar(x) => vec![*x; n_cyl as usize],
        ScalarOrList::List(v) => {
            if v.len() != cylinders as usize {
                p.push(
                    "tdc.offset_deg",
                    format!(
                        "has {} entries: give one offset for all cylinders or one per cylinder ({})",
                        v.len(),
                        cylinders
                    ),
                );
            }
            let mut v = v.clone();
            v.resize(n_cyl as usize, 0.0);
            v
        }
    };
    if offset_deg.iter().any(|x| !x.is_finite() || x.abs() > 90.0) {
        p.push(
            "tdc.offset_deg",
            format!("= {offset_deg:?}: each offset must be finite and within +/-90 deg"),
        );
    }
    if !(t.loss_angle_deg.is_finite() && t.loss_angle_deg.abs() < 5.0) {
        p.push(
            "tdc.loss_angle_deg",
            format!("= {}: must be within +/-5 deg", t.loss_angle_deg),
        );
    }
    if t.window_cycles == 0 {
        p.push("tdc.window_cycles", "= 0: must be at least 1 cycle");
    }
    if !(t.uncertainty_deg.is_finite() && t.uncertainty_deg >= 0.0) {
        p.push(
            "tdc.uncertainty_deg",
            format!(
                "= {}: must be zero or a positive angle in deg",
                t.uncertainty_deg
            ),
        );
    }
    TdcSpec {
        uncertainty_deg: t.uncertainty_deg,
        method,
        offset_deg,
        loss_angle_deg: t.loss_angle_deg,
        probe_offset_deg: t.probe_offset_deg,
        window_cycles: t.window_cycles.max(1),
    }
}

/// Checks `[pegging]` against the channels.
pub(super) fn compile_pegging(
    pg: &raw::RawPegging,
    channels: &[Channel],
    cylinders: u32,
    p: &mut Problems,
) -> Pegging {
    let n_cyl = cylinders.clamp(1, 24);
    let find = |name: &str| channels.iter().position(|c| c.name == name);
    let window = |p: &mut Problems, key: &str, w: Option<[f64; 2]>, default: [f64; 2]| {
        let w = w.unwrap_or(default);
        if !(w[0].is_finite() && w[1].is_finite() && w[0] < w[1]) {
            p.push(
                key,
                format!(
                    "= [{}, {}]: must be a rising pair of angles in deg",
                    w[0], w[1]
                ),
            );
        }
        w
    };
    match pg.method.as_str() {
        "none" => Pegging::None,
        "manifold" => {
            if !channels
                .iter()
                .any(|c| c.kind == ChannelKind::ManifoldPressure)
            {
                p.push(
                    "pegging.method",
                    "= \"manifold\": needs a channel of kind manifold_pressure",
                );
            }
            Pegging::Manifold {
                window_deg: window(p, "pegging.window_deg", pg.window_deg, [-190.0, -170.0]),
            }
        }
        "reference" => {
            let mut refs = Vec::new();
            for k in 1..=n_cyl {
                let ch = match &pg.reference_channel {
                    Some(name) => find(name),
                    None => channels.iter().position(|c| {
                        c.kind == ChannelKind::ReferencePressure
                            && (c.cylinder == Some(k) || c.cylinder.is_none())
                    }),
                };
                match ch {
                    Some(i) => refs.push(i as u16),
                    None => {
                        p.push(
                            "pegging.reference_channel",
                            format!("no reference_pressure channel for cylinder {k}"),
                        );
                        refs.push(0);
                    }
                }
            }
            Pegging::Reference {
                window_deg: window(p, "pegging.window_deg", pg.window_deg, [115.0, 125.0]),
                channels: refs,
            }
        }
        "polytropic" => {
            if let Some(n) = pg.n.filter(|n| !(n.is_finite() && *n > 1.0 && *n < 1.7)) {
                p.push(
                    "pegging.n",
                    format!("= {n}: a polytropic exponent between 1 and 1.7"),
                );
            }
            Pegging::Polytropic {
                angles_deg: window(p, "pegging.angles_deg", pg.angles_deg, [-100.0, -60.0]),
                n: pg.n,
            }
        }
        // The compression-stroke window comes from `angles_deg`, never from the manifold
        // window around BDC, where the volume hardly changes.
        "least_squares" => Pegging::LeastSquares {
            window_deg: window(p, "pegging.angles_deg", pg.angles_deg, [-130.0, -60.0]),
        },
        "fixed" => {
            if !pg.fixed_bar.is_finite() || !pg.fixed_deg.is_finite() {
                p.push(
                    "pegging.fixed_bar",
                    "fixed_bar and fixed_deg must be finite",
                );
            }
            Pegging::Fixed {
                bar: pg.fixed_bar,
                deg: pg.fixed_deg,
            }
        }
        other => {
            p.push("pegging.method", format!("= {other:?}: must be one of none, manifold, reference, polytropic, least_squares, fixed"));
            Pegging::None
        }
    }
}

/// Checks `[friction]` against the channels.
pub(super) fn compile_friction(
    fr: &raw::RawFriction,
    channels: &[Channel],
    p: &mut Problems,
) -> FrictionSpec {
    let find = |name: &str| channels.iter().position(|c| c.name == name);
    let torque_channel = match &fr.torque_channel {
        None => None,
        Some(name) => match find(name) {
            Some(i) if channels[i].kind == ChannelKind::Torque => Some(i as u16),
            Some(_) => {
                p.push(
                    "friction.torque_channel",
                    format!("= {name:?}: that channel is not of kind torque"),
                );
                None
            }
            None => {
                p.push(
                    "friction.torque_channel",
                    format!("= {name:?}: no channel of that name"),
                );
                None
            }
        },
    };
    let flange_sign = match fr.flange_sign.as_str() {
        "engine_positive" => 1.0,
        "dyno_positive" => -1.0,
        other => {
            p.push(
                "friction.flange_sign",
                format!("= {other:?}: must be \"engine_positive\" or \"dyno_positive\""),
            );
            1.0
        }
    };
    if !(fr.flange_accuracy_class_pct.is_finite() && fr.flange_accuracy_class_pct >= 0.0) {
        p.push(
            "friction.flange_accuracy_class_pct",
            format!(
                "= {}: must be zero or a positive percent",
                fr.flange_accuracy_class_pct
            ),
        );
    }
    p.positive("friction.flange_nominal_nm", fr.flange_nominal_nm, "N m");
    if fr.window_cycles < 2 {
        p.push(
            "friction.window_cycles",
            format!("= {}: must be at least 2 cycles", fr.window_cycles),
        );
    }
    FrictionSpec {
        torque_channel,
        flange_sign,
        flange_accuracy_class_pct: fr.flange_accuracy_class_pct,
        flange_nominal_nm: fr.flange_nominal_nm,
        window_cycles: fr.window_cycles.max(2),
    }
}

/// Checks `[can]` and `[can_out]`. With `dbc`, each `can.dbc_files` entry is taken from the
/// source of that name and parsed; returns the sources used and the merged DBC set when every
/// file parsed.
pub(super) fn compile_can(
    raw: &RawConfig,
    channels: &[Channel],
    dbc: Option<&[DbcSource]>,
    p: &mut Problems,
) -> (Vec<DbcSource>, Option<Dbc>) {
    // CAN signals: every mapping names an existing channel, and the DBC files parse.
    for (i, m) in raw.can.signals.iter().enumerate() {
        if !channels.iter().any(|c| c.name == m.channel) {
            p.push(
                format!("can.signals[{i}].channel"),
                format!("= {:?}: no channel of that name", m.channel),
            );
        }
    }
    if !raw.can.signals.is_empty() && raw.can.dbc_files.is_empty() {
        p.push(
            "can.signals",
            "maps DBC signals, but can.dbc_files names no DBC file",
        );
    }
    let mut dbc_sources = Vec::new();
    let mut parsed: Option<Dbc> = None;
    if let Some(given) = dbc {
        let mut all = Dbc::default();
        let mut ok = true;
        for (i, name) in raw.can.dbc_files.iter().enumerate() {
            let key = format!("can.dbc_files[{i}]");
            let Some(src) = given.iter().find(|s| &s.name == name) else {
                p.push(
                    key,
                    format!("= {name:?}: no text of this DBC file was supplied"),
                );
                ok = false;
                continue;
            };
            match Dbc::parse(&src.text, &src.origin).and_then(|d| all.merge(d)) {
                Ok(()) => dbc_sources.push(src.clone()),
                Err(e) => {
                    p.push(key, e.to_string());
                    ok = false;
                }
            }
        }
        if ok && !raw.can.dbc_files.is_empty() {
            parsed = Some(all);
        }
    }
    // Results out over CAN: the interface, the period, and the results messages.
    for (key, message) in crate::sinks::can_results::can_out_problems(
        &raw.can_out,
        raw.can.dbc_files.len(),
        parsed.as_ref(),
    ) {
        p.push(key, message);
    }
    (dbc_sources, parsed)
}

/// Checks `[cycle]`.
pub(super) fn compile_cycle(cy: &raw::RawCycle, p: &mut Problems) -> CycleSpec {
    if !cy.start_deg.is_finite() {
        p.push("cycle.start_deg", "must be a finite angle in deg");
    }
    if !(cy.scalar_wait_ms.is_finite() && (0.0..=60_000.0).contains(&cy.scalar_wait_ms)) {
        p.push(
            "cycle.scalar_wait_ms",
            format!(
                "= {}: must be between 0 and 60000 ms of record time",
                cy.scalar_wait_ms
            ),
        );
    }
    if !(cy.slow_gap_intervals.is_finite() && cy.slow_gap_intervals >= 1.0) {
        p.push(
            "cycle.slow_gap_intervals",
            format!(
                "= {}: must be a number of nominal intervals, at least 1",
                cy.slow_gap_intervals
            ),
        );
    }
    for (k, w) in [
        ("cycle.n_comp_window_deg", cy.n_comp_window_deg),
        ("cycle.n_exp_window_deg", cy.n_exp_window_deg),
    ] {
        if w[0].partial_cmp(&w[1]) != Some(std::cmp::Ordering::Less) {
            p.push(k, format!("= [{}, {}]: must rise", w[0], w[1]));
        }
    }
    CycleSpec {
        start_deg: cy.start_deg,
        n_comp_window_deg: cy.n_comp_window_deg,
        n_exp_window_deg: cy.n_exp_window_deg,
        scalar_wait_ns: (cy.scalar_wait_ms * 1e6).round() as i64,
        slow_gap_intervals: cy.slow_gap_intervals,
    }
}

/// Checks `[limits]`.
pub(super) fn compile_limits(l: &raw::RawLimits, p: &mut Problems) -> Limits {
    if l.pressure_min_bar.partial_cmp(&l.pressure_max_bar) != Some(std::cmp::Ordering::Less) {
        p.push(
            "limits.pressure_max_bar",
            format!(
                "= {}: must exceed limits.pressure_min_bar = {}",
                l.pressure_max_bar, l.pressure_min_bar
            ),
        );
    }
    p.positive("limits.speed_min_rpm", l.speed_min_rpm, "rpm");
    Limits {
        pressure_min_bar: l.pressure_min_bar,
        pressure_max_bar: l.pressure_max_bar,
        speed_min_rpm: l.speed_min_rpm,
    }
}

/// Checks `[record]`.
pub(super) fn check_record(rc: &raw::RawRecord, p: &mut Problems) {
    if rc.max_file_mb == 0 {
        p.push("record.max_file_mb", "= 0: a file needs at least 1 MB");
    }
    if !(rc.max_file_duration_s.is_finite() && rc.max_file_duration_s >= 1.0) {
        p.push(
            "record.max_file_duration_s",
            format!(
                "= {}: at least 1 s of record time per file",
                rc.max_file_duration_s
            ),
        );
    }
    if rc.zstd_level > 19 {
        p.push(
            "record.zstd_level",
            format!(
                "= {}: zstd levels run from 0 (default) to 19",
                rc.zstd_level
            ),
        );
    }
    if rc.trace_decimation == 0 {
        p.push(
            "record.trace_decimation",
            "= 0: keep every n-th sample, n at least 1",
        );
    }
}

/// Checks `[live]`.
pub(super) fn check_live(lv: &raw::RawLive, p: &mut Problems) {
    if lv.shm_service.is_empty() {
        p.push("live.shm_service", "= \"\": needs a service name");
    }
    if lv.shm_root.as_deref() == Some("") {
        p.push(
            "live.shm_root",
            "= \"\": leave it out for iceoryx2's default",
        );
    }
    for (i, name) in lv.can_interfaces.iter().enumerate() {
        // IFNAMSIZ is 16 bytes including the terminating zero.
        if name.is_empty() || name.len() > 15 || name.contains(['/', ' ']) {
            p.push(
                format!("live.can_interfaces[{i}]"),
                format!("= {name:?}: not an interface name (1 to 15 characters, no '/' or space)"),
            );
        }
    }
    if lv.queue_records == 0 {
        p.push(
            "live.queue_records",
            "= 0: the queue needs room for one record",
        );
    }
    if lv.logger_queue_items == 0 {
        p.push(
            "live.logger_queue_items",
            "= 0: the queue needs room for one item",
        );
    }
    if lv.realtime_priority > 99 {
        p.push(
            "live.realtime_priority",
            format!(
                "= {}: SCHED_FIFO priorities are 1 to 99 (0: off)",
                lv.realtime_priority
            ),
        );
    }
}

/// Checks `[csv]`.
pub(super) fn check_csv(csv: &raw::RawCsv, p: &mut Problems) {
    if let Some(l) = &csv.layout {
        if !["wide", "long", "time"].contains(&l.as_str()) {
            p.push(
                "csv.layout",
                format!("= {l:?}: must be \"wide\", \"long\" or \"time\""),
            );
        }
    }
    if csv.time_column.as_deref() == Some("") {
        p.push("csv.time_column", "must not be empty");
    }
    if let Some(s) = csv.speed_rpm {
        p.positive("csv.speed_rpm", s, "rpm");
    }
    if let Some(t) = csv.torque_nm {
        if !t.is_finite() {
            p.push(
                "csv.torque_nm",
                format!("= {t}: must be a finite torque in N m"),
            );
        }
    }
}

pub(super) fn check_rig(rig: &raw::RawRig, p: &mut Problems) {
    for (key, value) in [("rig.name", &rig.name), ("rig.campaign", &rig.campaign)] {
        if let Some(v) = value {
            if let Err(why) = crate::sinks::dataset::check_name(v) {
                p.push(key, format!("= {v:?}: {why}"));
            }
        }
    }
}

/// A channel kind by its config name, with the unit its values are in.
fn parse_channel_kind(s: &str) -> Option<(ChannelKind, &'static str)> {
    Some(match s {
        "cylinder_pressure" => (ChannelKind::CylinderPressure, "bar"),
        "manifold_pressure" => (ChannelKind::ManifoldPressure, "bar"),
        "reference_pressure" => (ChannelKind::ReferencePressure, "bar"),
        "torque" => (ChannelKind::Torque, "nm"),
        "temperature" => (ChannelKind::Temperature, "c"),
        "speed" => (ChannelKind::Speed, "rpm"),
        "cam_torque" => (ChannelKind::CamTorque, "nm"),
        "tdc_probe" => (ChannelKind::TdcProbe, "v"),
        "oil_pressure" => (ChannelKind::OilPressure, "bar"),
        "encoder_signal" => (ChannelKind::EncoderSignal, "v"),
        "index_signal" => (ChannelKind::IndexSignal, "v"),
        "cam_signal" => (ChannelKind::CamSignal, "v"),
        _ => return None,
    })
}
