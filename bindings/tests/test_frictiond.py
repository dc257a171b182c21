"""The Python package against the command line: every function, the same numbers as the CLI
(every field of every cycle), the exceptions and their texts, the GIL released."""

import json
import shutil
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
import polars as pl
import pyarrow as pa
import pytest
from mcap.reader import make_reader

import frictiond
from conftest import ROOT, cli_status, run_cli

DEMO = ROOT / "config" / "demo.toml"


def jsonl(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line]


def assert_same_rows(table: pa.Table, expected: list):
    """Every field of every row equal, exactly; a key the JSON leaves out is a null."""
    rows = table.to_pylist()
    assert len(rows) == len(expected), f"{len(rows)} rows, the CLI gave {len(expected)}"
    assert len(rows) > 0
    for i, (got, want) in enumerate(zip(rows, expected)):
        for key in set(got) | set(want):
            assert got.get(key) == want.get(key), f"row {i} field {key}: {got.get(key)!r} != {want.get(key)!r}"


# --- replay ---------------------------------------------------------------------------------


def test_replay_equals_the_cli_field_for_field(recording, tmp_path):
    run_cli("replay", recording, "--results", tmp_path / "r.jsonl")
    table = frictiond.replay(recording)
    assert table.num_rows == 167
    assert table.schema.names[:3] == ["cycle", "t_end_ns", "speed_rpm"], "JSON field order kept"
    assert_same_rows(table, jsonl(tmp_path / "r.jsonl"))


def test_replay_with_overrides_equals_the_cli_with_set(recording, tmp_path):
    run_cli(
        "replay", recording, "--set", "tdc.offset_deg=1.13", "--set", "filter.pressure.cutoff_hz=3000.0",
        "--results", tmp_path / "r.jsonl",
    )
    table = frictiond.replay(recording, overrides={"tdc.offset_deg": 1.13, "filter.pressure.cutoff_hz": 3000.0})
    assert_same_rows(table, jsonl(tmp_path / "r.jsonl"))
    # The override changed the numbers (it is applied, not ignored).
    plain = frictiond.replay(recording)
    assert plain.column("fmep_bar").to_pylist() != table.column("fmep_bar").to_pylist()


def demo_dict() -> dict:
    config = tomllib.loads(DEMO.read_text())
    # The DBC file is named relative to the config file's folder; a dict takes it as given
    # (relative to the working folder).
    config["can"]["dbc_files"] = [str(ROOT / "config" / f) for f in config["can"]["dbc_files"]]
    return config


def test_replay_with_a_config_dict_equals_the_file(recording):
    config = demo_dict()
    assert frictiond.replay(recording, config=config).equals(frictiond.replay(recording, config=DEMO))


def test_results_read_in_polars_pandas_and_flattened(recording):
    table = frictiond.replay(recording)
    df = pl.from_arrow(table)
    assert df.height == table.num_rows
    assert df["fmep_bar"].to_list() == table.column("fmep_bar").to_pylist()
    pdf = table.to_pandas()
    assert len(pdf) == table.num_rows
    flat = table.flatten()
    assert "stats.fmep_mean_bar" in flat.schema.names
    exploded = pl.from_arrow(table.select(["cycle", "cylinders"])).explode("cylinders").unnest("cylinders")
    assert exploded.height == 4 * table.num_rows
    assert set(exploded["cylinder"].to_list()) == {1, 2, 3, 4}


# --- analyze --------------------------------------------------------------------------------


def test_analyze_equals_the_cli_field_for_field(yanmar, tmp_path):
    trace, config = yanmar
    run_cli("analyze", "--config", config, "--csv", trace, "--results", tmp_path / "a.jsonl")
    table = frictiond.analyze(trace, config)
    assert table.num_rows == 60
    assert_same_rows(table, jsonl(tmp_path / "a.jsonl"))
    # A dict of the same file gives the same table.
    assert frictiond.analyze(trace, tomllib.loads(config.read_text())).equals(table)


def test_analyze_with_overrides_and_notes(yanmar, tmp_path):
    trace, config = yanmar
    run_cli(
        "analyze", "--config", config, "--csv", trace, "--set", "pegging.method=\"polytropic\"",
        "--results", tmp_path / "a.jsonl",
    )
    table = frictiond.analyze(trace, config, {"pegging.method": "polytropic"})
    assert_same_rows(table, jsonl(tmp_path / "a.jsonl"))
    notes = json.loads(table.schema.metadata[b"frictiond.notes"])
    assert isinstance(notes, list)


@pytest.fixture(scope="session")
def raw_daq(tmp_path_factory):
    """A lab's raw data: time-sampled pressure, torque and the encoder's own A/Z signals at
    50 kHz as MDF4 and CSV, from the raw-signal model (tests/rawsig), with its config."""
    out = tmp_path_factory.mktemp("rawsig")
    subprocess.run(
        [sys.executable, str(ROOT / "tests" / "rawsig" / "make_raw.py"), "--out", str(out), "--case", "m1200-50k"],
        check=True, capture_output=True,
    )
    return out


