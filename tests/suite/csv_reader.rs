//! Tests of the CSV trace reader on the real Yanmar recording and on synthetic files in every
//! supported dialect.

use std::path::Path;

use frictiond::sources::csv::{parse, parse_bytes, read_file, Layout, Traces};
use proptest::prelude::*;

const YANMAR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/data/yanmar-l100v-fired-1800rpm-18nm.txt"
);

fn yanmar() -> Traces {
    assert!(
        Path::new(YANMAR).is_file(),
        "the shared test recording {YANMAR} is missing; these tests need it"
    );
    read_file(Path::new(YANMAR), Layout::Wide)
        .unwrap_or_else(|e| panic!("cannot read the Yanmar recording: {e}"))
}

fn close(a: f64, b: f64, tolerance: f64) -> bool {
    (a - b).abs() <= tolerance
}

#[test]
fn yanmar_shape_and_angle_grid() {
    let t = yanmar();
    assert_eq!(t.path, Path::new(YANMAR));
    assert_eq!(t.columns, vec!["pressure".to_string()]);
    assert_eq!(t.cycles.len(), 60);
    assert_eq!(t.angles_deg.len(), 3600);
    assert_eq!(t.angles_deg[0], -180.0);
    assert_eq!(t.angles_deg[3599], 539.8);
    assert!(close(t.step_deg, 0.2, 1e-12), "step {}", t.step_deg);
    for (i, cycle) in t.cycles.iter().enumerate() {
        assert_eq!(cycle.number, i as u64 + 1);
        assert_eq!(cycle.line, 1);
        assert_eq!(cycle.data.len(), 1);
        assert_eq!(cycle.data[0].len(), 3600);
    }
}

#[test]
fn yanmar_values_match_awk() {
    let t = yanmar();
    // Row 1 is the same pegged value in every cycle.
    for cycle in &t.cycles {
        assert_eq!(cycle.data[0][0], 0.969240);
    }
    // Cells read with awk -F'\t': line 1000 (19.8 deg) columns 2, 31 and 61; line 2417
    // (303.2 deg) columns 18 and 47; the largest value, 66.600350 at line 943, column 42.
    let p = |column: usize, line: usize| t.cycles[column - 2].data[0][line - 1];
    assert_eq!(t.angles_deg[999], 19.8);
    assert_eq!(p(2, 1000), 48.143310);
    assert_eq!(p(31, 1000), 47.410900);
    assert_eq!(p(61, 1000), 48.857420);
    assert_eq!(t.angles_deg[2416], 303.2);
    assert_eq!(p(18, 2417), 1.176760);
    assert_eq!(p(47, 2417), 0.688470);
    let max = t
        .cycles
        .iter()
        .flat_map(|c| c.data[0].iter().copied())
        .fold(f64::MIN, f64::max);
    assert_eq!(max, 66.600350);
    assert_eq!(p(42, 943), max);
    // The sum of all pressures, by awk: 1394349.602510.
    let sum: f64 = t.cycles.iter().flat_map(|c| c.data[0].iter()).sum();
    assert!(close(sum, 1394349.602510, 1e-5), "sum {sum}");
}

/// Rewrites the Yanmar file in another dialect and checks that it reads the same.
fn yanmar_as(transform: impl Fn(&str) -> String) {
    let original = std::fs::read_to_string(YANMAR).expect("the shared Yanmar recording");
    let reference = yanmar();
    let text = transform(&original);
    let t = parse(&text, Path::new("rewritten.csv"), Layout::Wide)
        .unwrap_or_else(|e| panic!("rewritten file: {e}"));
    assert_eq!(t.angles_deg, reference.angles_deg);
    assert_eq!(t.cycles.len(), reference.cycles.len());
    for (a, b) in t.cycles.iter().zip(&reference.cycles) {
        assert_eq!(a.data, b.data);
    }
}

#[test]
fn yanmar_with_semicolons_decimal_commas_crlf_and_bom() {
    yanmar_as(|text| {
        let body = text
            .replace('.', ",")
            .replace('\t', ";")
            .replace('\n', "\r\n");
        format!("\u{feff}{body}\r\n\r\n")
    });
}

