#!/usr/bin/env python3
"""Reads `frictiond export` tables with DuckDB, independently of the Rust code.

usage: read_tables.py DIR

DIR holds cycles.csv, cycles.parquet, points.csv, points.parquet (from `frictiond export`),
results.jsonl and points.jsonl (from `frictiond replay --results --points` of the same
recording) and columns.json ({"cycles": [...], "points": [...]}, the expected column names).
Checks per table: the column names, the row count, and the values of a few columns against
the JSON objects. Exits 1 with every mismatch listed, 2 if duckdb is missing.
"""

import json
import math
import os
import sys

try:
    import duckdb
except ImportError:
    print("error: the Python duckdb package is missing: pip install duckdb", file=sys.stderr)
    sys.exit(2)


def load_jsonl(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def flat_cycle(r):
    """The JSON cycle flattened the way the tables are (a few columns)."""
    out = {
        "cycle": r["cycle"],
        "t_end_ns": r["t_end_ns"],
        "valid": r["valid"],
        "flags": "|".join(r["flags"]),
        "speed_rpm": r["speed_rpm"],
        "fmep_bar": r["fmep_bar"],
        "friction_torque_nm": r["friction_torque_nm"],
        "stats_fmep_ci95_bar": r["stats"]["fmep_ci95_bar"] if r["stats"] else None,
    }
    for c in r["cylinders"]:
        k = c["cylinder"]
        out[f"cyl{k}_imep_net_bar"] = c["imep_net_bar"]
        out[f"cyl{k}_pmax_bar"] = c["pmax_bar"]
        out[f"cyl{k}_valid"] = c["valid"]
    # A fired engine's tables carry its burn columns as well.
    if r.get("imep_net_cov_pct") is not None or any(
            c.get("heat_release_j") is not None for c in r["cylinders"]):
        out["imep_net_cov_pct"] = r["imep_net_cov_pct"]
        for c in r["cylinders"]:
            k = c["cylinder"]
            for name in ("mfb50_deg", "heat_release_j", "dpdtheta_max_bar_per_deg"):
                out[f"cyl{k}_{name}"] = c[name]
    for name, v in r["temperatures_c"].items():
        out[f"temp_{name}_c"] = v
    return out


def flat_point(p):
    out = {
        "point": p["point"],
        "trigger": p["trigger"],
        "label": p["label"],
        "first_cycle": p["first_cycle"],
        "last_cycle": p["last_cycle"],
        "cycles": p["cycles"],
        "fmep_uncertainty_bar": p["fmep_uncertainty_bar"],
    }
    for q in ("speed_rpm", "fmep_bar", "friction_torque_nm"):
        m = p[q]
        for s in ("mean", "std", "ci95", "n"):
            out[f"{q}_{s}"] = m[s] if m else None
    for name, m in p["temperatures_c"].items():
        out[f"temp_{name}_c_mean"] = m["mean"]
        out[f"temp_{name}_c_n"] = m["n"]
    return out


def same(got, want, from_csv):
    """Compares a table cell with a JSON value; CSV cells are text (empty: NULL)."""
    if from_csv:
        if want is None or want == "":
            return got is None or got == ""
        if isinstance(want, bool):
            return got == ("true" if want else "false")
        if isinstance(want, int):
            return got is not None and int(got) == want
        if isinstance(want, float):
            return got is not None and float(got) == want
        return got == want
    if want is None:
        return got is None
    if isinstance(want, float):
        return got is not None and (got == want or (math.isnan(got) and math.isnan(want)))
    return got == want


def check(con, path, expected_columns, rows, flatten, problems):
    from_csv = path.endswith(".csv")
    if from_csv:
        rel = con.execute(
            "SELECT * FROM read_csv(?, header = true, all_varchar = true)", [path]
        )
    else:
        rel = con.execute("SELECT * FROM read_parquet(?)", [path])
    names = [d[0] for d in rel.description]
    table = rel.fetchall()
    name = os.path.basename(path)
    if names != expected_columns:
        missing = [c for c in expected_columns if c not in names]
        extra = [c for c in names if c not in expected_columns]
        problems.append(f"{name}: columns differ (missing {missing}, extra {extra})")
        return
    if len(table) != len(rows):
        problems.append(f"{name}: {len(table)} rows, expected {len(rows)}")
        return
    checked = 0
    for i, (row, obj) in enumerate(zip(table, rows)):
        cells = dict(zip(names, row))
        for col, want in flatten(obj).items():
            if col not in cells:
                problems.append(f"{name}: no column {col}")
                continue
            checked += 1
            if not same(cells[col], want, from_csv):
                problems.append(f"{name} row {i} {col}: {cells[col]!r}, expected {want!r}")
                if len(problems) > 20:
                    return
    print(f"{name}: {len(names)} columns, {len(table)} rows, {checked} cells checked")


def main(argv):
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 1
    d = argv[1]
    with open(os.path.join(d, "columns.json")) as f:
        columns = json.load(f)
    results = load_jsonl(os.path.join(d, "results.jsonl"))
    points = load_jsonl(os.path.join(d, "points.jsonl"))
    con = duckdb.connect()
    problems = []
    for ext in ("csv", "parquet"):
        check(con, os.path.join(d, f"cycles.{ext}"), columns["cycles"], results, flat_cycle,
              problems)
        check(con, os.path.join(d, f"points.{ext}"), columns["points"], points, flat_point,
              problems)
    # The parquet types: integers stay integers, flags text, validity boolean.
    types = dict(con.execute(
        "SELECT column_name, column_type FROM (DESCRIBE SELECT * FROM read_parquet(?))",
        [os.path.join(d, "cycles.parquet")]).fetchall())
    for col, want in (("cycle", "BIGINT"), ("fmep_bar", "DOUBLE"), ("flags", "VARCHAR"),
                      ("valid", "BOOLEAN")):
        if types.get(col) != want:
            problems.append(f"cycles.parquet {col}: type {types.get(col)}, expected {want}")
    for p in problems:
        print(f"MISMATCH {p}", file=sys.stderr)
    print("all checks passed" if not problems else f"{len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
