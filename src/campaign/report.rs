//! The campaign report: one self-contained HTML file (inline SVG pictures, inline CSS, no
//! scripts, no external assets or links) with, per run, the setup from the recording's
//! metadata (software version, engine geometry, channels, filter, TDC calibration, pegging,
//! friction settings), the operating points, the FMEP trend over the cycles, the averaged
//! pressure traces and p–V loops per cylinder (from the `/results/trace` messages), and for
//! the whole campaign the friction map and, when given, the breakdown.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use super::breakdown::Breakdown;
use super::map::MapRow;
use super::plot::{self, Lines, Picture, Series};
use super::{CampaignError, RunPoints, RunScan};
use crate::result::{OperatingPoint, ProcessedTrace};

/// Escapes text for HTML.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The averaged trace of one cylinder: the mean pressure and volume per sample over the
/// traces that share one grid.
#[derive(Debug, Clone, PartialEq)]
pub struct MeanTrace {
    pub cylinder: u32,
    pub traces: usize,
    pub first_cycle: u64,
    pub last_cycle: u64,
    pub angle_deg: Vec<f64>,
    pub pressure_bar: Vec<f64>,
    pub volume_cm3: Vec<f64>,
    /// The camshaft drive torque (N m) where every averaged trace has it (cylinder 1 with a
    /// `cam_torque` channel); empty otherwise.
    pub cam_torque_nm: Vec<f64>,
}

/// Averages `traces` per cylinder (traces with another grid than the cylinder's first one
/// are left out).
pub fn mean_traces(traces: &[&ProcessedTrace]) -> Vec<MeanTrace> {
    let mut by_cyl: BTreeMap<u32, Vec<&ProcessedTrace>> = BTreeMap::new();
    for t in traces {
        by_cyl.entry(t.cylinder).or_default().push(t);
    }
    let mut out = Vec::new();
    for (cyl, ts) in by_cyl {
        let first = ts[0];
        let same: Vec<&&ProcessedTrace> = ts
            .iter()
            .filter(|t| {
                t.pressure_bar.len() == first.pressure_bar.len()
                    && t.volume_cm3.len() == first.volume_cm3.len()
                    && t.angle_start_deg == first.angle_start_deg
                    && t.angle_step_deg == first.angle_step_deg
            })
            .collect();
        let n = first.pressure_bar.len().min(first.volume_cm3.len());
        let mut p = vec![0.0; n];
        let mut v = vec![0.0; n];
        let with_cam = same.iter().all(|t| t.cam_torque_nm.len() >= n);
        let mut cam = vec![0.0; if with_cam { n } else { 0 }];
        for t in &same {
            for k in 0..n {
                p[k] += t.pressure_bar[k] as f64;
                v[k] += t.volume_cm3[k] as f64;
            }
            for (k, c) in cam.iter_mut().enumerate() {
                *c += t.cam_torque_nm[k] as f64;
            }
        }
        let m = same.len() as f64;
        out.push(MeanTrace {
            cylinder: cyl,
            traces: same.len(),
            first_cycle: same.iter().map(|t| t.cycle).min().unwrap_or(0),
            last_cycle: same.iter().map(|t| t.cycle).max().unwrap_or(0),
            angle_deg: (0..n)
                .map(|k| first.angle_start_deg + k as f64 * first.angle_step_deg)
                .collect(),
            pressure_bar: p.iter().map(|x| x / m).collect(),
            volume_cm3: v.iter().map(|x| x / m).collect(),
            cam_torque_nm: cam.iter().map(|x| x / m).collect(),
        });
    }
    out
}

/// One run as the report shows it.
pub struct RunReport<'a> {
    pub scan: &'a RunScan,
    pub points: &'a RunPoints,
}

/// Everything the report shows.
pub struct ReportInput<'a> {
    pub runs: Vec<RunReport<'a>>,
    pub map: &'a [MapRow],
    pub map_skipped: &'a [String],
    pub map_pictures: &'a [Picture],
    pub breakdown: Option<(&'a Breakdown, &'a [Picture])>,
}

fn kv_table(out: &mut String, caption: &str, entries: &[(String, String)]) {
    let _ = write!(out, "<table><caption>{}</caption>", esc(caption));
    for (k, v) in entries {
        let _ = write!(out, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(v));
    }
    out.push_str("</table>\n");
}