@pytest.mark.parametrize("files", [["m1200-50k.mf4"], ["m1200-50k.mf4", "m1200-50k-can.mf4"], ["m1200-50k.csv"]])
def test_analyze_of_time_sampled_daq_files_equals_the_cli(raw_daq, files, tmp_path):
    config = raw_daq / "m1200-50k.toml"
    flag = "--csv" if files[0].endswith(".csv") else "--mdf4"
    args = [a for f in files for a in (flag, raw_daq / f)]
    run_cli("analyze", "--config", config, *args, "--results", tmp_path / "a.jsonl")
    table = frictiond.analyze([raw_daq / f for f in files], config)
    assert table.num_rows == 9
    assert_same_rows(table, jsonl(tmp_path / "a.jsonl"))


# --- traces and points ----------------------------------------------------------------------


def test_traces_equal_those_the_live_run_logged(recording):
    """The recording's /results/trace messages, read with the PyPI mcap package."""
    logged = {}
    with open(recording, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["/results/trace"]):
            t = json.loads(message.data)
            logged[(t["cycle"], t["cylinder"])] = t
    assert logged, "the demo recording logs traces"
    cycles = sorted({c for c, k in logged if k == 2})[:5]
    tr = frictiond.traces(recording, cylinder=2, cycles=cycles)
    assert list(tr.cycles) == cycles
    assert tr.pressure_bar.shape == (len(cycles), len(tr.angle_deg))
    for i, c in enumerate(cycles):
        t = logged[(c, 2)]
        assert tr.angle_deg[0] == pytest.approx(t["angle_start_deg"])
        np.testing.assert_array_equal(tr.pressure_bar[i], np.array(t["pressure_bar"], dtype=np.float32))
        np.testing.assert_array_equal(tr.volume_cm3, np.array(t["volume_cm3"], dtype=np.float32))
    # Every cycle is there, not only the logged ones.
    assert len(frictiond.traces(recording, cylinder=1).cycles) == frictiond.replay(recording).num_rows


def test_points_equal_the_cli(recording, tmp_path):
    run_cli("replay", recording, "--points", tmp_path / "p.jsonl")
    table = frictiond.points(recording)
    assert_same_rows(table, jsonl(tmp_path / "p.jsonl"))
    # With the recording's own config the replay finds the points the live run logged.
    assert_same_rows(frictiond.points(recording, recorded=True), jsonl(tmp_path / "p.jsonl"))


# --- validate and the exceptions --------------------------------------------------------------


def test_validate_describes_a_valid_config():
    v = frictiond.validate(DEMO)
    assert v["cylinders"] == 4
    assert v["displacement_cm3"] == pytest.approx(499.557, abs=1e-3)
    assert v["edges_per_rev"] == 720
    assert "p_cyl1" in v["channels"]


def cli_error(*args) -> str:
    p = cli_status(*args)
    assert p.returncode == 2, p.stderr
    lines = [l for l in p.stderr.splitlines() if l.startswith("error: ")]
    assert len(lines) == 1, p.stderr
    return p.stderr[p.stderr.index("error: ") + len("error: "):].strip()


def test_config_error_carries_every_problem_with_its_key(tmp_path):
    text = DEMO.read_text().replace("cutoff_hz = 4000.0", "cutoff_hz = -5.0").replace(
        "[tdc]", "[tdc]\nwindow_cycles = 0"
    )
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    shutil.copy(ROOT / "config" / "frictiond.dbc", tmp_path)
    with pytest.raises(frictiond.ConfigError) as e:
        frictiond.validate(bad)
    assert str(e.value) == cli_error("validate", "--config", bad)
    assert e.value.path == str(bad)
    assert e.value.problems == [
        ("filter.pressure.cutoff_hz", "= -5: must be a positive number of Hz"),
        ("tdc.window_cycles", "= 0: must be at least 1 cycle"),
    ]
    assert isinstance(e.value, ValueError)


def test_config_error_names_the_file_line_and_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(DEMO.read_text().replace("offset_deg = 0.93 ", 'offset_deg = "x" '))
    shutil.copy(ROOT / "config" / "frictiond.dbc", tmp_path)
    with pytest.raises(frictiond.ConfigError) as e:
        frictiond.validate(bad)
    assert str(e.value) == cli_error("validate", "--config", bad)
    assert (e.value.path, e.value.line, e.value.key) == (str(bad), 100, "tdc.offset_deg")


def test_an_override_error_names_the_override(recording):
    with pytest.raises(frictiond.ConfigError) as e:
        frictiond.replay(recording, overrides={"tdc.no_such_key": 1})
    assert "tdc.no_such_key" in str(e.value)
    assert e.value.key == "tdc.no_such_key"


