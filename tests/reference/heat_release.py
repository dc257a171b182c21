#!/usr/bin/env python3
"""An evaluation of a wide pressure file's combustion apart from frictiond, in numpy.

Two methods per cycle, both over the same window as frictiond's (start and end in deg after
firing TDC):

- first law, constant gamma: dQ = gamma/(gamma-1) p dV + 1/(gamma-1) V dp, dp and dV by
  numpy.gradient (central differences) over the whole trace, integrated by the trapezoid
  rule over the window; the heat released is the rise of the
  cumulative curve from its minimum to its maximum after it;
- Rassweiler and Withrow: the pressure rise of each step less the polytropic rise
  (n = `--n`), referred to the TDC volume and summed; the mass fraction burnt is that sum
  normalised between its minimum and its maximum after it.

Prints one JSON object per cycle: cycle, heat_release_j (first law), and mfb10/50/90 of each
method in deg after firing TDC.

Usage: heat_release.py FILE --bore-mm B --stroke-mm S --conrod-mm L --cr CR
       [--offset-deg 0] [--gamma 1.35] [--n 1.32] [--start -40] [--end 100]
"""

import argparse
import json

import numpy as np


def volume(theta_deg, bore, stroke, conrod, cr):
    r = stroke / 2.0
    area = np.pi * bore**2 / 4.0
    vc = area * stroke / (cr - 1.0)
    th = np.radians(theta_deg)
    x = r * np.cos(th) + np.sqrt(conrod**2 - (r * np.sin(th)) ** 2)
    return vc + area * (conrod + r - x)


def fractions_at(theta, curve, fractions):
    """Angles at which `curve`, normalised between its minimum before its maximum and that
    maximum, first reaches each fraction (linear interpolation)."""
    jmax = int(np.argmax(curve))
    jmin = int(np.argmin(curve[: jmax + 1]))
    lo, hi = curve[jmin], curve[jmax]
    out = []
    for f in fractions:
        target = lo + f * (hi - lo)
        seg = curve[jmin : jmax + 1]
        i = int(np.argmax(seg >= target)) + jmin
        a, b = curve[i - 1], curve[i]
        out.append(float(theta[i - 1] + (target - a) / (b - a) * (theta[i] - theta[i - 1])))
    return out, float(hi - lo)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--bore-mm", type=float, required=True)
    ap.add_argument("--stroke-mm", type=float, required=True)
    ap.add_argument("--conrod-mm", type=float, required=True)
    ap.add_argument("--cr", type=float, required=True)
    ap.add_argument("--offset-deg", type=float, default=0.0)
    ap.add_argument("--gamma", type=float, default=1.35)
    ap.add_argument("--n", type=float, default=1.32)
    ap.add_argument("--start", type=float, default=-40.0)
    ap.add_argument("--end", type=float, default=100.0)
    a = ap.parse_args()

    data = np.loadtxt(a.file)
    theta = data[:, 0] + a.offset_deg
    pressures = data[:, 1:]
    keep = (theta >= a.start - 1e-9) & (theta <= a.end + 1e-9)
    th = theta[keep]
    v_all = volume(theta, a.bore_mm / 1e3, a.stroke_mm / 1e3, a.conrod_mm / 1e3, a.cr)
    v = v_all[keep]
    step = th[1] - th[0]
    v_tdc = volume(0.0, a.bore_mm / 1e3, a.stroke_mm / 1e3, a.conrod_mm / 1e3, a.cr)
    # The derivatives over the whole trace, so that the window's ends have both neighbours.
    dv = np.gradient(v_all, step)[keep]
    for c in range(pressures.shape[1]):
        p_all = pressures[:, c] * 1e5
        p = p_all[keep]
        dp = np.gradient(p_all, step)[keep]
        g = a.gamma
        rate = g / (g - 1.0) * p * dv + 1.0 / (g - 1.0) * v * dp
        q = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * step)])
        fl, released = fractions_at(th, q, [0.1, 0.5, 0.9])
        # Rassweiler-Withrow: the combustion pressure rise of each step at the TDC volume.
        dpc = p[1:] - p[:-1] * (v[:-1] / v[1:]) ** a.n
        rw_curve = np.concatenate([[0.0], np.cumsum(dpc * v[:-1] / v_tdc)])
        rw, _ = fractions_at(th, rw_curve, [0.1, 0.5, 0.9])
        print(
            json.dumps(
                {
                    "cycle": c,
                    "heat_release_j": released,
                    "first_law": {"mfb10_deg": fl[0], "mfb50_deg": fl[1], "mfb90_deg": fl[2]},
                    "rassweiler_withrow": {
                        "mfb10_deg": rw[0],
                        "mfb50_deg": rw[1],
                        "mfb90_deg": rw[2],
                    },
                }
            )
        )


if __name__ == "__main__":
    main()