fn figure(out: &mut String, p: &Picture) {
    let _ = writeln!(
        out,
        "<figure id=\"fig-{}\">{}<figcaption>{}</figcaption></figure>",
        esc(&p.name),
        strip_xml_decl(&p.svg),
        esc(&p.title)
    );
}

fn strip_xml_decl(svg: &str) -> &str {
    match svg.find("<svg") {
        Some(i) => &svg[i..],
        None => svg,
    }
}

fn fmt_ci(m: Option<crate::result::MeanCi>, digits: usize) -> String {
    match m {
        Some(m) => format!("{:.*} ± {:.*}", digits, m.mean, digits, m.ci95),
        None => "—".into(),
    }
}

fn toml_value(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// The setup of a run from its metadata: version, geometry, channels, processing.
fn setup(out: &mut String, scan: &RunScan) {
    let md = &scan.metadata;
    let mut general = vec![(
        "files".to_string(),
        scan.files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
    )];
    if let Some(f) = md.get("frictiond") {
        general.extend(f.iter().map(|(k, v)| (k.clone(), v.clone())));
    }
    kv_table(out, "Software and formats", &general);
    if let Some(g) = md.get("engine_geometry") {
        let e: Vec<(String, String)> = g.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        kv_table(out, "Engine geometry", &e);
    }
    if let Some(t) = md.get("tdc_calibration") {
        let e: Vec<(String, String)> = t.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        kv_table(out, "TDC calibration", &e);
    }
    let config: Option<toml::Table> = md
        .get("config")
        .and_then(|c| c.get("toml"))
        .and_then(|t| t.parse().ok());
    let Some(config) = config else {
        out.push_str("<p>The recording has no config metadata.</p>\n");
        return;
    };
    if let Some(toml::Value::Array(chs)) = config.get("channels") {
        out.push_str("<table><caption>Sensors and channels</caption><tr><th>name</th><th>kind</th><th>cylinder</th><th>unit</th><th>gain</th><th>offset</th><th>range</th></tr>");
        for c in chs {
            let f = |k: &str| c.get(k).map(toml_value).unwrap_or_default();
            let _ = write!(
                out,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                esc(&f("name")),
                esc(&f("kind")),
                esc(&f("cylinder")),
                esc(&f("unit")),
                esc(&f("gain")),
                esc(&f("offset")),
                esc(&f("range"))
            );
        }
        out.push_str("</table>\n");
    }
    for (table, caption) in [
        ("filter", "Pressure filter"),
        ("pegging", "Pegging"),
        ("friction", "Friction and torque flange"),
        ("points", "Operating points"),
        ("steady", "Steadiness bands"),
    ] {
        if let Some(toml::Value::Table(t)) = config.get(table) {
            let mut e = Vec::new();
            flatten("", t, &mut e);
            kv_table(out, caption, &e);
        }
    }
}

fn flatten(prefix: &str, t: &toml::Table, out: &mut Vec<(String, String)>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(inner) => flatten(&key, inner, out),
            v => out.push((key, toml_value(v))),
        }
    }
}

