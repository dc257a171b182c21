#!/usr/bin/env python3
"""What the Python bindings add to `replay`: a 60 s demo recording replayed by the command
line (`frictiond replay REC --results FILE`, process start included) and by
`frictiond.replay(REC)` (results as a pyarrow.Table), alternately, in the same run.

    python3 benches/bindings_replay.py [ROUNDS]

Prints the median time of each and their ratio; and two replays in two threads beside one
(the GIL is released while the core runs). Needs `pip install ./bindings` and the release
binary (`cargo build --release`).
"""

import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import frictiond

ROOT = Path(__file__).resolve().parents[1]
CLI = ROOT / "target" / "release" / "frictiond"


def timed(f):
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


def main(rounds: int) -> None:
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        subprocess.run([CLI, "demo", "--fast", "--duration-s", "60", "--record-dir", d / "rec"],
                       check=True, capture_output=True)
        rec = d / "rec" / "demo-0001.mcap"
        out = d / "results.jsonl"
        cli = lambda: subprocess.run([CLI, "replay", rec, "--results", out], check=True, capture_output=True)
        py = lambda: frictiond.replay(rec)
        cli(), py()  # warm the page cache and the module
        t_cli, t_py = [], []
        for _ in range(rounds):
            t_cli.append(timed(cli))
            t_py.append(timed(py))
        cycles = frictiond.replay(rec).num_rows
        m_cli, m_py = statistics.median(t_cli), statistics.median(t_py)
        print(f"replay of a 60 s recording ({rec.stat().st_size / 1e6:.0f} MB, {cycles} cycles), "
              f"median of {rounds}:")
        print(f"  frictiond replay --results   {m_cli * 1e3:8.1f} ms")
        print(f"  frictiond.replay (Arrow)     {m_py * 1e3:8.1f} ms   ({(m_py / m_cli - 1) * 100:+.1f} % against the CLI)")

        def two():
            ts = [threading.Thread(target=py) for _ in range(2)]
            for t in ts:
                t.start()
            for t in ts:
                t.join()

        t_two = statistics.median(timed(two) for _ in range(rounds))
        print(f"  two replays in two threads   {t_two * 1e3:8.1f} ms   ({t_two / m_py:.2f}x one)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 7)