#[test]
fn yanmar_with_commas_header_and_no_trailing_separator() {
    yanmar_as(|text| {
        let mut out = String::from("angle_deg");
        for i in 1..=60 {
            out.push_str(&format!(",cycle {i}"));
        }
        out.push('\n');
        for line in text.lines() {
            out.push_str(&line.trim_end_matches('\t').replace('\t', ","));
            out.push('\n');
        }
        out
    });
}

fn read_wide(text: &str) -> Traces {
    parse(text, Path::new("t.csv"), Layout::Wide).unwrap_or_else(|e| panic!("{e}"))
}

/// Checks the small wide file used by the dialect tests: 3 rows, 2 cycles.
fn check_small(t: &Traces) {
    assert_eq!(t.angles_deg, vec![-1.0, -0.5, 0.0]);
    assert_eq!(t.step_deg, 0.5);
    assert_eq!(t.cycles.len(), 2);
    assert_eq!(t.cycles[0].number, 1);
    assert_eq!(t.cycles[1].number, 2);
    assert_eq!(t.cycles[0].data, vec![vec![1.0, 1.5, 2.25]]);
    assert_eq!(t.cycles[1].data, vec![vec![10.0, 11.0, 12.5]]);
}

#[test]
fn wide_comma() {
    check_small(&read_wide("-1,1,10\n-0.5,1.5,11\n0,2.25,12.5\n"));
}

#[test]
fn wide_semicolon_with_decimal_comma() {
    check_small(&read_wide("-1;1;10\n-0,5;1,5;11\n0;2,25;12,5\n"));
}

#[test]
fn wide_tab_with_decimal_comma() {
    check_small(&read_wide("-1\t1\t10\n-0,5\t1,5\t11\n0\t2,25\t12,5\n"));
}

#[test]
fn wide_crlf_and_blank_lines_at_the_end() {
    check_small(&read_wide(
        "-1,1,10\r\n-0.5,1.5,11\r\n0,2.25,12.5\r\n\r\n \r\n\n",
    ));
}

#[test]
fn wide_header() {
    let t = read_wide("\"angle [deg]\";\"p1\";\"p2\"\n-1;1;10\n-0,5;1,5;11\n0;2,25;12,5\n");
    check_small(&t);
    assert_eq!(t.cycles[0].line, 2);
}

#[test]
fn wide_trailing_separators() {
    check_small(&read_wide("-1\t1\t10\t\n-0.5\t1.5\t11\t\n0\t2.25\t12.5\t"));
    check_small(&read_wide(
        "a;b;c;;\n-1;1;10;;\n-0,5;1,5;11;\n0;2,25;12,5\n",
    ));
}

#[test]
fn wide_bom_and_spaces_around_cells() {
    check_small(&read_wide(
        "\u{feff}-1, 1, 10\n -0.5 , 1.5 ,11\n0,2.25, 12.5 \n",
    ));
}

#[test]
fn wide_special_values_are_floats_not_errors() {
    let t = read_wide("0\tnan\tinf\n1\tNaN\t-inf\n2\t1\t2\n");
    assert!(t.cycles[0].data[0][0].is_nan());
    assert!(t.cycles[0].data[0][1].is_nan());
    assert_eq!(t.cycles[1].data[0][0], f64::INFINITY);
    assert_eq!(t.cycles[1].data[0][1], f64::NEG_INFINITY);
}

#[test]
fn long_two_cylinders_and_torque() {
    let mut text = String::from("cycle,angle_deg,p_cyl1,p_cyl2,torque_nm\r\n");
    for cycle in [3, 4, 6] {
        for row in 0..4 {
            let angle = -360.0 + 0.5 * row as f64;
            let p1 = cycle as f64 + row as f64 / 10.0;
            let p2 = p1 * 2.0;
            let torque = -(cycle as f64);
            text.push_str(&format!("{cycle},{angle:.1},{p1},{p2},{torque}\r\n"));
        }
    }
    let t = parse(&text, Path::new("long.csv"), Layout::Long).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(t.columns, vec!["p_cyl1", "p_cyl2", "torque_nm"]);
    assert_eq!(t.angles_deg, vec![-360.0, -359.5, -359.0, -358.5]);
    assert_eq!(t.step_deg, 0.5);
    let numbers: Vec<u64> = t.cycles.iter().map(|c| c.number).collect();
    assert_eq!(numbers, vec![3, 4, 6]);
    let lines: Vec<usize> = t.cycles.iter().map(|c| c.line).collect();
    assert_eq!(lines, vec![2, 6, 10]);
    let c4 = &t.cycles[1];
    assert_eq!(
        c4.data[t.column_index("p_cyl1").unwrap()],
        vec![4.0, 4.1, 4.2, 4.3]
    );
    assert_eq!(
        c4.data[t.column_index("p_cyl2").unwrap()],
        vec![8.0, 8.2, 8.4, 8.6]
    );
    assert_eq!(c4.data[t.column_index("torque_nm").unwrap()], vec![-4.0; 4]);
}

