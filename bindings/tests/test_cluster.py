"""Campaign re-processing on a local Dask cluster of worker processes
(examples/reprocess_dask.py) against the command line's `export --dataset` of the same
recordings: the same rows, read back with DuckDB; a recording that fails is reported and the
others kept; a rerun adds nothing."""

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import duckdb
import pytest

from conftest import ROOT, run_cli

# The holds of replay/campaign.sh: 3 speeds x 2 intake pressures x 2 temperatures, on two
# strip-down stages; here one recording per hold, so that the cluster has 24 tasks.
HOLD_S = 25.0
HOLDS = [
    (stage, temp, intake, speed)
    for stage in ("full", "no_pistons")
    for temp in (70.0, 90.0)
    for intake in (1.5, 2.5)
    for speed in (1000.0, 2000.0, 3000.0)
]
OVERRIDES = {"tdc.offset_deg": 0.95, "filter.pressure.cutoff_hz": 3500.0}
CLI_SETS = ["--set", "tdc.offset_deg=0.95", "--set", "filter.pressure.cutoff_hz=3500.0"]


def record_hold(out: Path, k: int, hold) -> Path:
    stage, temp, intake, speed = hold
    step = (
        f"{{speed_rpm = {speed}, intake_pressure_bar = {intake}, oil_temperature_c = {temp}, "
        f"coolant_temperature_c = {temp}, hold_s = {HOLD_S}, ramp_s = 0.0}}"
    )
    d = out / f"h{k:02}"
    run_cli(
        "demo", "--fast", "--duration-s", HOLD_S, "--record-dir", d,
        "--set", f"sim.schedule=[{step}]", "--set", f"sim.oil_temperature_c={temp}",
        "--set", f"sim.coolant_temperature_c={temp}", "--set", f'sim.stage="{stage}"',
        "--set", f'points.stage="{stage}"', "--set", 'rig.name="cell-3"',
        "--set", 'rig.campaign="reprocess"',
    )
    # The dataset names a recording's files after it: one name per hold.
    path = out / f"{stage}-h{k:02}.mcap"
    (d / "demo-0001.mcap").rename(path)
    d.rmdir()
    return path


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign")
    with ThreadPoolExecutor(2) as pool:
        recordings = list(pool.map(lambda kh: record_hold(out, *kh), enumerate(HOLDS)))
    broken = out / "broken-h99.mcap"
    broken.write_bytes(b"not a recording\n" * 64)
    return recordings, broken


def reprocess(recordings, dataset, workers):
    p = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "reprocess_dask.py"), "--dataset", str(dataset),
         "--workers", str(workers), *[a for k, v in OVERRIDES.items() for a in ("--set", f"{k}={v}")],
         *map(str, recordings)],
        capture_output=True, text=True,
    )
    lines = [json.loads(l) for l in p.stdout.splitlines() if l.startswith("{")]
    return p, lines[:-1], lines[-1]


def table_rows(root: Path, table: str):
    q = f"""
        select regexp_replace(filename, '^.*/', '') as file, * exclude (filename)
        from read_parquet('{root}/{table}/**/*.parquet', hive_partitioning = true,
                          union_by_name = true, filename = true)
        order by all"""
    return duckdb.sql(q).fetchall()


def test_the_cluster_reprocesses_a_campaign_as_the_cli_does(campaign, tmp_path):
    recordings, broken = campaign
    cli_root = tmp_path / "cli"
    for r in recordings:
        run_cli("export", r, "--dataset", cli_root, *CLI_SETS)

    timings = {}
    for workers in (1, 2):
        root = tmp_path / f"dask{workers}"
        p, outcomes, summary = reprocess([*recordings, broken], root, workers)
        timings[workers] = summary["tasks_s"]
        assert summary["workers"] == workers
        assert p.returncode == 1, "a failed recording makes the run exit 1"
        assert summary["summary"] == {"added": 24, "present": 0, "failed": 1}, p.stdout + p.stderr
        failed = [o for o in outcomes if o["status"] == "failed"]
        assert [o["recording"] for o in failed] == [str(broken)]
        assert str(broken) in failed[0]["message"] and failed[0]["error"] == "ReadError"
        assert f"error: {broken}:" in p.stderr
        for table in ("cycles", "points"):
            dask_rows, cli_rows = table_rows(root, table), table_rows(cli_root, table)
            assert len(cli_rows) >= (24 if table == "points" else 24 * 100), table
            assert dask_rows == cli_rows, f"{table}: the cluster's dataset differs from the CLI's"
        assert all(o["cycles"] > 0 for o in outcomes if o["status"] == "added")

    # A rerun adds nothing, and says so.
    root = tmp_path / "dask2"
    before = sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())
    p, outcomes, summary = reprocess([*recordings, broken], root, 2)
    assert summary["summary"] == {"added": 0, "present": 24, "failed": 1}, p.stdout + p.stderr
    assert sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file()) == before
    assert table_rows(root, "cycles") == table_rows(cli_root, "cycles")
    print(
        f"\ncluster: 24 recordings ({24 * HOLD_S:.0f} s of rig time), the tasks with 1 worker "
        f"{timings[1]:.2f} s, with 2 workers {timings[2]:.2f} s ({timings[1] / timings[2]:.2f}x)"
    )


def test_the_overrides_change_the_cycles(campaign, tmp_path):
    """Without the overrides the cycles differ, so the equality above shows that the cluster
    applied them."""
    recordings, _ = campaign
    plain = tmp_path / "plain"
    run_cli("export", recordings[0], "--dataset", plain)
    changed = tmp_path / "changed"
    run_cli("export", recordings[0], "--dataset", changed, *CLI_SETS)
    assert table_rows(plain, "cycles") != table_rows(changed, "cycles")
