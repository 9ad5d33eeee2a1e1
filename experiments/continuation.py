"""Hysteresis of the wheel-hop resonance: exact branches, folds and jumps.

Lightly damped passenger car (c2 = 100 N s/m), z = 0.004 cos(omega t): the softening
tire bends the wheel-hop peak and the response folds. Draws the pseudo-arclength
continuation of the exact (harmonic-balance) orbit, stable solid and unstable dashed,
the up- and down-sweeps (each point started from its neighbour) with their jumps, and
the second-order multiple-scales fold points for comparison.

Usage: python experiments/continuation.py [--out continuation.png]
The last line printed is one JSON object (fold frequencies, exact vs multiple scales).
"""

from __future__ import annotations

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from qcar_jax import QuarterCar  # noqa: E402
from qcar_jax.steady._continuation import continuation, sweep_up_down  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="continuation.png")
    ap.add_argument("--c2", type=float, default=100.0)
    ap.add_argument("--z0", type=float, default=0.004)
    a = ap.parse_args()
    car = QuarterCar.preset("passenger").replace(c2=a.c2)
    z0 = a.z0
    t = time.perf_counter()
    b = continuation(car, z0, 50.0, 75.0, ds=0.3, ds_max=0.6)
    t_cont = time.perf_counter() - t
    om = np.linspace(52.0, 72.0, 161)
    t = time.perf_counter()
    up, dn = sweep_up_down(car, om, z0)
    t_ud = time.perf_counter() - t
    amp = np.hypot(b.harmonics.cos[:, 0, 0], b.harmonics.sin[:, 0, 0]) / z0
    a_up = np.hypot(up.harmonics.cos[:, 0, 0], up.harmonics.sin[:, 0, 0]) / z0
    a_dn = np.hypot(dn.harmonics.cos[:, 0, 0], dn.harmonics.sin[:, 0, 0]) / z0

    ms_folds = None
    try:
        from qcar_jax.steady._multiple_scales import fold_points

        fp = fold_points(car, z0, mode=2)
        ms_folds = (np.asarray(fp.omega), np.asarray(fp.amplitude) / z0)
    except ImportError:
        pass

    fig, ax = plt.subplots(figsize=(8, 5))
    st = b.stable
    ax.plot(b.omega, np.where(st, amp, np.nan), "-", color="C0", lw=2, label="exact, stable")
    ax.plot(
        b.omega,
        np.where(~st, amp, np.nan),
        "--",
        color="C3",
        lw=1.5,
        label="exact, unstable (max |Floquet| > 1)",
    )
    ax.plot(om, a_up, "^", color="C1", ms=3, label="up-sweep (from neighbour)")
    ax.plot(om, a_dn, "v", color="C2", ms=3, label="down-sweep (from neighbour)")
    ax.plot(b.fold_omega, b.fold_amplitude / z0, "ko", mfc="none", ms=9, label="exact folds")
    if ms_folds is not None:
        ax.plot(ms_folds[0], ms_folds[1], "ks", ms=6, label="multiple-scales folds")
    ax.set_xlabel("omega [rad/s]")
    ax.set_ylabel("|x1| (first harmonic) / z0")
    ax.set_title(f"wheel-hop hysteresis: passenger, c2 = {a.c2:g} N s/m, z0 = {z0:g} m")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(a.out, dpi=120, bbox_inches="tight")
    print(
        f"continuation: {len(b.omega)} points in {t_cont:.1f} s; up/down sweeps of "
        f"{len(om)} points in {t_ud:.1f} s; figure {a.out}"
    )
    print(
        f"exact folds: omega = {np.sort(b.fold_omega)} rad/s, |x1|/z0 = "
        f"{b.fold_amplitude[np.argsort(b.fold_omega)] / z0}"
    )
    out = {"exact_fold_omega_rad_s": sorted(float(x) for x in b.fold_omega)}
    if ms_folds is not None:
        print(f"multiple scales: omega = {np.sort(ms_folds[0])} rad/s")
        out["multiple_scales_fold_omega_rad_s"] = sorted(float(x) for x in ms_folds[0])
        out["fold_rel_diff_max"] = float(
            np.max(np.abs(np.sort(b.fold_omega) - np.sort(ms_folds[0])) / np.sort(ms_folds[0]))
        )
    out["continuation_s"] = round(t_cont, 2)
    out["up_down_sweeps_s"] = round(t_ud, 2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
