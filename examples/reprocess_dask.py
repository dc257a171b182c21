#!/usr/bin/env python3
"""Re-processes a campaign of recordings on a Dask cluster into a fleet dataset.

One task per recording: the recording is replayed through frictiond's core with the
overrides (a new TDC calibration, another filter) and its cycles and operating points are
added to the Hive-partitioned dataset (``cycles/`` and ``points/``, ``rig=/campaign=/stage=``)
exactly as ``frictiond export --dataset`` adds them. A rerun is idempotent: a recording that
is in the dataset already is reported as present and not added again. A recording that
fails is reported with its error; the others are kept.

    python3 examples/reprocess_dask.py --dataset DIR [--workers 2 | --scheduler ADDR]
        [--config rig.toml] [--set tdc.offset_deg=0.95 ...] RECORDING.mcap ...

Without ``--scheduler`` a local cluster of ``--workers`` processes (one thread each) is
started; with it, the tasks go to the cluster already running there (``dask scheduler`` and
``dask worker`` on the centre's machines, or dask-jobqueue / dask-kubernetes). Every worker
needs the ``frictiond`` package (``pip install ./bindings``) and the recordings and dataset
on a shared file system. Prints one JSON line per recording, then a summary; exits 1 when a
recording failed.

Dask rather than Spark: it is pure Python and pip-installable (no JVM), a local cluster of
worker processes starts in about a second, and the same code runs on the batch schedulers
and Kubernetes clusters test centres already have. One recording is one task because the
core replays a recording as one campaign in order; recordings are independent.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from typing import Any, Optional


def process(recording: str, dataset: str, config: Optional[str], overrides: dict) -> dict:
    """One task: a recording into the dataset. Never raises: the outcome is the value."""
    import frictiond

    started = time.perf_counter()
    outcome: dict[str, Any] = {"recording": recording}
    try:
        out = frictiond.export_dataset(recording, dataset, config=config, overrides=overrides)
        outcome.update(status="added", cycles=out["cycles"], points=out["points"], files=out["files"])
    except frictiond.DatasetExistsError as e:
        outcome.update(status="present", message=str(e))
    except frictiond.Error as e:
        outcome.update(status="failed", error=type(e).__name__, message=str(e))
    outcome["seconds"] = round(time.perf_counter() - started, 3)
    return outcome


def reprocess(client, recordings: list[str], dataset: str, config: Optional[str] = None,
              overrides: Optional[dict] = None) -> list[dict]:
    """Every recording as one task on `client`'s cluster; the outcomes in recording order."""
    futures = client.map(
        process, recordings, dataset=dataset, config=config, overrides=overrides or {}, pure=False
    )
    return client.gather(futures)


def parse_set(arg: str) -> tuple[str, Any]:
    """`key=value` with a TOML value, as `frictiond --set` takes it."""
    key, sep, value = arg.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"--set {arg}: give key=value")
    try:
        return key.strip(), tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError as e:
        raise argparse.ArgumentTypeError(f"--set {arg}: the value is not TOML: {e}") from None


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("recordings", nargs="+", help="the recordings (MCAP), one task each")
    p.add_argument("--dataset", required=True, help="the dataset's root folder")
    p.add_argument("--config", help="process with this config instead of each recording's own")
    p.add_argument("--set", dest="sets", action="append", default=[], type=parse_set,
                   metavar="KEY=VALUE", help="override one config key (repeatable)")
    p.add_argument("--workers", type=int, default=2, help="worker processes of the local cluster")
    p.add_argument("--scheduler", help="the address of a running Dask scheduler instead")
    args = p.parse_args(argv)

    from dask.distributed import Client, LocalCluster

    started = time.perf_counter()
    if args.scheduler:
        client = Client(args.scheduler)
        cluster = None
    else:
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        client.wait_for_workers(1 if args.scheduler else args.workers)
        workers = len(client.scheduler_info()["workers"])
        ready = time.perf_counter()
        outcomes = reprocess(client, args.recordings, args.dataset, args.config, dict(args.sets))
        done = time.perf_counter()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    for o in outcomes:
        print(json.dumps(o))
    counts = {s: sum(o["status"] == s for o in outcomes) for s in ("added", "present", "failed")}
    # The cluster's start and the tasks apart: the tasks are what more workers speed up.
    print(json.dumps({"summary": counts, "workers": workers, "start_s": round(ready - started, 2),
                      "tasks_s": round(done - ready, 2)}))
    for o in outcomes:
        if o["status"] == "failed":
            print(f"error: {o['recording']}: {o['message']}", file=sys.stderr)
    return 1 if counts["failed"] else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
