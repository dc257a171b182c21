//! The layer order of `src/`, read from its `crate::` paths (test modules left out), as in
//! rust-analyzer's tidy tests: no module imports one of a higher layer, and the top-level
//! modules form no cycle.
//!
//! Bottom to top: the data contracts and leaf types (records, results, the sequenced record,
//! shutdown, control commands); the core; the components (simulator, sources, sinks, recorder,
//! systemd, the run status); config, the assembly layer; the drivers (daemon, the in-process
//! simulated run, replay); campaigns. The binary (`src/bin/`) sits above them all and is not
//! read; every other top-level module must have a layer. [`KNOWN`] lists the imports that
//! still point up or close a cycle, file by file: the renovation removes them, and the test
//! fails when one is gone but still listed, so the list only shrinks.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Each top-level module and its layer (0 at the bottom).
const LAYERS: &[(&str, u8)] = &[
    ("record", 0),
    ("result", 0),
    ("sequencer", 0),
    ("shutdown", 0),
    ("control", 0),
    ("cpus", 0),
    ("can_codec", 1),
    ("core", 2),
    ("sim", 3),
    ("sources", 3),
    ("sinks", 3),
    ("recording", 3),
    ("systemd", 3),
    ("status", 3),
    ("pipeline", 3),
    ("config", 4),
    ("daemon", 5),
    ("simulated", 5),
    ("replay", 5),
    ("analyze", 5),
    ("campaign", 6),
];

/// The imports that still break the order: (file, the module it imports).
const KNOWN: &[(&str, &str)] = &[];

fn layer(module: &str) -> Option<u8> {
    LAYERS.iter().find(|(m, _)| *m == module).map(|(_, l)| *l)
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            if p.file_name().is_some_and(|n| n != "bin") {
                rust_files(&p, out);
            }
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Files that hold only tests: declared as `#[cfg(test)] mod name;` by their parent.
fn test_files(files: &[PathBuf]) -> BTreeSet<PathBuf> {
    let mut out = BTreeSet::new();
    for f in files {
        let text = std::fs::read_to_string(f).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        for (i, l) in lines.iter().enumerate() {
            if !l.trim_start().starts_with("#[cfg(test)]") {
                continue;
            }
            let Some(next) = lines.get(i + 1) else {
                continue;
            };
            let Some(name) = next
                .trim()
                .strip_prefix("mod ")
                .and_then(|n| n.strip_suffix(';'))
            else {
                continue;
            };
            let dir = f.parent().unwrap();
            let stem = f.file_stem().unwrap().to_str().unwrap();
            let sub = if stem == "mod" {
                dir.to_path_buf()
            } else {
                dir.join(stem)
            };
            for c in [
                dir.join(format!("{name}.rs")),
                sub.join(format!("{name}.rs")),
            ] {
                out.insert(c);
            }
        }
    }
    out
}

/// The top-level modules a text names through `crate::`, with the line (from 1) of each:
/// `crate::a::…` and `crate::{a, b::{c, d}}`, a group over several lines included. Line
/// comments are left out.
fn imported(text: &str) -> Vec<(usize, String)> {
    let code: String = text
        .lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n");
    let ident = |s: &str| -> String {
        s.trim_start()
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect()
    };
    let line_at = |at: usize| code[..at].matches('\n').count() + 1;
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(found) = code[from..].find("crate::") {
        let start = from + found + "crate::".len();
        from = start;
        let rest = &code[start..];
        let Some(group) = rest.strip_prefix('{') else {
            out.push((line_at(start), ident(rest)));
            continue;
        };
        // The names at depth 0 of the group, each after `{` or a comma.
        let mut depth = 0;
        let mut take = true;
        for (i, ch) in group.char_indices() {
            match ch {
                '{' => depth += 1,
                '}' if depth == 0 => break,
                '}' => depth -= 1,
                ',' if depth == 0 => take = true,
                c if take && depth == 0 && !c.is_whitespace() => {
                    let name = ident(&group[i..]);
                    if !name.is_empty() {
                        out.push((line_at(start + 1 + i), name));
                    }
                    take = false;
                }
                _ => {}
            }
        }
    }
    out
}

/// Every import of another top-level module: (file, line number, imported module).
fn imports(src: &Path) -> Vec<(String, usize, String)> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    let tests = test_files(&files);
    let root = src.parent().unwrap();
    let mut out = Vec::new();
    for f in files.iter().filter(|f| !tests.contains(*f)) {
        let rel = f.strip_prefix(root).unwrap().to_str().unwrap().to_string();
        let top = rel
            .trim_start_matches("src/")
            .split('/')
            .next()
            .unwrap()
            .trim_end_matches(".rs")
            .to_string();
        if top == "lib" {
            continue;
        }
        assert!(
            layer(&top).is_some(),
            "{rel}: the top-level module `{top}` is in no layer; add it to LAYERS"
        );
        let text = std::fs::read_to_string(f).unwrap();
        // An inline test module ends what this file contributes.
        let lines: Vec<&str> = text.lines().collect();
        let end = (0..lines.len())
            .find(|&i| {
                lines[i].trim_start().starts_with("#[cfg(test)]")
                    && lines.get(i + 1).is_some_and(|n| {
                        n.trim_start().starts_with("mod ") && n.trim_end().ends_with('{')
                    })
            })
            .unwrap_or(lines.len());
        for (line, m) in imported(&lines[..end].join("\n")) {
            if m != top && layer(&m).is_some() {
                out.push((rel.clone(), line, m));
            }
        }
    }
    out
}

