#!/usr/bin/env python3
"""Reads `frictiond export` MDF4 files with asammdf, independently of the Rust code.

usage: read_mdf4.py DIR RECORDING.mcap

DIR holds cycles.mf4, points.mf4 and traces.mf4 (`frictiond export --cycles --points
--traces`), results.jsonl and points.jsonl (`frictiond replay --results --points` of the same
recording) and the recording (whose /results/trace messages, read with the PyPI `mcap`
package, are the traces the live core logged). Checks the header comment, the channel
groups, each channel's unit and comment, the master channels, and the values against the
JSON. Exits 1 with every mismatch listed, 2 if asammdf or mcap is missing.
"""

import json
import math
import os
import sys

try:
    import numpy as np
    from asammdf import MDF
    from mcap.reader import make_reader
except ImportError as e:
    print(f"error: {e}: pip install asammdf mcap", file=sys.stderr)
    sys.exit(2)

problems = []


def check(ok, what):
    if not ok:
        problems.append(what)


def load_jsonl(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def same(a, b, what, tol=0.0):
    """a float from the file against a JSON value (None: NaN in the file)."""
    if b is None:
        check(math.isnan(a), f"{what}: {a} where the JSON has null")
        return
    if isinstance(b, bool):
        b = int(b)
    check(abs(a - b) <= tol * max(1.0, abs(b)), f"{what}: {a!r} against {b!r}")


def channels(mdf, group):
    g = mdf.groups[group]
    return {c.name: c for c in g.channels}


def header_checks(mdf, name, what):
    check(mdf.version.startswith("4."), f"{name}: MDF version {mdf.version}")
    check(f"frictiond export: {what} of" in mdf.header.description,
          f"{name}: header text {mdf.header.description!r}")
    props = mdf.header._common_properties
    check("[engine]" in props.get("config.toml", ""), f"{name}: no config.toml property")
    check(props.get("engine_geometry.cylinders") == "4", f"{name}: cylinders {props.get('engine_geometry.cylinders')!r}")
    check("frictiond.software_version" in props, f"{name}: no frictiond.software_version property: {sorted(props)}")


def table(name, what, rows, flat, units):
    mdf = MDF(name)
    header_checks(mdf, os.path.basename(name), what)
    check(len(mdf.groups) == 1, f"{name}: {len(mdf.groups)} groups")
    cg = mdf.groups[0].channel_group
    check(cg.acq_name == what, f"{name}: group {cg.acq_name!r}")
    ch = channels(mdf, 0)
    for c, unit in units.items():
        check(c in ch, f"{name}: no channel {c}")
        if c in ch:
            check(ch[c].unit == unit, f"{name}: {c} unit {ch[c].unit!r}, expected {unit!r}")
            check(len(ch[c].comment) > 3, f"{name}: {c} has no comment")
    check(ch.get("time_s") is not None and ch["time_s"].channel_type == 2 and ch["time_s"].sync_type == 1,
          f"{name}: time_s is not the time master")
    t = mdf.get("time_s", group=0).samples
    check(len(t) == len(rows), f"{name}: {len(t)} rows, the JSON has {len(rows)}")
    for col, key in flat.items():
        s = mdf.get(col, group=0, ignore_invalidation_bits=True).samples.astype(float)
        for i, r in enumerate(rows[: len(s)]):
            same(s[i], key(r), f"{name} row {i} {col}", tol=0.0)
    for i, r in enumerate(rows[: len(t)]):
        same(t[i], r["t_end_ns"] * 1e-9, f"{name} row {i} time_s", tol=1e-15)
    return len(t)


def main(d, recording):
    results = load_jsonl(os.path.join(d, "results.jsonl"))
    points = load_jsonl(os.path.join(d, "points.jsonl"))
    cyl = lambda k: (lambda r: r["cylinders"][k]["pmax_bar"])
    n = table(os.path.join(d, "cycles.mf4"), "cycles", results,
              {"cycle": lambda r: r["cycle"], "t_end_ns": lambda r: r["t_end_ns"],
               "valid": lambda r: r["valid"], "speed_rpm": lambda r: r["speed_rpm"],
               "fmep_bar": lambda r: r["fmep_bar"], "imep_net_bar": lambda r: r["imep_net_bar"],
               "cyl2_pmax_bar": cyl(1),
               "temp_oil_supply_c": lambda r: r["temperatures_c"].get("oil_supply"),
               "stats_fmep_ci95_bar": lambda r: r["stats"]["fmep_ci95_bar"] if r["stats"] else None},
              {"fmep_bar": "bar", "speed_rpm": "rpm", "friction_torque_nm": "N m",
               "friction_power_kw": "kW", "temp_oil_supply_c": "°C", "t_end_ns": "ns",
               "time_s": "s", "cycle": ""})
    m = table(os.path.join(d, "points.mf4"), "operating points", points,
              {"point": lambda p: p["point"], "cycles": lambda p: p["cycles"],
               "fmep_bar_mean": lambda p: p["fmep_bar"]["mean"],
               "fmep_bar_ci95": lambda p: p["fmep_bar"]["ci95"],
               "speed_rpm_mean": lambda p: p["speed_rpm"]["mean"],
               "temp_oil_supply_c_mean": lambda p: p["temperatures_c"]["oil_supply"]["mean"]},
              {"fmep_bar_mean": "bar", "fmep_bar_ci95": "bar", "fmep_bar_n": "",
               "speed_rpm_mean": "rpm", "time_s": "s"})

    # The traces against those the live core logged into the recording.
    logged = {}
    with open(recording, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["/results/trace"]):
            t = json.loads(message.data)
            logged.setdefault(t["cylinder"], []).append(t)
    mdf = MDF(os.path.join(d, "traces.mf4"))
    header_checks(mdf, "traces.mf4", "processed pressure traces")
    check(len(mdf.groups) == len(logged) == 4, f"traces.mf4: {len(mdf.groups)} groups, {len(logged)} cylinders logged")
    first = min(t["cycle"] for ts in logged.values() for t in ts)
    traced = 0
    for gi, g in enumerate(mdf.groups):
        k = gi + 1
        ch = channels(mdf, gi)
        a = ch.get("crank_angle_deg")
        check(a is not None and a.channel_type == 2 and a.sync_type == 2 and a.unit == "deg",
              f"traces.mf4 group {gi}: crank_angle_deg is not the angle master in deg")
        check(g.channel_group.acq_name == f"cylinder {k}", f"traces.mf4 group {gi}: {g.channel_group.acq_name!r}")
        check(ch[f"p_cyl{k}_bar"].unit == "bar", f"traces.mf4 group {gi}: pressure unit")
        angle = mdf.get("crank_angle_deg", group=gi).samples
        cycle = mdf.get("cycle", group=gi).samples
        p = mdf.get(f"p_cyl{k}_bar", group=gi).samples
        v = mdf.get(f"v_cyl{k}_cm3", group=gi).samples
        want_p = np.concatenate([np.array(t["pressure_bar"], dtype=np.float32).astype(float) for t in logged[k]])
        want_v = np.concatenate([np.array(t["volume_cm3"], dtype=np.float32).astype(float) for t in logged[k]])
        want_a = np.concatenate([720.0 * (t["cycle"] - first) + t["angle_start_deg"]
                                 + np.arange(len(t["pressure_bar"])) * t["angle_step_deg"] for t in logged[k]])
        want_c = np.concatenate([np.full(len(t["pressure_bar"]), t["cycle"]) for t in logged[k]])
        check(len(p) == len(want_p), f"cylinder {k}: {len(p)} samples, {len(want_p)} logged")
        if len(p) == len(want_p):
            check(np.array_equal(p, want_p), f"cylinder {k}: pressure differs, max {np.max(np.abs(p - want_p))}")
            check(np.array_equal(v, want_v), f"cylinder {k}: volume differs")
            check(np.array_equal(cycle, want_c), f"cylinder {k}: cycle numbers differ")
            check(np.max(np.abs(angle - want_a)) < 1e-9, f"cylinder {k}: angles differ")
            check(np.all(np.diff(angle) > 0), f"cylinder {k}: the crank angle master is not increasing")
        traced += len(logged[k])
    print(f"cycles.mf4: {n} rows; points.mf4: {m} rows; traces.mf4: {traced} traces")
    if problems:
        for p in problems[:40]:
            print("mismatch:", p)
        print(f"{len(problems)} mismatches")
        sys.exit(1)
    print("all checks passed")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
