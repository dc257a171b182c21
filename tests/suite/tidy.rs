//! Room sizes of the pipeline core, as rust-analyzer's tidy tests keep them: no file of
//! `src/core/` over [`MAX_FILE_LINES`] lines (the orchestrator `mod.rs` over
//! [`MAX_ORCHESTRATOR_LINES`]) and no function there over [`MAX_FN_LINES`], so
//! that every stage stays small enough to read in one sitting. The reader below finds each
//! `fn` item and its body by matching braces outside comments, strings and character
//! literals; a test of its own checks it on a text whose answer is known. A last check keeps
//! the test build and the Python wheel on one feature set, so that CI compiles the library once.

use std::path::{Path, PathBuf};

const MAX_FILE_LINES: usize = 1000;
const MAX_FN_LINES: usize = 120;
/// `src/core/mod.rs` is the orchestrator a reader follows top to bottom.
const MAX_ORCHESTRATOR_LINES: usize = 400;

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The text with comments, string and character literals blanked (newlines kept), so that
/// braces and the word `fn` are only seen in code.
fn code_only(text: &str) -> String {
    let b: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    let blank = |c: char| if c == '\n' { '\n' } else { ' ' };
    while i < b.len() {
        let c = b[i];
        let next = b.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < b.len() && b[i] != '\n' {
                out.push(' ');
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            let mut depth = 0;
            while i < b.len() {
                if b[i] == '/' && b.get(i + 1) == Some(&'*') {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if b[i] == '*' && b.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    out.push(blank(b[i]));
                    i += 1;
                }
            }
        } else if c == 'r' && (next == Some('#') || next == Some('"')) && !ident_before(&b, i) {
            // A raw string: r"..." or r#"..."#.
            let mut j = i + 1;
            let mut hashes = 0;
            while b.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if b.get(j) != Some(&'"') {
                out.push(c);
                i += 1;
                continue;
            }
            j += 1;
            loop {
                if j >= b.len() {
                    break;
                }
                if b[j] == '"' && (0..hashes).all(|h| b.get(j + 1 + h) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                j += 1;
            }
            for &ch in &b[i..j.min(b.len())] {
                out.push(blank(ch));
            }
            i = j;
        } else if c == '"' {
            out.push(' ');
            i += 1;
            while i < b.len() && b[i] != '"' {
                if b[i] == '\\' {
                    out.push(' ');
                    i += 1;
                }
                if i < b.len() {
                    out.push(blank(b[i]));
                    i += 1;
                }
            }
            out.push(' ');
            i += 1;
        } else if c == '\'' {
            // A character literal ('x', '\n', '\u{..}') or a lifetime ('a).
            let close = if next == Some('\\') {
                (i + 2..b.len().min(i + 12)).find(|&j| b[j] == '\'')
            } else {
                (b.get(i + 2) == Some(&'\'')).then_some(i + 2)
            };
            match close {
                Some(j) => {
                    for _ in i..=j {
                        out.push(' ');
                    }
                    i = j + 1;
                }
                None => {
                    out.push(c);
                    i += 1;
                }
            }
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

fn ident_before(b: &[char], i: usize) -> bool {
    i > 0 && (b[i - 1].is_alphanumeric() || b[i - 1] == '_')
}

/// Every function with a body: (name, first line, number of lines from `fn` to its closing
/// brace), lines counted from 1.
fn functions(text: &str) -> Vec<(String, usize, usize)> {
    let code = code_only(text);
    let b: Vec<char> = code.chars().collect();
    let line_at = |pos: usize| 1 + b[..pos].iter().filter(|&&c| c == '\n').count();
    let mut found = Vec::new();
    let mut i = 0;
    while i + 2 < b.len() {
        let is_fn =
            b[i] == 'f' && b[i + 1] == 'n' && b[i + 2].is_whitespace() && !ident_before(&b, i);
        if !is_fn {
            i += 1;
            continue;
        }
        let mut j = i + 2;
        while j < b.len() && b[j].is_whitespace() {
            j += 1;
        }
        let name: String = b[j..]
            .iter()
            .take_while(|c| c.is_alphanumeric() || **c == '_')
            .collect();
        // The body opens at the first `{` outside parentheses and brackets; a `;` there
        // first means a declaration without a body (a trait's).
        let (mut depth, mut k) = (0i32, j);
        let mut open = None;
        while k < b.len() {
            match b[k] {
                '(' | '[' => depth += 1,
                ')' | ']' => depth -= 1,
                ';' if depth == 0 => break,
                '{' if depth == 0 => {
                    open = Some(k);
                    break;
                }
                _ => {}
            }
            k += 1;
        }
        let Some(open) = open else {
            i = k;
            continue;
        };
        let mut level = 0;
        let mut close = open;
        for (m, &c) in b.iter().enumerate().skip(open) {
            if c == '{' {
                level += 1;
            } else if c == '}' {
                level -= 1;
                if level == 0 {
                    close = m;
                    break;
                }
            }
        }
        let first = line_at(i);
        found.push((name, first, line_at(close) - first + 1));
        // Nested functions are measured too: go on inside the body.
        i = open + 1;
    }
    found
}

fn core_files() -> Vec<PathBuf> {
    let mut files = Vec::new();
    rust_files(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src/core"),
        &mut files,
    );
    files.sort();
    files
}

#[test]
fn no_core_file_or_function_is_oversized() {
    let mut problems = Vec::new();
    let files = core_files();
    assert!(files.len() > 10, "src/core/ read as {} files", files.len());
    for path in &files {
        let text = std::fs::read_to_string(path).unwrap();
        let rel = path
            .strip_prefix(env!("CARGO_MANIFEST_DIR"))
            .unwrap()
            .display()
            .to_string();
        let lines = text.lines().count();
        if rel.ends_with("src/core/mod.rs") && lines > MAX_ORCHESTRATOR_LINES {
            problems.push(format!(
                "{rel}: {lines} lines (the orchestrator: at most {MAX_ORCHESTRATOR_LINES})"
            ));
        }
        if lines > MAX_FILE_LINES {
            problems.push(format!("{rel}: {lines} lines (at most {MAX_FILE_LINES})"));
        }
        for (name, line, len) in functions(&text) {
            if len > MAX_FN_LINES {
                problems.push(format!(
                    "{rel}:{line}: fn {name} has {len} lines (at most {MAX_FN_LINES})"
                ));
            }
        }
    }
    assert!(
        problems.is_empty(),
        "oversized rooms:\n  {}",
        problems.join("\n  ")
    );
}

#[test]
fn the_function_reader_measures_a_known_text() {
    let text = r##"
/// fn not_this() {
fn one() {
    let s = "}{ fn two() {";
    let c = '}';
    let r = r#"fn three() { "#;
}

pub(crate) fn generic<'a, T: Fn(u8) -> u8>(x: &'a [T]) -> Vec<u8>
where
    T: Copy,
{
    fn inner() {}
    /* } fn hidden() { */
    vec![]
}

trait Tr {
    fn declared(&self);
}
"##;
    let got = functions(text);
    assert_eq!(
        got,
        vec![
            ("one".to_string(), 3, 5),
            ("generic".to_string(), 9, 8),
            ("inner".to_string(), 13, 1),
        ]
    );
}

/// Each shared crate's features in `cargo tree` of `package` over the given edges.
fn features(package: &str, edges: &str) -> std::collections::BTreeMap<String, Vec<String>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let o = std::process::Command::new(cargo)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["tree", "--locked", "--prefix", "none", "-p", package, "-e"])
        .arg(format!("{edges},features"))
        .output()
        .expect("cargo tree runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut out: std::collections::BTreeMap<String, Vec<String>> = Default::default();
    for line in String::from_utf8(o.stdout).unwrap().lines() {
        let line = line.trim_end_matches(" (*)");
        let name = line.split(' ').next().unwrap_or("").to_string();
        let entry = out.entry(name).or_default();
        if let Some(f) = line.split(" feature \"").nth(1) {
            let f = f.trim_end_matches('"').to_string();
            if !entry.contains(&f) {
                entry.push(f);
            }
        }
    }
    for v in out.values_mut() {
        v.sort();
    }
    out
}

/// The library is compiled once in CI: the test build (with the dev-dependencies) and the
/// Python wheel (`bindings/`, without them) must ask for the same features of every crate
/// they share, or the wheel compiles tokio, arrow and the library again (four minutes here).
/// `Cargo.toml`'s dev-dependencies and `bindings/Cargo.toml` carry what each side lacks.
#[test]
fn the_test_build_and_the_python_wheel_share_one_feature_set() {
    let tests = features("frictiond", "normal,build,dev");
    let wheel = features("frictiond-python", "normal,build");
    let mut differ = Vec::new();
    for (name, f) in &wheel {
        // The root package's implicit `default` is no feature of its own build.
        if name == "frictiond" {
            continue;
        }
        if let Some(g) = tests.get(name) {
            if f != g {
                differ.push(format!("{name}: the wheel {f:?}, the tests {g:?}"));
            }
        }
    }
    println!(
        "{} crates shared by the test build and the wheel, {} with other features",
        wheel.keys().filter(|k| tests.contains_key(*k)).count(),
        differ.len()
    );
    assert!(differ.is_empty(), "{}", differ.join("\n"));
}
