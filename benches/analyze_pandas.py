"""The same arithmetic as `frictiond analyze` on the shared Yanmar file, in pandas + scipy.

Reads the wide CSV with pandas, low-pass filters every cycle zero-phase (4th-order
Butterworth, scipy.signal.sosfiltfilt, vectorised over all cycles), computes the slider-crank
volume, and integrates p dV by the trapezoid rule (net over 720 deg, gross over -180..180),
then BMEP and FMEP. Run: python3 benches/analyze_pandas.py [FILE]; it prints the best of 5
wall-clock times of the whole job (parse included) and the mean IMEPn for comparison.
"""

import sys
import time

import numpy as np
import pandas as pd
from scipy import signal

PATH = sys.argv[1] if len(sys.argv) > 1 else "../shared/data/yanmar-l100v-fired-1800rpm-18nm.txt"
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


best = float("inf")
for _ in range(5):
    t = time.perf_counter()
    imep_net, imep_gross, fmep, n = job()
    best = min(best, time.perf_counter() - t)
print(f"pandas {pd.__version__} + scipy: {n} samples in {best * 1e3:.1f} ms "
      f"({n / best / 1e6:.1f} M samples/s); mean IMEPn {imep_net.mean():.4f} bar, FMEP {fmep.mean():.4f} bar")
