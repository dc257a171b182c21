"""The same arithmetic as `frictiond analyze` on the shared Yanmar file, in pandas + scipy.

Reads the wide CSV with pandas, low-pass filters every cycle zero-phase (4th-order
Butterworth, scipy.signal.sosfiltfilt, vectorised over all cycles), computes the slider-crank
volume, and integrates p dV by the trapezoid rule (net over 720 deg, gross over -180..180),
then BMEP and FMEP. Run: python3 benches/analyze_pandas.py [FILE]; it prints the best of 7
wall-clock times of the whole job (parse included) and the mean IMEPn for comparison.

python3 benches/analyze_pandas.py --wide-cycles 1000 runs both side by side on a wide file of
1000 cycles (3.6 M samples, 33 MB) that it writes under target/bench from the shared trace's 60
measured cycles (cycle k is measured cycle k mod 60, scaled by 1 + 0.0005 (k div 60) so that no
two are equal): the peer in process (interpreter start and imports not counted), and the
release binary's `frictiond analyze` as a whole process, taking turns, best of 7 each, and
prints the ratio.
It builds the binary when it is missing (cargo build --release --bin frictiond).
"""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pandas as pd
from scipy import signal

SHARED = "../shared/data/yanmar-l100v-fired-1800rpm-18nm.txt"
WIDE = "--wide-cycles" in sys.argv
if WIDE:
    CYCLES = int(sys.argv[sys.argv.index("--wide-cycles") + 1])
    PATH = f"target/bench/yanmar-wide-{CYCLES}.txt"
else:
    PATH = sys.argv[1] if len(sys.argv) > 1 else SHARED
BORE, STROKE, CONROD, CR = 0.086, 0.075, 0.118, 21.2
TORQUE, OFFSET_DEG = 18.0, 0.0


def job():
    df = pd.read_csv(PATH, sep="\t", header=None).dropna(axis=1, how="all")
    theta = df.iloc[:, 0].to_numpy() + OFFSET_DEG
    p = df.iloc[:, 1:].to_numpy().T  # cycles x samples
    sos = signal.butter(4, 0.2, output="sos")
    p = signal.sosfiltfilt(sos, p, axis=1)
    r, l = STROKE / 2, CONROD
    area = np.pi / 4 * BORE**2
    vd = area * STROKE
    vc = vd / (CR - 1)
    th = np.radians(theta)
    x = r * np.cos(th) + np.sqrt(l**2 - (r * np.sin(th)) ** 2)
    v = vc + area * (r + l - x)
    # Close the cycle periodically with its own first sample, as frictiond does.
    pc = np.concatenate([p, p[:, :1]], axis=1)
    vcl = np.concatenate([v, v[:1]])
    dv = np.diff(vcl)
    pm = 0.5 * (pc[:, 1:] + pc[:, :-1])
    imep_net = (pm * dv).sum(axis=1) / vd
    gross = (theta[:-1] >= -180) & (theta[1:] <= 180)
    imep_gross = (pm[:, :-1][:, gross] * dv[:-1][gross]).sum(axis=1) / vd
    bmep = 4 * np.pi * TORQUE / vd * 1e-5
    fmep = imep_net - bmep
    return imep_net, imep_gross, fmep, p.size


def write_wide(path, cycles):
    """The shared trace's cycles repeated to `cycles` columns, in the shared file's format."""
    src = np.loadtxt(SHARED)
    theta, measured = src[:, 0], src[:, 1:]
    m = measured.shape[1]
    out = np.column_stack(
        [theta] + [measured[:, k % m] * (1 + 0.0005 * (k // m)) for k in range(cycles)])
    os.makedirs(os.path.dirname(path), exist_ok=True)
    np.savetxt(path + ".part", out, fmt="%.6f", delimiter="\t")
    os.replace(path + ".part", path)


def frictiond_once(path):
    """Wall-clock seconds of one `frictiond analyze` of the file and its own in-process time
    (ms, as it prints it)."""
    binary = "target/release/frictiond"
    if not os.path.exists(binary):
        subprocess.run(["cargo", "build", "--release", "--bin", "frictiond"], check=True)
    cmd = [binary, "analyze", "--config", "config/yanmar-l100v.toml",
           "--set", "filter.pressure.order=4", "--set", "filter.pressure.cutoff_orders=180",
           "--csv", path, "--results", RESULTS]
    t = time.perf_counter()
    run = subprocess.run(cmd, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t
    line = [x for x in run.stderr.splitlines() if " samples in " in x][-1]
    return wall, float(line.split(" samples in ")[1].split()[0])


def peer_once():
    t = time.perf_counter()
    imep_net, imep_gross, fmep, n = job()
    return time.perf_counter() - t, (imep_net, fmep, n)


RESULTS = "target/bench/analyze-wide.jsonl"
RUNS = 7
if WIDE and not os.path.exists(PATH):
    write_wide(PATH, CYCLES)
# The peer and frictiond take turns, so that both meet the same phases of a machine whose
# speed drifts by tens of percent within minutes; each side's best run counts.
best, wall, inner = float("inf"), float("inf"), float("inf")
for _ in range(RUNS):
    t, (imep_net, fmep, n) = peer_once()
    best = min(best, t)
    if WIDE:
        w, i = frictiond_once(PATH)
        wall, inner = min(wall, w), min(inner, i)
print(f"pandas {pd.__version__} + scipy: {n} samples in {best * 1e3:.1f} ms "
      f"({n / best / 1e6:.1f} M samples/s); mean IMEPn {imep_net.mean():.4f} bar, FMEP {fmep.mean():.4f} bar")
if WIDE:
    imep = [json.loads(x)["imep_net_bar"] for x in open(RESULTS)]
    imep = float(np.nanmean([v for v in imep if v is not None]))
    print(f"frictiond analyze: {wall * 1e3:.1f} ms wall ({inner:.1f} ms in process, "
          f"{n / wall / 1e6:.1f} M samples/s); mean IMEPn {imep:.4f} bar")
    print(f"ratio (pandas in process / frictiond wall, best of {RUNS} turns each): {best / wall:.2f}x")
