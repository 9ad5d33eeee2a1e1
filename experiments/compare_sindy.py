"""A peer on the same data: sparse regression (PySINDy) against qcar_jax's fit.

The log: the 20 s, 1 kHz chirp of `experiments/bench_fit.py` (passenger car,
z0 = 5 mm, 0.5-20 Hz, 1 % noise of each channel's standard deviation on z, x1,
x2, a1, a2). With the masses known, the equations of motion (docs/model.md) in
absolute coordinates are linear in the unknown coefficients:

    m1 a1 + m1 g = -k1 x1 - mu1 x1^2 + k2 s + c2 s'      (wheel)
    m2 a2 + m2 g =                   - k2 s - c2 s'      (body)

with s = x2 - xb1 = x2 - x1 - z the suspension stretch (from the log's own
channels) and s' its rate, from PySINDy's differentiation
(`SmoothedFiniteDifference`: a Savitzky-Golay smoother, then central differences).
A term is kept when it carries more than `THRESHOLD` of the target's norm.
Each equation is one sparse regression (PySINDy's `STLSQ`, columns normalised)
over the same candidate library, `PolynomialLibrary(degree=2)` of (x1, s, s')
without a constant (gravity is on the left): 9 terms, of which the physics needs 2
(body) or 4 (wheel). (With degree 3 and a constant, the powers of x1, which never
changes sign, are nearly collinear and the regression falls apart: k2 off by 10x.)
k2 and c2 are read from the body equation, k1 and mu1 from the wheel equation. No start value is
needed (a linear regression), but the regressors are noisy (errors in variables),
which biases least squares; qcar_jax's fit models the dynamics instead (from a
30 % wrong start).

Prints both side by side (relative errors on one draw, time; SINDy's RMS error
over 5 noise draws; qcar's standard errors), then one JSON line. Needs PySINDy
(``pip install 'qcar_jax[sindy]'`` or ``pip install pysindy``); exits with a
message if it is missing. Run: python experiments/compare_sindy.py
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time

try:
    import pysindy as ps
except ImportError:  # an optional extra, not a dependency of qcar_jax
    sys.exit(
        "compare_sindy.py needs PySINDy: pip install 'qcar_jax[sindy]' (or pip install pysindy)"
    )

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import qcar_jax as q  # noqa: E402

NAMES = ("k1", "k2", "c2", "mu1")
OFF = {"k1": 1.3, "k2": 0.7, "c2": 1.3, "mu1": 0.7}  # qcar's 30 % wrong start
THRESHOLD = 0.05
"""STLSQ threshold on the normalised coefficients: a term is kept when it carries more
than this fraction of the target's norm (about; columns have unit norm)."""


SEEDS = (1, 2, 3, 4, 5)
"""Noise draws for SINDy's scatter (the first is also fitted by qcar)."""


def make_log(car, seed=1):
    road = q.Chirp(z0=0.005, f0=0.5, f1=20.0, length_s=20.0)
    t = np.arange(20001) * 1e-3
    chans = ("x1", "x2", "a1", "a2")
    log, _ = q.synthetic_log(car, road, t, channels=chans, noise=0.01, seed=seed)
    return log