#[test]
fn long_semicolon_with_decimal_comma() {
    let text = "cycle;angle_deg;p\n1;0;1,5\n1;0,5;2,5\n1;1;3,5\n";
    let t = parse(text, Path::new("long.csv"), Layout::Long).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(t.angles_deg, vec![0.0, 0.5, 1.0]);
    assert_eq!(t.cycles[0].data, vec![vec![1.5, 2.5, 3.5]]);
}

#[test]
fn errors_name_the_path_given() {
    let e = parse("0\t1\n", Path::new("dir/trace.txt"), Layout::Wide).unwrap_err();
    assert_eq!(
        e.to_string(),
        "dir/trace.txt:1: only 1 data row(s) per cycle, need at least 3"
    );
}

/// Writes a wide file in the given dialect.
fn write_wide(
    angles: &[String],
    cycles: &[Vec<String>],
    sep: char,
    crlf: bool,
    trailing: bool,
    header: bool,
) -> String {
    let end = if crlf { "\r\n" } else { "\n" };
    let mut out = String::new();
    if header {
        out.push_str("angle");
        for i in 0..cycles.len() {
            out.push_str(&format!("{sep}c{i}"));
        }
        out.push_str(end);
    }
    for (i, angle) in angles.iter().enumerate() {
        out.push_str(angle);
        for cycle in cycles {
            out.push(sep);
            out.push_str(&cycle[i]);
        }
        if trailing {
            out.push(sep);
        }
        out.push_str(end);
    }
    out
}

proptest! {
    #[test]
    fn wide_files_round_trip(
        rows in 3usize..40,
        ncycles in 1usize..6,
        start in -720i32..720,
        step_tenths in 1u32..50,
        seed in proptest::collection::vec(-1e4f64..1e4, 240),
        decimals in 0usize..9,
        sep in prop_oneof![Just('\t'), Just(';'), Just(',')],
        crlf in any::<bool>(),
        trailing in any::<bool>(),
        header in any::<bool>(),
        bom in any::<bool>(),
    ) {
        let angles: Vec<String> = (0..rows)
            .map(|i| format!("{:.1}", start as f64 + (i as u32 * step_tenths) as f64 / 10.0))
            .collect();
        let cycles: Vec<Vec<String>> = (0..ncycles)
            .map(|c| {
                (0..rows)
                    .map(|i| format!("{:.decimals$}", seed[(c * 40 + i) % seed.len()]))
                    .collect()
            })
            .collect();
        let mut text = write_wide(&angles, &cycles, sep, crlf, trailing, header);
        if bom {
            text.insert(0, '\u{feff}');
        }
        let t = parse_bytes(text.as_bytes(), Path::new("p.csv"), Layout::Wide)
            .map_err(|e| TestCaseError::fail(format!("{e}\n{text}")))?;
        let expected: Vec<f64> = angles.iter().map(|a| a.parse().unwrap()).collect();
        prop_assert_eq!(&t.angles_deg, &expected);
        prop_assert_eq!(t.cycles.len(), ncycles);
        for (cycle, cells) in t.cycles.iter().zip(&cycles) {
            let values: Vec<f64> = cells.iter().map(|v| v.parse().unwrap()).collect();
            prop_assert_eq!(&cycle.data[0], &values);
            prop_assert_eq!(cycle.line, 1 + usize::from(header));
        }
    }
}
