"""Benchmark: optax L-BFGS (``optimizer="lbfgs"``) against Levenberg-Marquardt.

The 20 s, 1 kHz chirp of `experiments/bench_fit.py` (1 % noise on z, x1, x2, a1,
a2; start 30 % off), fitted in one run by both optimizers, plain estimator (the
optimizer's optimum is the answer): the whole `fit` (first call: with
compilation; then compiled) and the optimizer alone (`run_least_squares` from
the start, compiled), and how far L-BFGS lands from LM's optimum in standard
errors. Prints the table, then one JSON line. Run: python experiments/bench_lbfgs.py
"""

from __future__ import annotations

import json
import os
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import qcar_jax as q  # noqa: E402
from qcar_jax.identify._optimizers import run_least_squares  # noqa: E402

NAMES = ("k1", "k2", "c2", "mu1")
OFF = {"k1": 1.3, "k2": 0.7, "c2": 1.3, "mu1": 0.7}


def main():
    car = q.QuarterCar.preset("passenger")
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"
    print(f"machine: {machine}; jax {jax.__version__}")
    road = q.Chirp(z0=0.005, f0=0.5, f1=20.0, length_s=20.0)
    t = np.arange(20001) * 1e-3
    log, _ = q.synthetic_log(car, road, t, channels=("x1", "x2", "a1", "a2"), noise=0.01, seed=1)
    start = {n: float(getattr(car, n)) * OFF[n] for n in NAMES}
    kw = dict(init=start, estimator="plain")
    res, first, warm = {}, {}, {}
    for opt in ("lm", "lbfgs"):
        t0 = time.perf_counter()
        q.fit(car, log, optimizer=opt, **kw)
        first[opt] = time.perf_counter() - t0
    for opt in ("lm", "lbfgs"):
        t0 = time.perf_counter()
        res[opt] = q.fit(car, log, optimizer=opt, **kw)
        warm[opt] = time.perf_counter() - t0
    prob = res["lm"].problem
    alone, its = {}, {}
    for opt in ("lm", "lbfgs"):
        best = np.inf
        for _ in range(2):
            t0 = time.perf_counter()
            _, its[opt], _ = run_least_squares(
                opt, np.zeros(prob.n_unknowns), prob, 100, 1e-10, 1e-13, None, 0, None
            )
            best = min(best, time.perf_counter() - t0)
        alone[opt] = best
    lm, lb = res["lm"], res["lbfgs"]
    dev = {n: (lb.params[n] - lm.params[n]) / lm.stderr[n] for n in NAMES}
    dev_cr = {n: (lb.params[n] - lm.params[n]) / lm.stderr_cramer_rao[n] for n in NAMES}
    print(f"{'':8s}{'fit 1st [s]':>12s}{'fit [s]':>10s}{'optimizer [s]':>15s}{'iterations':>12s}")
    for opt in ("lm", "lbfgs"):
        print(f"{opt:8s}{first[opt]:12.2f}{warm[opt]:10.2f}{alone[opt]:15.2f}{its[opt]:12d}")
    print(
        "lbfgs - lm, in reported standard errors: " + ", ".join(f"{n} {dev[n]:+.2e}" for n in NAMES)
    )
    print(
        "             in Cramer-Rao standard errors: "
        + ", ".join(f"{n} {dev_cr[n]:+.2e}" for n in NAMES)
    )
    out = {
        "machine": machine,
        **{f"{o}_fit_first_s": first[o] for o in first},
        **{f"{o}_fit_s": warm[o] for o in warm},
        **{f"{o}_optimizer_s": alone[o] for o in alone},
        **{f"{o}_iterations": its[o] for o in its},
        "lbfgs_over_lm_fit": warm["lbfgs"] / warm["lm"],
        "lbfgs_over_lm_optimizer": alone["lbfgs"] / alone["lm"],
        "max_dev_stderr": max(abs(v) for v in dev.values()),
        "max_dev_cramer_rao": max(abs(v) for v in dev_cr.values()),
        "converged": lm.converged and lb.converged,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