def sindy_fit(car, log):
    """The two sparse regressions; ({name: estimate}, {equation: kept terms})."""
    t = np.asarray(log.t)
    z = np.asarray(log.z)
    x1, x2, a1, a2 = (np.asarray(log.channel(c)) for c in ("x1", "x2", "a1", "a2"))
    m1, m2, g = float(car.m1), float(car.m2), float(car.g)
    s = x2 - x1 - z
    sd = np.asarray(ps.SmoothedFiniteDifference()(s[:, None], t))[:, 0]
    X = np.column_stack([x1, s, sd])
    lib = ps.PolynomialLibrary(degree=2, include_bias=False)
    theta = lib.fit_transform(X)
    terms = lib.get_feature_names(["x1", "s", "sd"])
    col = {name: i for i, name in enumerate(terms)}
    coefs, kept = {}, {}
    for eq, y in (("wheel", m1 * a1 + m1 * g), ("body", m2 * a2 + m2 * g)):
        opt = ps.STLSQ(threshold=THRESHOLD * np.linalg.norm(y), alpha=0.0, normalize_columns=True)
        opt.fit(theta, y[:, None])
        c = np.asarray(opt.coef_)[0]
        coefs[eq] = c
        kept[eq] = [f"{c[i]:.6g} {terms[i]}" for i in np.flatnonzero(c)]
    est = {
        "k2": -coefs["body"][col["s"]],
        "c2": -coefs["body"][col["sd"]],
        "k1": -coefs["wheel"][col["x1"]],
        "mu1": -coefs["wheel"][col["x1^2"]],
    }
    return est, kept


def main():
    car = q.QuarterCar.preset("passenger")
    truth = {n: float(getattr(car, n)) for n in NAMES}
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"
    print(f"machine: {machine}; pysindy {ps.__version__}, jax {jax.__version__}")
    log = make_log(car)
    print(f"log: 20 s chirp at 1 kHz, {log.n_samples} samples, 1 % noise on z, x1, x2, a1, a2")

    t0 = time.perf_counter()
    est, kept = sindy_fit(car, log)
    t_sindy = time.perf_counter() - t0
    for eq, k in kept.items():
        print(f"SINDy {eq} equation keeps {len(k)} of 9 terms: " + ", ".join(k))
    draws = [sindy_fit(car, make_log(car, seed))[0] for seed in SEEDS[1:]]
    scatter = {
        n: float(np.sqrt(np.mean([((d[n] - truth[n]) / truth[n]) ** 2 for d in [est, *draws]])))
        for n in NAMES
    }

    start = {n: truth[n] * OFF[n] for n in NAMES}
    t0 = time.perf_counter()
    res = q.fit(car, log, init=start)
    t_qcar = time.perf_counter() - t0

    print(
        f"\n{'':6s}{'SINDy rel err':>15s}{'SINDy rms err':>15s}{'qcar rel err':>15s}"
        f"{'qcar rel stderr':>17s}"
    )
    rel_s = {n: (est[n] - truth[n]) / truth[n] for n in NAMES}
    rel_q = {n: (res.params[n] - truth[n]) / truth[n] for n in NAMES}
    se_q = {n: res.stderr[n] / truth[n] for n in NAMES}
    for n in NAMES:
        print(f"{n:6s}{rel_s[n]:15.2e}{scatter[n]:15.2e}{rel_q[n]:15.2e}{se_q[n]:17.2e}")
    print(f"(SINDy rms err: over {len(SEEDS)} noise draws; the rest: draw {SEEDS[0]})")
    print(
        f"time: SINDy {t_sindy:.2f} s (numpy, no start needed); qcar fit {t_qcar:.2f} s "
        f"(incl. compilation, from a 30 % wrong start; optimizer {res.optimizer})"
    )
    ratio = {n: abs(rel_s[n]) / max(abs(rel_q[n]), 1e-300) for n in NAMES}
    print("SINDy error / qcar error: " + ", ".join(f"{n} {ratio[n]:.3g}" for n in NAMES))
    out = {
        "machine": machine,
        "sindy_s": round(t_sindy, 3),
        "qcar_fit_s": round(t_qcar, 3),
        **{f"sindy_{n}_rel_err": rel_s[n] for n in NAMES},
        **{f"sindy_{n}_rms_rel_err_{len(SEEDS)}_draws": scatter[n] for n in NAMES},
        **{f"qcar_{n}_rel_err": rel_q[n] for n in NAMES},
        **{f"qcar_{n}_rel_stderr": se_q[n] for n in NAMES},
        "sindy_terms_kept": {eq: len(k) for eq, k in kept.items()},
        "qcar_warnings": len(res.warnings),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
