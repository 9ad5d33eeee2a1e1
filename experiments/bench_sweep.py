"""Benchmark: a 1000-point exact frequency sweep against SciPy, point by point.

Passenger preset, z = 0.01 cos(omega t), omega in [2, 150] rad/s, 1000 points.
Accuracy target 1e-8 z0 on the first harmonic (checked against the SciPy shooting
reference on the timed subset). Baselines, measured in this run:
  (a) SciPy solve_ivp (DOP853) from rest until settled (period-to-period change
      < 1e-9 z0), then the Fourier coefficients over one period; timed on a subset
      of evenly spread points and extrapolated to 1000 (said so in the table);
  (b) SciPy shooting: Newton on the one-period map with the variational equations
      integrated by solve_ivp (DOP853), from the linear response; subset,
      extrapolated;
  (c) the closed form (qcar_jax asymptotic_sweep, order 3), all 1000 points.
qcar_jax: exact_sweep (harmonic balance + Magnus Floquet), cold (compile included,
persistent cache off) and warm; exact_sweep with the Diffrax shooting method (warm);
the CLI `qcar sweep --method exact` of 1000 points cold (empty cache) and with a
warm persistent cache (best of two), and ``python -c "import jax"`` (the floor of
any CLI run). Peak memory: the process's maximum resident set size.

Usage: python experiments/bench_sweep.py [--subset-a 8] [--subset-b 40]
The last line printed is one JSON object of headline figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from qcar_jax import QuarterCar  # noqa: E402
from qcar_jax.steady._harmonic_balance import HarmonicBalance  # noqa: E402
from qcar_jax.steady._periodic import Shooting  # noqa: E402
from qcar_jax.steady._sweep import exact_sweep  # noqa: E402

Z0 = 0.01
N = 1000
OMEGAS = np.linspace(2.0, 150.0, N)


def _model(p, om, z0):
    m1, m2, k1, k2, c2, mu1, g = (p[k] for k in ("m1", "m2", "k1", "k2", "c2", "mu1", "g"))

    def f(t, y):
        x1, x2, v1, v2 = y[:4]
        c, s = np.cos(om * t), np.sin(om * t)
        z, zd, zdd = z0 * c, -z0 * om * s, -z0 * om**2 * c
        fs = k2 * (x2 - x1 - z) + c2 * (v2 - v1 - zd)
        return [v1, v2, (fs - k1 * x1 - mu1 * x1**2 - m1 * g) / m1 - zdd, (-fs - m2 * g) / m2]

    def fvar(t, y):
        dy = f(t, y[:4])
        x1 = y[0]
        Phi = y[4:].reshape(4, 4)
        kt = k1 + 2 * mu1 * x1
        A = np.array(
            [
                [0, 0, 1, 0],
                [0, 0, 0, 1],
                [-(kt + k2) / m1, k2 / m1, -c2 / m1, c2 / m1],
                [k2 / m2, -k2 / m2, c2 / m2, -c2 / m2],
            ]
        )
        return np.concatenate([dy, (A @ Phi).ravel()])

    return f, fvar


def _static(p):
    W = (p["m1"] + p["m2"]) * p["g"]
    x1s = -2 * W / (p["k1"] + np.sqrt(p["k1"] ** 2 - 4 * p["mu1"] * W))
    return np.array([x1s, x1s - p["m2"] * p["g"] / p["k2"]])


def _first_harmonic(f, y0, om, rtol):
    """(c1, s1) of xi over one period from state y0 at t = 0 (dense output, 64 points)."""
    T = 2 * np.pi / om
    ts = np.arange(64) * T / 64
    sol = solve_ivp(f, (0, T), y0, method="DOP853", rtol=rtol, atol=1e-14, t_eval=ts)
    x = sol.y[:2]
    return 2 / 64 * x @ np.cos(om * ts), 2 / 64 * x @ np.sin(om * ts)


def scipy_from_rest(car, om, z0, rtol=1e-10, tol=1e-9):
    p = car.to_dict()
    f, _ = _model(p, om, z0)
    xs = _static(p)
    T = 2 * np.pi / om
    y = np.array([xs[0], xs[1], 0.0, 0.0])
    scale = np.array([1, 1, 1 / om, 1 / om]) / z0
    t = 0.0
    for _ in range(10000):
        sol = solve_ivp(
            f,
            (t, t + 5 * T),
            y,
            method="DOP853",
            rtol=rtol,
            atol=1e-14,
            t_eval=[t + 4 * T, t + 5 * T],
        )
        t, y = t + 5 * T, sol.y[:, 1]
        if np.max(np.abs((sol.y[:, 1] - sol.y[:, 0]) * scale)) < tol:
            break
    return _first_harmonic(f, y, om, rtol)


def linear_state0(car, om, z0):
    p = car.to_dict()
    W = (p["m1"] + p["m2"]) * p["g"]
    kap = np.sqrt(p["k1"] ** 2 - 4 * p["mu1"] * W)
    m1, m2, k2, c2 = p["m1"], p["m2"], p["k2"], p["c2"]
    M = np.diag([m1, m2])
    C = c2 * np.array([[1, -1], [-1, 1]])
    K = np.array([[kap + k2, -k2], [-k2, k2]])
    F = z0 * np.array([-k2 - 1j * om * c2 + m1 * om**2, k2 + 1j * om * c2])
    X = np.linalg.solve(K - om**2 * M + 1j * om * C, F)
    return np.concatenate([_static(p) + X.real, -om * X.imag])


def scipy_shooting(car, om, z0, rtol=1e-10, tol=1e-10, max_iter=20):
    p = car.to_dict()
    f, fvar = _model(p, om, z0)
    T = 2 * np.pi / om
    y = linear_state0(car, om, z0)
    scale = np.array([1, 1, 1 / om, 1 / om]) / z0
    for _ in range(max_iter):
        sol = solve_ivp(
            fvar,
            (0, T),
            np.concatenate([y, np.eye(4).ravel()]),
            method="DOP853",
            rtol=rtol,
            atol=1e-14,
        )
        yT, Phi = sol.y[:4, -1], sol.y[4:, -1].reshape(4, 4)
        d = np.linalg.solve(Phi - np.eye(4), y - yT)
        y = y + d
        if np.max(np.abs(d * scale)) < tol:
            break
    c, s = _first_harmonic(f, y, om, rtol)
    return c, s


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def cli_time(cache_dir: str, out: str) -> float:
    env = dict(os.environ, QCAR_CACHE_DIR=cache_dir)
    cmd = [
        os.path.join(os.path.dirname(sys.executable), "qcar"),
        "sweep",
        "--method",
        "exact",
        "--z0",
        str(Z0),
        "--omega",
        f"2:150:{N}",
        "--out",
        out,
        "--quiet",
    ]
    t = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    return time.perf_counter() - t


def import_jax_time() -> float:
    """Wall time of ``python -c "import jax"``: the floor of every CLI run."""
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import jax"], check=True, capture_output=True)
    return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--subset-a", type=int, default=8)
    ap.add_argument("--subset-b", type=int, default=40)
    ap.add_argument("--no-cli", action="store_true")
    a = ap.parse_args()
    car = QuarterCar.preset("passenger")
    machine = (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"JAX {jax.__version__} on {jax.devices()[0].platform} x{len(jax.devices())}"
    )
    print(f"bench_sweep: {N}-point exact sweep, passenger, z0 = {Z0} m, omega 2..150 rad/s")
    print(f"machine: {machine}")

    res, t_cold = timed(lambda: exact_sweep(car, OMEGAS, Z0))
    _, t_warm = timed(lambda: exact_sweep(car, OMEGAS + 1e-9, Z0))
    _, t_warm2 = timed(lambda: exact_sweep(car, OMEGAS, Z0))
    t_warm = min(t_warm, t_warm2)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    conv = int(np.sum(res.converged))

    pre = HarmonicBalance(presolve=8)  # Newton at 16 harmonics from an 8-harmonic solve
    res_pre, t_pre_cold = timed(lambda: exact_sweep(car, OMEGAS, Z0, method=pre))
    t_pre = min(timed(lambda: exact_sweep(car, OMEGAS, Z0, method=pre))[1] for _ in range(2))
    d_pre = (
        max(
            float(np.nanmax(np.abs(getattr(res_pre.harmonics, f) - getattr(res.harmonics, f))))
            for f in ("mean", "cos", "sin")
        )
        / Z0
    )
    same_pre = bool(np.array_equal(res_pre.converged, res.converged))

    sh = Shooting()
    res_sh, t_sh = timed(lambda: exact_sweep(car, OMEGAS, Z0, method=sh))
    t_sh_warm = timed(lambda: exact_sweep(car, OMEGAS, Z0, method=sh))[1]

    from qcar_jax.steady._asymptotic import asymptotic_sweep

    asym, t_cf_cold = timed(lambda: jax.block_until_ready(asymptotic_sweep(car, OMEGAS, Z0)))
    _, t_cf = timed(lambda: jax.block_until_ready(asymptotic_sweep(car, OMEGAS + 1e-9, Z0)))

    ib = np.unique(np.linspace(0, N - 1, a.subset_b).astype(int))
    ia = np.unique(np.linspace(0, N - 1, a.subset_a).astype(int))
    t0 = time.perf_counter()
    ref_b = [scipy_shooting(car, OMEGAS[i], Z0) for i in ib]
    t_b = (time.perf_counter() - t0) / len(ib) * N
    t0 = time.perf_counter()
    ref_a = [scipy_from_rest(car, OMEGAS[i], Z0) for i in ia]
    t_a = (time.perf_counter() - t0) / len(ia) * N

    def err_vs(ref, idx, r):
        e = 0.0
        for (c, s), i in zip(ref, idx, strict=True):
            e = max(
                e,
                np.max(np.abs(r.harmonics.cos[i, :, 0] - c)),
                np.max(np.abs(r.harmonics.sin[i, :, 0] - s)),
            )
        return e / Z0

    err_hb = err_vs(ref_b, ib, res)
    err_sh = err_vs(ref_b, ib, res_sh)
    err_a = err_vs(ref_a, ia, res)
    cf_err = (
        float(
            np.nanmax(np.abs(np.asarray(asym.harmonics.cos)[:, :, 0] - res.harmonics.cos[:, :, 0]))
        )
        / Z0
    )

    t_cli_cold = t_cli_warm = t_jax = float("nan")
    if not a.no_cli:
        t_jax = min(import_jax_time() for _ in range(2))
        with tempfile.TemporaryDirectory() as d:
            t_cli_cold = cli_time(os.path.join(d, "cache"), os.path.join(d, "s.csv"))
            t_cli_warm = min(
                cli_time(os.path.join(d, "cache"), os.path.join(d, "s.csv")) for _ in range(2)
            )

    rows = [
        ("(a) SciPy DOP853 from rest, per point", t_a, f"extrapolated from {len(ia)} points"),
        ("(b) SciPy shooting, per point", t_b, f"extrapolated from {len(ib)} points"),
        (
            "(c) closed form, order 3 (warm)",
            t_cf,
            f"cold {t_cf_cold:.2f} s; max |dc1| {cf_err:.1e} z0 vs exact",
        ),
        ("qcar_jax exact_sweep HB, cold", t_cold, "compile included, no persistent cache"),
        ("qcar_jax exact_sweep HB, warm", t_warm, f"{conv}/{N} converged"),
        (
            "exact_sweep HB presolve=8, warm",
            t_pre,
            f"first call {t_pre_cold:.2f} s; max diff {d_pre:.1e} z0; flags same: {same_pre}",
        ),
        ("qcar_jax exact_sweep shooting, warm", t_sh_warm, f"first call (compile) {t_sh:.2f} s"),
        ("qcar sweep --method exact, cold cache", t_cli_cold, "CLI process, empty cache"),
        ("qcar sweep --method exact, warm cache", t_cli_warm, "CLI process, cache filled"),
        ('python -c "import jax"', t_jax, "the floor of any CLI run"),
    ]
    print(f"\n{'method':44s} {'time [s]':>10s} {'vs HB warm':>11s}  note")
    for name, t, note in rows:
        print(f"{name:44s} {t:10.3f} {t / t_warm:10.1f}x  {note}")
    print(
        f"\naccuracy (first harmonic, vs SciPy shooting at rtol 1e-10, {len(ib)} points): "
        f"HB {err_hb:.1e} z0, Diffrax shooting {err_sh:.1e} z0; vs SciPy from rest "
        f"({len(ia)} points): {err_a:.1e} z0 (target 1e-8 z0)"
    )
    print(
        f"speed-up of the warm HB sweep: {t_a / t_warm:.0f}x vs (a) (target >= 100x), "
        f"{t_b / t_warm:.0f}x vs (b) (issue 12 target >= 400x); cold: {t_a / t_cold:.0f}x, "
        f"{t_b / t_cold:.1f}x"
    )
    print(
        f"warm HB sweep per 1000 omega: {t_warm / N * 1000:.3f} s (target <= 0.1 s: "
        f"{'met' if t_warm / N * 1000 <= 0.1 else 'not met'} on this machine)"
    )
    print(f"peak memory (max RSS of this process): {rss_mb:.0f} MB")
    out = {
        "machine": machine,
        "n_points": N,
        "exact_sweep_warm_s": round(t_warm, 4),
        "exact_sweep_cold_s": round(t_cold, 3),
        "exact_sweep_presolve8_warm_s": round(t_pre, 4),
        "exact_sweep_presolve8_cold_s": round(t_pre_cold, 3),
        "exact_sweep_presolve8_max_diff_over_z0": float(f"{d_pre:.3g}"),
        "exact_sweep_shooting_warm_s": round(t_sh_warm, 3),
        "closed_form_warm_s": round(t_cf, 4),
        "scipy_from_rest_s_extrapolated": round(t_a, 2),
        "scipy_shooting_s_extrapolated": round(t_b, 2),
        "speedup_vs_scipy_from_rest": round(t_a / t_warm, 1),
        "speedup_vs_scipy_shooting": round(t_b / t_warm, 1),
        "cli_cold_s": round(t_cli_cold, 2),
        "cli_warm_cache_s": round(t_cli_warm, 2),
        "import_jax_s": round(t_jax, 2),
        "max_err_first_harmonic_over_z0": float(f"{max(err_hb, err_a):.3g}"),
        "peak_rss_mb": round(rss_mb),
        "converged": conv,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
