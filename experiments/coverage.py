"""Coverage of the reported standard errors: plain, bias-corrected and errors-in-variables fits.

Many noise draws of the same log (1 % white noise, of each channel's standard deviation, on
z, x1, x2, a1, a2), each fitted from a 30 % wrong start (k1, c2 high; k2, mu1 low) by

- ``plain``: least squares driven by the measured z, no bias correction;
- ``corrected``: the same with the first-order errors-in-variables bias correction;
- ``eiv``: the errors-in-variables estimator (the profile estimated jointly).

For each estimator and parameter: the Monte-Carlo scatter over the mean reported standard
error (ideal 1), the fraction of draws with the truth within 2 and 3 reported standard errors
(ideal 95.4 %, 99.7 %), the mean bias in standard errors (ideal 0), and the scatter over the
joint Cramér-Rao bound. Two logs: the chirp of experiments/bench_fit.py (z0 = 5 mm,
0.5-20 Hz, 1 kHz) and an ISO 8608 class C random road at 20 m/s (500 Hz), both of
``--duration`` seconds (default 20).

Run: python experiments/coverage.py [--draws 100] [--duration 20] [--logs chirp,road]
[--budget SECONDS] (stop each log's draws after that time; each draw is fitted by every
estimator). Prints a table per log, then one line of JSON.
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

import qcar_jax as q  # noqa: E402

NAMES = ("k1", "k2", "c2", "mu1")
OFF = {"k1": 1.3, "k2": 0.7, "c2": 1.3, "mu1": 0.7}
CH = ("x1", "x2", "a1", "a2")
ESTIMATORS = {
    "plain": dict(estimator="plain", bias_correction=False),
    "corrected": dict(estimator="plain", bias_correction=True),
    "eiv": dict(estimator="eiv"),
}


def truth_log(car, kind: str, duration: float):
    """Noise-free samples {t, z, channels} of the chirp or the random-road log."""
    if kind == "chirp":
        road = q.Chirp(z0=0.005, f0=0.5, f1=20.0, length_s=duration)
        t = np.arange(int(round(duration * 1000)) + 1) * 1e-3
    else:
        road = q.ISO8608.make("C", 20.0, 7)
        t = np.arange(int(round(duration * 500)) + 1) * 2e-3
    _, truth = q.synthetic_log(car, road, t, channels=CH, noise=0.0)
    return truth


def noisy(truth, seed: int):
    rng = np.random.default_rng(seed)
    out = {c: truth[c] + 0.01 * np.std(truth[c]) * rng.standard_normal(len(truth["t"])) for c in CH}
    z = truth["z"] + 0.01 * np.std(truth["z"]) * rng.standard_normal(len(truth["t"]))
    return q.make_log(truth["t"], z, out)


def summarize(est, se, joint, truth) -> dict:
    """Coverage figures per parameter from arrays (draws, P)."""
    err = est - truth
    return {
        n: {
            "scatter_over_stderr": float(np.std(err[:, j], ddof=1) / np.mean(se[:, j])),
            "within_2se": float(np.mean(np.abs(err[:, j]) < 2 * se[:, j])),
            "within_3se": float(np.mean(np.abs(err[:, j]) < 3 * se[:, j])),
            "mean_bias_in_se": float(np.mean(err[:, j] / se[:, j])),
            "scatter_over_joint_bound": float(np.std(err[:, j], ddof=1) / np.mean(joint[:, j])),
            "rel_scatter": float(np.std(err[:, j], ddof=1) / abs(truth[j])),
        }
        for j, n in enumerate(NAMES)
    }


def run_log(car, kind: str, draws: int, duration: float, estimators, budget_s=None) -> dict:
    """Fit every draw with every estimator (draw by draw, so that a time budget
    ``budget_s`` [s] that stops the draws early leaves the estimators comparable)."""
    truth = truth_log(car, kind, duration)
    start = {n: float(getattr(car, n)) * OFF[n] for n in NAMES}
    tv = np.array([float(getattr(car, n)) for n in NAMES])
    rec = {name: {"est": [], "se": [], "joint": [], "secs": [], "conv": []} for name in estimators}
    t_begin = time.perf_counter()
    for seed in range(draws):
        log = noisy(truth, 1000 + seed)
        for name in estimators:
            t0 = time.perf_counter()
            r = q.fit(car, log, init=start, **ESTIMATORS[name])
            d = rec[name]
            d["secs"].append(time.perf_counter() - t0)
            d["est"].append([r.params[n] for n in NAMES])
            d["se"].append([r.stderr[n] for n in NAMES])
            d["joint"].append([r.stderr_cramer_rao_joint.get(n, np.nan) for n in NAMES])
            d["conv"].append(bool(r.converged))
        elapsed = time.perf_counter() - t_begin
        print(f"{kind}: draw {seed + 1}/{draws} done, {elapsed:.0f} s", flush=True)
        if budget_s is not None and elapsed > budget_s and seed + 1 >= 3:
            break
    out = {}
    for name in estimators:
        d = rec[name]
        n_draws = len(d["est"])
        s = summarize(np.array(d["est"]), np.array(d["se"]), np.array(d["joint"]), tv)
        s["seconds_per_fit"] = float(np.median(d["secs"]))
        s["draws"] = n_draws
        s["converged"] = int(np.sum(d["conv"]))
        out[name] = s
        print(
            f"\n{kind}, {name}: {n_draws} draws ({s['converged']} converged), "
            f"{s['seconds_per_fit']:.1f} s per fit (median)"
        )
        print(
            f"{'':5s}{'scat/se':>9s}{'in 2se':>8s}{'in 3se':>8s}{'bias/se':>9s}{'scat/joint':>11s}"
        )
        for n in NAMES:
            d = s[n]
            print(
                f"{n:5s}{d['scatter_over_stderr']:9.2f}{d['within_2se']:8.2f}"
                f"{d['within_3se']:8.2f}{d['mean_bias_in_se']:9.2f}"
                f"{d['scatter_over_joint_bound']:11.2f}"
            )
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=100)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--logs", default="chirp,road")
    ap.add_argument("--estimators", default=",".join(ESTIMATORS))
    ap.add_argument(
        "--budget", type=float, default=None, help="stop a log's draws after this many seconds"
    )
    a = ap.parse_args()
    car = q.QuarterCar.preset("passenger")
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"
    print(f"machine: {machine}; {a.draws} draws, {a.duration:g} s logs")
    res = {
        kind: run_log(car, kind, a.draws, a.duration, a.estimators.split(","), a.budget)
        for kind in a.logs.split(",")
    }
    print(json.dumps({"machine": machine, "draws": a.draws, "duration_s": a.duration} | res))


if __name__ == "__main__":
    main()