fn points_table(out: &mut String, points: &[OperatingPoint]) {
    if points.is_empty() {
        out.push_str("<p>No operating point in this run.</p>\n");
        return;
    }
    out.push_str("<table class=\"points\"><tr><th>point</th><th>stage</th><th>trigger</th><th>cycles (invalid)</th><th>speed (rpm)</th><th>pmax (bar)</th><th>temperatures (°C)</th><th>FMEP ± 95 % CI (bar)</th><th>U (k = 2, bar)</th><th>friction torque (N m)</th><th>friction power (kW)</th><th>IMEPn (bar)</th><th>BMEP (bar)</th><th>intake (bar)</th><th>camshaft torque, cycle / cam event (N m)</th><th>camshaft drive FMEP (bar)</th></tr>");
    for p in points {
        let temps = p
            .temperatures_c
            .iter()
            .map(|(k, m)| format!("{k} {:.1}", m.mean))
            .collect::<Vec<_>>()
            .join(", ");
        let trigger = match (&p.trigger, &p.label) {
            (_, Some(l)) => format!("mark: {l}"),
            (crate::result::PointTrigger::Steady, None) => "steady".into(),
            (crate::result::PointTrigger::Mark, None) => "mark".into(),
        };
        let _ = write!(
            out,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{} ({}), {}–{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{} / {}</td><td>{}</td></tr>",
            p.point,
            esc(p.stage.as_deref().unwrap_or("")),
            esc(&trigger),
            p.cycles,
            p.invalid_cycles,
            p.first_cycle,
            p.last_cycle,
            fmt_ci(p.speed_rpm, 1),
            fmt_ci(p.pmax_bar, 2),
            esc(&temps),
            fmt_ci(p.fmep_bar, 4),
            p.fmep_uncertainty_bar.map_or("—".into(), |u| format!("{u:.4}")),
            fmt_ci(p.friction_torque_nm, 3),
            fmt_ci(p.friction_power_kw, 3),
            fmt_ci(p.imep_net_bar, 4),
            fmt_ci(p.bmep_bar, 4),
            fmt_ci(p.intake_pressure_bar, 3),
            fmt_ci(p.cam_torque_mean_nm, 3),
            fmt_ci(p.cam_torque_event_mean_nm, 3),
            fmt_ci(p.cam_drive_fmep_bar, 4),
        );
    }
    out.push_str("</table>\n");
}

/// The trend picture of a run: FMEP of every valid cycle and the rolling mean.
pub fn trend_picture(name: &str, points: &RunPoints) -> Result<Picture, CampaignError> {
    let cyc: Vec<(f64, f64, f64)> = points
        .results
        .iter()
        .filter(|r| r.valid)
        .filter_map(|r| r.fmep_bar.map(|f| (r.cycle as f64, f, 0.0)))
        .collect();
    let roll: Vec<(f64, f64, f64)> = points
        .results
        .iter()
        .filter_map(|r| {
            r.stats
                .as_ref()
                .map(|s| (r.cycle as f64, s.fmep_mean_bar, 0.0))
        })
        .collect();
    let fig = Lines {
        title: "FMEP over the cycles".into(),
        x_desc: "engine cycle".into(),
        y_desc: "FMEP (bar)".into(),
        series: vec![
            Series {
                label: "FMEP of the cycle".into(),
                points: cyc,
                markers: false,
            },
            Series {
                label: "rolling mean (friction.window_cycles)".into(),
                points: roll,
                markers: false,
            },
        ],
    };
    plot::render(name, &fig, (1000, 480))
}

/// Pressure over crank angle and the p–V loop of the averaged traces of one point or run.
pub fn trace_pictures(
    name: &str,
    what: &str,
    traces: &[MeanTrace],
) -> Result<Vec<Picture>, CampaignError> {
    type Points = Vec<(f64, f64, f64)>;
    let series = |f: &dyn Fn(&MeanTrace) -> Points| -> Vec<Series> {
        traces
            .iter()
            .map(|t| Series {
                label: format!("cylinder {} ({} traces)", t.cylinder, t.traces),
                points: f(t),
                markers: false,
            })
            .collect()
    };
    let p_theta = Lines {
        title: format!("Averaged cylinder pressure, {what}"),
        x_desc: "crank angle (deg, 0 = firing TDC)".into(),
        y_desc: "cylinder pressure (bar abs)".into(),
        series: series(&|t| {
            t.angle_deg
                .iter()
                .zip(&t.pressure_bar)
                .map(|(a, p)| (*a, *p, 0.0))
                .collect()
        }),
    };
    let p_v = Lines {
        title: format!("p–V loops, {what}"),
        x_desc: "cylinder volume (cm³)".into(),
        y_desc: "cylinder pressure (bar abs)".into(),
        series: series(&|t| {
            t.volume_cm3
                .iter()
                .zip(&t.pressure_bar)
                .map(|(v, p)| (*v, *p, 0.0))
                .collect()
        }),
    };
    let mut out = vec![
        plot::render(&format!("{name}-p-theta"), &p_theta, (960, 560))?,
        plot::render(&format!("{name}-p-v"), &p_v, (960, 560))?,
    ];
    let cams: Vec<&MeanTrace> = traces
        .iter()
        .filter(|t| !t.cam_torque_nm.is_empty())
        .collect();
    if !cams.is_empty() {
        let cam = Lines {
            title: format!("Averaged camshaft drive torque, {what}"),
            x_desc: "crank angle (deg, cylinder 1, 0 = firing TDC)".into(),
            y_desc: "camshaft torque (N m)".into(),
            series: cams
                .iter()
                .map(|t| Series {
                    label: format!("camshaft ({} traces)", t.traces),
                    points: t
                        .angle_deg
                        .iter()
                        .zip(&t.cam_torque_nm)
                        .map(|(a, c)| (*a, *c, 0.0))
                        .collect(),
                    markers: false,
                })
                .collect(),
        };
        out.push(plot::render(
            &format!("{name}-cam-torque"),
            &cam,
            (960, 560),
        )?);
    }
    Ok(out)
}

const STYLE: &str = "body{font-family:'DejaVu Sans',sans-serif;margin:2em;color:#222;max-width:1400px}\
h1{font-size:1.7em}h2{border-bottom:2px solid #1f77b4;padding-bottom:.2em;margin-top:2em}\
table{border-collapse:collapse;margin:.8em 0;font-size:.9em}caption{text-align:left;font-weight:bold;padding:.3em 0}\
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:left;vertical-align:top}th{background:#f3f6fa}\
figure{margin:1em 0}figure svg{max-width:100%;height:auto}figcaption{font-size:.85em;color:#555}\
pre{background:#f6f6f6;padding:.6em;overflow:auto}";

/// The report as one HTML document, and the pictures drawn for it (the trend and the traces;
/// the map's and the breakdown's come with the input).
pub fn html(input: &ReportInput) -> Result<(String, Vec<Picture>), CampaignError> {
    let mut o = String::new();
    let mut drawn = Vec::new();
    o.push_str("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>Friction campaign report</title><style>");
    o.push_str(STYLE);
    o.push_str("</style></head><body>\n<h1>Friction campaign report</h1>\n");
    let _ = writeln!(
        o,
        "<p>frictiond {} · {} run(s), {} operating point(s), {} map bin(s).</p>",
        env!("CARGO_PKG_VERSION"),
        input.runs.len(),
        input
            .runs
            .iter()
            .map(|r| r.points.points.len())
            .sum::<usize>(),
        input.map.len()
    );
    o.push_str("<nav><a href=\"#setup\">Setup</a> · <a href=\"#points\">Operating points</a> · <a href=\"#trend\">FMEP trend</a> · <a href=\"#traces\">Pressure traces</a> · <a href=\"#map\">Friction map</a> · <a href=\"#breakdown\">Breakdown</a></nav>\n");

    o.push_str("<section id=\"setup\"><h2>Setup</h2>\n");
    for (i, r) in input.runs.iter().enumerate() {
        let _ = writeln!(o, "<h3>Run {}</h3>", i + 1);
        setup(&mut o, r.scan);
    }
    o.push_str("</section>\n<section id=\"points\"><h2>Operating points</h2>\n");
    for (i, r) in input.runs.iter().enumerate() {
        let _ = writeln!(o, "<h3>Run {}</h3>", i + 1);
        points_table(&mut o, &r.points.points);
    }
    o.push_str("</section>\n<section id=\"trend\"><h2>FMEP trend</h2>\n");
    for (i, r) in input.runs.iter().enumerate() {
        let p = trend_picture(&format!("trend-run{}", i + 1), r.points)?;
        figure(&mut o, &p);
        drawn.push(p);
    }
    o.push_str(
        "</section>\n<section id=\"traces\"><h2>Averaged pressure traces and p–V loops</h2>\n",
    );
    for (i, r) in input.runs.iter().enumerate() {
        let _ = writeln!(o, "<h3>Run {}</h3>", i + 1);
        if r.scan.traces.is_empty() {
            o.push_str(
                "<p>The recording has no processed traces (<code>/results/trace</code>).</p>\n",
            );
            continue;
        }
        // Per operating point where there are points with traces, else the whole run.
        let mut groups: Vec<(String, String, Vec<&ProcessedTrace>)> = r
            .points
            .points
            .iter()
            .map(|p| {
                (
                    format!("run{}-point{}", i + 1, p.point),
                    format!(
                        "point {} (cycles {}–{})",
                        p.point, p.first_cycle, p.last_cycle
                    ),
                    r.scan
                        .traces
                        .iter()
                        .filter(|t| t.cycle >= p.first_cycle && t.cycle <= p.last_cycle)
                        .collect::<Vec<&ProcessedTrace>>(),
                )
            })
            .filter(|g| !g.2.is_empty())
            .collect();
        if groups.is_empty() {
            groups.push((
                format!("run{}-all", i + 1),
                "whole run".into(),
                r.scan.traces.iter().collect(),
            ));
        }
        for (name, what, ts) in groups {
            for p in trace_pictures(&name, &what, &mean_traces(&ts))? {
                figure(&mut o, &p);
                drawn.push(p);
            }
        }
    }
    o.push_str("</section>\n<section id=\"map\"><h2>Friction map</h2>\n");
    o.push_str("<p>Bins: speed to the nearest observed level (groups split at gaps over 50 rpm), load by peak cylinder pressure to the nearest observed level (gaps over 5 bar), oil temperature to the nearest 5 °C, unless levels were given. U is the expanded (k = 2) uncertainty.</p>\n");
    if input.map.is_empty() {
        o.push_str(
            "<p>No map: no operating point had speed, pmax, FMEP and an oil temperature.</p>\n",
        );
    } else {
        o.push_str("<table><tr><th>stage</th><th>oil (°C)</th><th>pmax (bar)</th><th>speed (rpm)</th><th>points</th><th>cycles</th><th>FMEP (bar)</th><th>95 % CI (bar)</th><th>U (bar)</th><th>friction torque (N m)</th></tr>");
        for r in input.map {
            let _ = write!(
                o,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.4}</td><td>{:.4}</td><td>{:.4}</td><td>{:.3}</td></tr>",
                esc(&r.stage),
                r.temperature_c,
                r.load_bar,
                r.speed_rpm,
                r.points,
                r.cycles,
                r.fmep_bar,
                r.fmep_ci95_bar,
                r.fmep_u_bar,
                r.friction_torque_nm
            );
        }
        o.push_str("</table>\n");
    }
    for s in input.map_skipped {
        let _ = writeln!(o, "<p>Left out: {}</p>", esc(s));
    }
    for p in input.map_pictures {
        figure(&mut o, p);
    }
    o.push_str("</section>\n<section id=\"breakdown\"><h2>Friction breakdown</h2>\n");
    match input.breakdown {
        None => o.push_str("<p>No breakdown: give <code>--full</code>, <code>--stage0</code>, <code>--bearings-full</code> and <code>--bearings-stage0</code>.</p>\n"),
        Some((b, pics)) => {
            o.push_str("<pre>FMEP_valve_train  = FMEP_stage0 − FMEP_bearing,sim(stage 0)\nFMEP_piston_group = FMEP_full − FMEP_valve_train − FMEP_bearing,sim(full)\nU combined in quadrature from the points' expanded uncertainties and the bearing tables'.</pre>\n");
            o.push_str("<table><tr><th>speed (rpm)</th><th>pmax (bar)</th><th>oil (°C)</th><th>FMEP full (bar)</th><th>FMEP stage 0 (bar)</th><th>bearings full, sim (bar)</th><th>bearings stage 0, sim (bar)</th><th>valve train (bar)</th><th>piston group (bar)</th></tr>");
            let f = |v: super::breakdown::ValueU| format!("{:.4} ± {:.4}", v.value, v.u);
            for r in &b.rows {
                let _ = write!(
                    o,
                    "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                    r.speed_rpm, r.pmax_bar, r.oil_temperature_c,
                    f(r.fmep_full), f(r.fmep_stage0), f(r.bearing_full), f(r.bearing_stage0),
                    f(r.valve_train), f(r.piston_group)
                );
            }
            o.push_str("</table>\n");
            for s in &b.unmatched {
                let _ = writeln!(o, "<p>Not split: {}</p>", esc(s));
            }
            for p in pics {
                figure(&mut o, p);
            }
        }
    }
    o.push_str("</section>\n</body></html>\n");
    Ok((o, drawn))
}
