"""Coverage of the reported standard errors: plain, bias-corrected and errors-in-variables fits.

Many noise draws of the same log (1 % white noise, of each channel's standard deviation, on
z and every channel fitted), each fitted from a 30 % wrong start (k1, c2 high; k2, mu1 low) by

- ``plain``: least squares driven by the measured z, no bias correction;
- ``corrected``: the same with the first-order errors-in-variables bias correction;
- ``eiv``: the errors-in-variables estimator (the profile estimated jointly).

The three share their common work (`qcar_jax.identify._fit.fit_estimators`): each starts
with the same least-squares fit driven by the measured z, so the optimizer runs once per
draw, and each result equals that of `qcar_jax.fit` with the estimator's options.

For each estimator and parameter: the Monte-Carlo scatter over the mean reported standard
error (ideal 1), the fraction of draws with the truth within 2 and 3 reported standard errors
(ideal 95.4 %, 99.7 %), the mean bias in standard errors (ideal 0), the scatter over the
joint Cramér-Rao bound, the mean reported relative stderr and the mean k1-mu1 correlation of
the reported covariance. Two logs: the chirp of experiments/bench_fit.py (z0 = 5 mm,
0.5-20 Hz, 1 kHz) and an ISO 8608 class C random road at 20 m/s (500 Hz), both of
``--duration`` seconds (default 20).

Run: python experiments/coverage.py [--draws 100] [--duration 20] [--logs chirp,road]
[--estimators plain,corrected,eiv] [--channels x1,x2,a1,a2] [--budget SECONDS]
[--out FILE.json]. The draws of the logs are interleaved (draw 1 of each log, then draw 2,
...), so a total time budget ``--budget`` (seconds for this invocation) stops them with
comparable counts. Every finished draw is written at once (atomically) to ``--out``
(default experiments/results/coverage_<logs>_<duration>s_<channels>.json); a run with the
same configuration resumes from it (``--fresh`` starts over). Prints a Markdown table per
log (the format of docs/fitting.md), then one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import qcar_jax as q  # noqa: E402
from qcar_jax._io import atomic_write_text  # noqa: E402
from qcar_jax.identify._fit import ESTIMATOR_OPTIONS, fit_estimators  # noqa: E402

NAMES = ("k1", "k2", "c2", "mu1")
OFF = {"k1": 1.3, "k2": 0.7, "c2": 1.3, "mu1": 0.7}
CH = ("x1", "x2", "a1", "a2")
RESULTS = Path(__file__).resolve().parent / "results"


def truth_log(car, kind: str, duration: float):
    """Noise-free samples {t, z, channels} of the chirp or the random-road log."""
    if kind == "chirp":
        road = q.Chirp(z0=0.005, f0=0.5, f1=20.0, length_s=duration)
        t = np.arange(int(round(duration * 1000)) + 1) * 1e-3
    elif kind == "road":
        road = q.ISO8608.make("C", 20.0, 7)
        t = np.arange(int(round(duration * 500)) + 1) * 2e-3
    else:
        raise SystemExit(f"unknown log {kind!r}: use chirp, road")
    _, truth = q.synthetic_log(car, road, t, channels=CH, noise=0.0)
    return truth


def noisy(truth, seed: int, channels=CH):
    """The log of draw ``seed``: 1 % white noise on z and each of ``channels``."""
    rng = np.random.default_rng(seed)
    n = len(truth["t"])
    out = {c: truth[c] + 0.01 * np.std(truth[c]) * rng.standard_normal(n) for c in channels}
    z = truth["z"] + 0.01 * np.std(truth["z"]) * rng.standard_normal(n)
    return q.make_log(truth["t"], z, out)


def record(res) -> dict:
    """What a draw keeps of one `FitResult`."""
    corr = np.asarray(res.correlation, dtype=float)
    return {
        "est": [res.params[n] for n in NAMES],
        "se": [res.stderr[n] for n in NAMES],
        "joint": [res.stderr_cramer_rao_joint.get(n, np.nan) for n in NAMES],
        "cr": [res.stderr_cramer_rao[n] for n in NAMES],
        "corr_k1_mu1": float(corr[0, 3]),
        "secs": float(res.seconds),
        "conv": bool(res.converged),
        "iterations": int(res.iterations),
        "warnings": list(res.warnings),
    }


def summarize(draws: list[dict], truth) -> dict:
    """Coverage figures per parameter over the draws (records of `record`)."""
    est, se, joint, cr = (np.array([d[k] for d in draws]) for k in ("est", "se", "joint", "cr"))
    err = est - truth
    out = {}
    for j, n in enumerate(NAMES):
        sc = float(np.std(err[:, j], ddof=1)) if len(draws) > 1 else np.nan
        out[n] = {
            "scatter_over_stderr": sc / float(np.mean(se[:, j])),
            "within_2se": float(np.mean(np.abs(err[:, j]) < 2 * se[:, j])),
            "within_3se": float(np.mean(np.abs(err[:, j]) < 3 * se[:, j])),
            "mean_bias_in_se": float(np.mean(err[:, j] / se[:, j])),
            "scatter_over_joint_bound": sc / float(np.mean(joint[:, j])),
            "rel_scatter": sc / abs(truth[j]),
            "rel_stderr": float(np.mean(se[:, j])) / abs(truth[j]),
            "rel_joint_bound": float(np.mean(joint[:, j])) / abs(truth[j]),
            "rel_cramer_rao": float(np.mean(cr[:, j])) / abs(truth[j]),
        }
    out["k1_mu1_corr"] = float(np.mean([d["corr_k1_mu1"] for d in draws]))
    out["seconds_per_fit"] = float(np.median([d["secs"] for d in draws]))
    out["draws"] = len(draws)
    out["converged"] = int(sum(d["conv"] for d in draws))
    return out


def tangent_stiffness(k1, mu1, W):
    """The tire's tangent stiffness at static equilibrium, kappa = k1 + 2 mu1 x1s [N/m],
    x1s = -2 W / (k1 + sqrt(k1^2 - 4 mu1 W)) (docs/model.md: F_t = k1 x1 + mu1 x1^2)."""
    x1s = -2 * W / (k1 + np.sqrt(k1**2 - 4 * mu1 * W))
    return k1 + 2 * mu1 * x1s


def kappa_summary(draws: list[dict], car) -> dict:
    """The tangent stiffness kappa over the draws: its relative Monte-Carlo scatter, its
    mean reported relative stderr (delta method on the reported k1-mu1 covariance) and
    the scatter over it."""
    W = (float(car.m1) + float(car.m2)) * float(car.g)
    k1t, mut = float(car.k1), float(car.mu1)
    kt = tangent_stiffness(k1t, mut, W)
    h1, h2 = 1e-6 * k1t, 1e-6 * abs(mut) + 1e-3
    g = np.array(
        [
            (tangent_stiffness(k1t + h1, mut, W) - tangent_stiffness(k1t - h1, mut, W)) / (2 * h1),
            (tangent_stiffness(k1t, mut + h2, W) - tangent_stiffness(k1t, mut - h2, W)) / (2 * h2),
        ]
    )
    est = np.array([tangent_stiffness(d["est"][0], d["est"][3], W) for d in draws])
    se = []
    for d in draws:
        s1, s4, c = d["se"][0], d["se"][3], d["corr_k1_mu1"]
        cov = np.array([[s1 * s1, c * s1 * s4], [c * s1 * s4, s4 * s4]])
        se.append(float(np.sqrt(max(g @ cov @ g, 0.0))))
    sc = float(np.std(est - kt, ddof=1)) if len(draws) > 1 else np.nan
    return {
        "kappa": kt,
        "rel_scatter": sc / kt,
        "rel_stderr": float(np.mean(se)) / kt,
        "scatter_over_stderr": sc / float(np.mean(se)),
        "mean_bias_in_se": float(np.mean((est - kt) / np.array(se))),
    }


def table(kind: str, summ: dict) -> str:
    """The Markdown table of one log (docs/fitting.md)."""
    head = ", ".join(
        f"{e}: {s['draws']} draws, {s['converged']} converged, {s['seconds_per_fit']:.1f} s/fit"
        for e, s in summ.items()
    )
    lines = [
        f"**{kind}** ({head})",
        "",
        "| estimator | parameter | scatter / stderr | within 2 se | within 3 se "
        "| mean bias / se | scatter / joint bound | rel. scatter | rel. stderr |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for e, s in summ.items():
        for n in NAMES:
            d = s[n]
            lines.append(
                f"| {e} | {n} | {d['scatter_over_stderr']:.2f} | {100 * d['within_2se']:.0f} % "
                f"| {100 * d['within_3se']:.0f} % | {d['mean_bias_in_se']:+.2f} "
                f"| {d['scatter_over_joint_bound']:.2f} | {d['rel_scatter']:.1e} "
                f"| {d['rel_stderr']:.1e} |"
            )
    corr = ", ".join(f"{e} {s['k1_mu1_corr']:+.4f}" for e, s in summ.items())
    lines.append(f"\nk1-mu1 correlation of the reported covariance (mean): {corr}")
    kap = "; ".join(
        f"{e} rel. scatter {s['kappa']['rel_scatter']:.1e}, rel. stderr "
        f"{s['kappa']['rel_stderr']:.1e} (ratio {s['kappa']['scatter_over_stderr']:.2f}, "
        f"bias {s['kappa']['mean_bias_in_se']:+.2f} se)"
        for e, s in summ.items()
    )
    lines.append(f"tangent stiffness k1 + 2 mu1 x1s: {kap}")
    return "\n".join(lines)


def _config(a) -> dict:
    return {
        "duration_s": a.duration,
        "channels": a.channels,
        "estimators": a.estimators,
        "noise": "1 % of each channel's std, z included",
        "start": OFF,
        "seed0": 1000,
    }


def _load(path: Path, config: dict, fresh: bool) -> dict:
    if path.exists() and not fresh:
        doc = json.loads(path.read_text())
        if doc.get("config") == config:
            return doc
        raise SystemExit(f"{path} holds another configuration: give --out or --fresh")
    return {"config": config, "draws": {}}


def run(car, kinds, a, path: Path) -> dict:
    """Fit the draws (interleaved over the logs), each written to ``path`` when done;
    stops after ``a.budget`` seconds. Returns the document {config, draws: {log: {seed:
    {estimator: record}}}}."""
    doc = _load(path, _config(a), a.fresh)
    chans, ests = tuple(a.channels.split(",")), a.estimators.split(",")
    truths = {k: truth_log(car, k, a.duration) for k in kinds}
    start = {n: float(getattr(car, n)) * OFF[n] for n in NAMES}
    t_begin = time.perf_counter()
    for i in range(a.draws):
        for kind in kinds:
            done = doc["draws"].setdefault(kind, {})
            if str(1000 + i) in done:
                continue
            t0 = time.perf_counter()
            res = fit_estimators(car, noisy(truths[kind], 1000 + i, chans), ests, init=start)
            done[str(1000 + i)] = {e: record(r) for e, r in res.items()}
            atomic_write_text(path, json.dumps(doc))
            el = time.perf_counter() - t_begin
            secs = ", ".join(f"{e} {r.seconds:.1f}" for e, r in res.items())
            print(
                f"{kind}: draw {i + 1}/{a.draws} ({len(done)} done), {time.perf_counter() - t0:.1f}"
                f" s ({secs}); {el:.0f} s in this run",
                flush=True,
            )
        if a.budget is not None and time.perf_counter() - t_begin > a.budget:
            print(f"budget of {a.budget:g} s spent after draw {i + 1}", flush=True)
            break
    return doc


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=100)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--logs", default="chirp,road")
    ap.add_argument("--estimators", default=",".join(ESTIMATOR_OPTIONS))
    ap.add_argument("--channels", default=",".join(CH), help="fitted channels besides z")
    ap.add_argument("--budget", type=float, default=None, help="seconds for this invocation")
    ap.add_argument("--out", default=None, help="results file (JSON; resumed)")
    ap.add_argument("--fresh", action="store_true", help="ignore an existing results file")
    ap.add_argument("--report", action="store_true", help="only summarise the results file")
    a = ap.parse_args()
    kinds = a.logs.split(",")
    tag = f"{'_'.join(kinds)}_{a.duration:g}s_{a.channels.replace(',', '')}"
    path = Path(a.out) if a.out else RESULTS / f"coverage_{tag}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    car = q.QuarterCar.preset("passenger")
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"
    print(f"machine: {machine}; {a.draws} draws, {a.duration:g} s logs, channels {a.channels}")
    doc = _load(path, _config(a), False) if a.report else run(car, kinds, a, path)
    tv = np.array([float(getattr(car, n)) for n in NAMES])
    res = {}
    for kind in kinds:
        draws = list(doc["draws"].get(kind, {}).values())
        if not draws:
            continue
        summ = {e: summarize([d[e] for d in draws], tv) for e in draws[0]}
        for e in summ:
            summ[e]["kappa"] = kappa_summary([d[e] for d in draws], car)
        res[kind] = summ
        print("\n" + table(kind, summ))
    print(json.dumps({"machine": machine, "results_file": str(path)} | _config(a) | res))


if __name__ == "__main__":
    main()