fn top_of(file: &str) -> &str {
    file.trim_start_matches("src/")
        .split('/')
        .next()
        .unwrap()
        .trim_end_matches(".rs")
}

/// The edges that close a cycle within one layer: those from a module to one of its own layer
/// that reaches it back. (Any other cycle needs an upward edge, which is reported as such.)
fn cycle_edges(all: &BTreeSet<(String, String)>) -> BTreeSet<(String, String)> {
    let edges: BTreeSet<(String, String)> = all
        .iter()
        .filter(|(a, b)| layer(a) == layer(b))
        .cloned()
        .collect();
    let reaches = |from: &str, to: &str| {
        let mut seen = BTreeSet::new();
        let mut stack = vec![from.to_string()];
        while let Some(m) = stack.pop() {
            if m == to {
                return true;
            }
            if seen.insert(m.clone()) {
                stack.extend(
                    edges
                        .iter()
                        .filter(|(a, _)| *a == m)
                        .map(|(_, b)| b.clone()),
                );
            }
        }
        false
    };
    edges
        .iter()
        .filter(|(a, b)| reaches(b, a))
        .cloned()
        .collect::<BTreeSet<_>>()
}

#[test]
fn imports_point_down_the_layers_and_close_no_cycle() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let all = imports(&src);
    let edges: BTreeSet<(String, String)> = all
        .iter()
        .map(|(f, _, m)| (top_of(f).to_string(), m.clone()))
        .collect();
    let cyclic = cycle_edges(&edges);
    // Per file and imported module: the first line, and whether it breaks the order.
    let mut breaking: BTreeMap<(String, String), (usize, &str)> = BTreeMap::new();
    for (f, line, m) in &all {
        let from = top_of(f);
        let why = if layer(m) > layer(from) {
            "points up a layer"
        } else if cyclic.contains(&(from.to_string(), m.clone())) {
            "closes a cycle"
        } else {
            continue;
        };
        breaking
            .entry((f.clone(), m.clone()))
            .or_insert((*line, why));
    }
    let known: BTreeSet<(String, String)> = KNOWN
        .iter()
        .map(|(f, m)| (f.to_string(), m.to_string()))
        .collect();
    let mut problems = Vec::new();
    for ((f, m), (line, why)) in &breaking {
        if !known.contains(&(f.clone(), m.clone())) {
            problems.push(format!(
                "{f}:{line}: imports crate::{m}, which {why} ({} is layer {}, {m} layer {})",
                top_of(f),
                layer(top_of(f)).unwrap(),
                layer(m).unwrap()
            ));
        }
    }
    for (f, m) in &known {
        if !breaking.contains_key(&(f.clone(), m.clone())) {
            problems.push(format!(
                "{f} no longer breaks the order by importing crate::{m}: remove it from KNOWN"
            ));
        }
    }
    eprintln!(
        "{} imports between top-level modules, {} edges; {} known breaks left in {} files",
        all.len(),
        edges.len(),
        known.len(),
        known.iter().map(|(f, _)| f).collect::<BTreeSet<_>>().len()
    );
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn the_import_reader_sees_paths_and_groups() {
    let names = |text: &str| -> Vec<(usize, String)> { imported(text) };
    let n = |v: &[(usize, &str)]| -> Vec<(usize, String)> {
        v.iter().map(|(l, m)| (*l, m.to_string())).collect()
    };
    assert_eq!(names("use crate::config::Config;"), n(&[(1, "config")]));
    assert_eq!(
        names("use crate::{core::Core, result::{CycleResult, Flag}, sim};"),
        n(&[(1, "core"), (1, "result"), (1, "sim")])
    );
    assert_eq!(
        names("use std::io;\nuse crate::{\n    daemon::Shutdown,\n    live,\n};"),
        n(&[(3, "daemon"), (4, "live")])
    );
    assert_eq!(
        names("    let x = crate::sim::run(&crate::config::X); // crate::live"),
        n(&[(1, "sim"), (1, "config")])
    );
}
