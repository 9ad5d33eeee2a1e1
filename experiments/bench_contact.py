"""Benchmark: a 1000-point exact sweep past lift-off with unilateral tire contact.

Passenger preset, z = 0.03 cos(omega t), omega in [2, 150] rad/s, 1000 points: the wheel
leaves the road at about three quarters of them (issue 11's "Done when" sweep). Measured in
this run, warm (each program compiled by a first call):
  (a) qcar_jax exact_sweep of the unilateral car with its default exact method (shooting
      with lift-off and touchdown located, started from harmonic balance);
  (b) the same sweep of the bilateral car (its default, harmonic balance);
  (c) SciPy event-located shooting per point: Newton on the one-period map, solve_ivp
      (DOP853, rtol 1e-11) of the state and its variational equation with the lift-off
      and touchdown events (restarted in the other mode at each), started from the
      linear response; timed on an evenly spread subset of the airborne points and
      extrapolated to 1000 points (said so in the output); its orbit also checks (a).
Also: the harmonic-balance error against (a) per number of harmonics at omega = 70 rad/s
(16 H collocation points, the truncation check off).

Usage: python experiments/bench_contact.py [--subset 6] [--cap 30]
(the SciPy points are capped at --cap seconds each, so the run ends; a capped point's time
is a lower bound, said so in the output)
The last line printed is one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from qcar_jax import QuarterCar  # noqa: E402
from qcar_jax.steady._periodic import HarmonicBalance, periodic_steady_state  # noqa: E402
from qcar_jax.steady._scaled import linear_guess  # noqa: E402
from qcar_jax.steady._sweep import exact_sweep  # noqa: E402

Z0, N = 0.03, 1000
OMEGAS = np.linspace(2.0, 150.0, N)


def _rhs(p, om, z0, contact):
    m1, m2, k1, k2, c2, mu1, g = (p[k] for k in ("m1", "m2", "k1", "k2", "c2", "mu1", "g"))

    def f(t, y):
        x1, x2, v1, v2 = y[:4]
        c, s = np.cos(om * t), np.sin(om * t)
        z, zd, zdd = z0 * c, -z0 * om * s, -z0 * om**2 * c
        fs = k2 * (x2 - x1 - z) + c2 * (v2 - v1 - zd)
        tire = (k1 * x1 + mu1 * x1**2) if contact else 0.0
        kt = (k1 + 2 * mu1 * x1) if contact else 0.0
        P = y[4:].reshape(4, 4)
        A = np.array(
            [[0, 0, 1, 0], [0, 0, 0, 1], [(-k2 - kt) / m1, k2 / m1, -c2 / m1, c2 / m1],
             [k2 / m2, -k2 / m2, c2 / m2, -c2 / m2]]
        )
        d = [v1, v2, (fs - tire - m1 * g) / m1 - zdd, (-fs - m2 * g) / m2]
        return np.concatenate([d, (A @ P).ravel()])

    return f


def scipy_period_map(p, om, z0, y0):
    """(y(T), monodromy) with the switches located (no saltation: continuous field)."""
    T = 2 * np.pi / om
    y = np.concatenate([y0, np.eye(4).ravel()])
    t, contact = 0.0, bool(y0[0] < 0)

    def ev(t, y):
        return y[0]

    ev.terminal = True
    for _ in range(64):  # a guard against chattering at a grazing start
        ev.direction = 1.0 if contact else -1.0
        sol = solve_ivp(_rhs(p, om, z0, contact), (t, T), y, method="DOP853",
                        rtol=1e-11, atol=1e-14, events=ev)
        y, t = sol.y[:, -1].copy(), sol.t[-1]
        if sol.status != 1:
            return y[:4], y[4:].reshape(4, 4)
        y[0], contact = 0.0, not contact
    return y[:4] * np.nan, y[4:].reshape(4, 4) * np.nan


def scipy_shooting(car, p, om, z0, max_newton=20, cap_s=30.0):
    """Newton on the period map from the linear response; the state at t = 0, or None
    where it does not converge within max_newton steps or cap_s seconds (per point)."""
    t_end = time.perf_counter() + cap_s
    x1s, x2s, _ = (float(a) for a in car.static_equilibrium())
    h = linear_guess(car, om, z0, harmonics=1)
    y = np.array([x1s + float(h.cos[0, 0]), x2s + float(h.cos[1, 0]),
                  om * float(h.sin[0, 0]), om * float(h.sin[1, 0])])
    for _ in range(max_newton):
        if time.perf_counter() > t_end:
            return None
        y1, Phi = scipy_period_map(p, om, z0, y)
        if not np.all(np.isfinite(Phi)):
            return None
        d = np.linalg.solve(Phi - np.eye(4), y - y1)
        lim = 0.5 * z0 / max(np.max(np.abs(d[:2])), 1e-300)  # damp wild steps
        y = y + d * min(1.0, lim)
        if np.max(np.abs(d[:2])) < 1e-10 * z0:
            return y
    return None


def timed(fn, *a, **k):
    t = time.perf_counter()
    out = fn(*a, **k)
    return out, time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--subset", type=int, default=6)
    ap.add_argument("--cap", type=float, default=30.0, help="SciPy seconds per point at most")
    args = ap.parse_args()
    bi = QuarterCar.preset("passenger")
    uni = bi.with_contact("unilateral")
    p = {k: float(getattr(bi, k)) for k in ("m1", "m2", "k1", "k2", "c2", "mu1", "g")}
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs; JAX {jax.devices()[0]}")
    exact_sweep(uni, OMEGAS, Z0)  # compile
    exact_sweep(bi, OMEGAS, Z0)
    t_uni = t_bi = float("inf")
    for _ in range(3):  # best of 3, alternating (a loaded machine)
        ru, t = timed(exact_sweep, uni, OMEGAS, Z0)
        t_uni = min(t_uni, t)
        rb, t = timed(exact_sweep, bi, OMEGAS, Z0)
        t_bi = min(t_bi, t)
    air = np.flatnonzero(np.nan_to_num(ru.airborne_fraction) > 0)
    print(f"unilateral exact sweep, {N} points (warm): {t_uni:.2f} s; "
          f"{int(np.sum(ru.converged))} converged, {len(air)} airborne, "
          f"{int(np.sum(ru.converged & ~ru.stable))} unstable")
    print(f"bilateral exact sweep (harmonic balance, warm): {t_bi:.2f} s "
          f"-> unilateral / bilateral = {t_uni / t_bi:.2f}x (target <= 3x)", flush=True)
    sub = air[np.linspace(0, len(air) - 1, args.subset).astype(int)]
    x1s, x2s, _ = (float(a) for a in uni.static_equilibrium())
    t_sp, errs, fails = 0.0, [], 0
    for i in sub:
        y, dt = timed(scipy_shooting, uni, p, OMEGAS[i], Z0, cap_s=args.cap)
        print(f"  SciPy shooting at {OMEGAS[i]:.2f} rad/s: {dt:.2f} s"
              + (" (no convergence within 20 Newton steps or the cap: time counted)"
                 if y is None else ""), flush=True)
        t_sp += dt
        if y is None:
            fails += 1
            continue
        ref = np.asarray(ru.state0[i]) + [x1s, x2s, 0.0, 0.0]
        errs.append(np.max(np.abs(y[:2] - ref[:2])) / Z0)
    t_sp_1000 = t_sp / len(sub) * N
    print(f"SciPy event-located shooting: {t_sp:.2f} s for {len(sub)} airborne points "
          f"({fails} without convergence, cap {args.cap:g} s), extrapolated to {N}: "
          f"{t_sp_1000:.1f} s -> "
          f"{t_sp_1000 / t_uni:.0f}x qcar_jax (target >= 100x)")
    err_max = max(errs) if errs else float("nan")
    print(f"  SciPy vs qcar_jax initial state on the subset ({len(errs)} converged): "
          f"max {err_max:.1e} z0")
    hb_err = {}
    ref = periodic_steady_state(uni, 70.0, Z0, harmonics=4)
    for H in (16, 32, 64, 128):
        r = periodic_steady_state(
            uni, 70.0, Z0, harmonics=4,
            method=HarmonicBalance(harmonics=H, samples=16 * H, tail_tol=1.0),
        )
        hb_err[H] = max(
            float(np.max(np.abs(np.asarray(getattr(r.harmonics, f))
                                - np.asarray(getattr(ref.harmonics, f))))) / Z0
            for f in ("mean", "cos", "sin")
        )
        print(f"  harmonic balance, {H} harmonics ({16 * H} points): error {hb_err[H]:.1e} z0")
    print(json.dumps({
        "points": N, "airborne_points": int(len(air)),
        "unilateral_s": round(t_uni, 3), "bilateral_s": round(t_bi, 3),
        "ratio_vs_bilateral": round(t_uni / t_bi, 2),
        "scipy_subset": int(len(sub)), "scipy_extrapolated_s": round(t_sp_1000, 1),
        "speedup_vs_scipy": round(t_sp_1000 / t_uni, 1),
        "scipy_failed": fails, "scipy_cap_s": args.cap,
        "scipy_max_diff_z0": err_max, "hb_error_z0": hb_err,
    }))


if __name__ == "__main__":
    main()