def test_a_dict_config_error_names_the_key():
    config = demo_dict()
    config["engine"]["bore_mm"] = -80.0
    with pytest.raises(frictiond.ConfigError) as e:
        frictiond.validate(config)
    assert e.value.key == "engine.bore_mm"
    assert "<config dict>" in str(e.value)


def test_files_that_cannot_be_read_raise_read_errors(tmp_path, recording):
    missing = tmp_path / "missing.mcap"
    with pytest.raises(frictiond.ReadError) as e:
        frictiond.replay(missing)
    assert str(missing) in str(e.value)
    assert isinstance(e.value, OSError)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an MCAP file" * 100)
    with pytest.raises(frictiond.Error) as e:
        frictiond.replay(junk)
    assert str(junk) in str(e.value)
    # A truncated recording: the cycles before its end come with the error, as the CLI
    # writes them before it exits 1.
    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(frictiond.ReadError) as e:
        frictiond.replay(cut)
    assert e.value.partial is not None and 0 < e.value.partial.num_rows < 167
    p = cli_status("replay", cut, "--results", tmp_path / "cut.jsonl")
    assert p.returncode == 1
    assert str(e.value) in p.stderr
    assert_same_rows(e.value.partial, jsonl(tmp_path / "cut.jsonl"))


def test_input_that_does_not_fit_raises_input_error(yanmar, tmp_path):
    trace, config = yanmar
    with pytest.raises(frictiond.InputError) as e:
        frictiond.analyze(trace, config, {"encoder.ppr": 360})
    assert str(e.value) == cli_error(
        "analyze", "--config", config, "--csv", trace, "--set", "encoder.ppr=360", "--results", tmp_path / "x"
    )
    with pytest.raises(frictiond.InputError) as e:
        frictiond.analyze([], config)
    assert str(e.value) == "give one CSV file or one or more MDF4 files"


def test_bad_arguments_raise_before_any_work(recording):
    with pytest.raises(frictiond.InputError) as e:
        frictiond.traces(recording, cylinder=9)
    assert str(e.value) == "cylinder=9: the engine has cylinders 1 to 4"
    with pytest.raises(TypeError):
        frictiond.replay(recording, overrides=["tdc.offset_deg=1"])
    with pytest.raises(TypeError):
        frictiond.analyze("x.csv")


# --- the dataset ----------------------------------------------------------------------------


RIG = {"rig.name": "cell-3", "rig.campaign": "oil-ageing"}


def test_export_dataset_equals_the_cli_and_refuses_a_second_time(recording, tmp_path):
    run_cli(
        "export", recording, "--dataset", tmp_path / "cli", "--set", 'rig.name="cell-3"',
        "--set", 'rig.campaign="oil-ageing"',
    )
    out = frictiond.export_dataset(recording, tmp_path / "py", overrides=RIG)
    assert out["cycles"] == 167 and out["points"] == 1
    for table in ("cycles", "points"):
        q = "select * from read_parquet('{}/{}/**/*.parquet', hive_partitioning = true) order by all"
        a = duckdb.sql(q.format(tmp_path / "cli", table)).fetchall()
        b = duckdb.sql(q.format(tmp_path / "py", table)).fetchall()
        assert a == b and len(a) > 0, table
    with pytest.raises(frictiond.DatasetExistsError) as e:
        frictiond.export_dataset(recording, tmp_path / "py", overrides=RIG)
    assert isinstance(e.value, FileExistsError)
    assert "cell-3/campaign=oil-ageing/stage=full/demo-0001.parquet" in str(e.value)


# --- the GIL --------------------------------------------------------------------------------


def test_two_threads_replay_side_by_side(recording):
    """The GIL is released while the core runs: two replays in two threads take about the
    time of one on two cores (printed, not asserted; the check is that both finish with the
    same table)."""
    t0 = time.perf_counter()
    one = frictiond.replay(recording)
    single = time.perf_counter() - t0
    out = [None, None]

    def work(i):
        out[i] = frictiond.replay(recording)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    both = time.perf_counter() - t0
    print(f"\nGIL: one replay {single:.3f} s, two in two threads {both:.3f} s ({both / single:.2f}x one)")
    assert out[0].equals(one) and out[1].equals(one)


def test_a_config_dict_is_written_as_the_toml_it_came_from():
    """The dict goes to the core as TOML text: read back with tomllib it is the same dict,
    strings with quotes, backslashes and characters beyond ASCII included."""
    config = demo_dict()
    config["sim"]["note"] = 'Prüfstand "3" \\ 🔧'
    config["x y"] = {"ä": [1.5, float("inf"), {"k": True}]}
    assert tomllib.loads(frictiond._toml_text(config)) == config
