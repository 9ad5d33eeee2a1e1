"""Experiment: identify k1, k2, c2, mu1 from synthetic noisy logs.

Three logs of the passenger car (chirp z0 = 5 mm 0.5-20 Hz over 10 s; ISO
8608 class C road at 20 m/s for 10 s; a 5 cm, 1 m bump at 5 m/s in 3 s),
sampled at 500 Hz, with 1 % noise (of each channel's standard deviation) on
z, x1, x2, a1 and a2. For each: a fit from a 30 % wrong start with its
residual plot; then a Monte Carlo over fresh noise realisations comparing
the scatter of the estimates with the reported standard errors (sandwich
estimator, z-noise included) and with the Cramér-Rao bound (measurement noise
only), and the bias before and after the errors-in-variables correction.

Writes figures to --out-dir (default out/identify_from_logs, git-ignored) and prints a table;
the last line is a JSON summary. Run: python experiments/identify_from_logs.py
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import qcar_jax as q  # noqa: E402

NAMES = ("k1", "k2", "c2", "mu1")
OFF = {"k1": 1.3, "k2": 0.7, "c2": 1.3, "mu1": 0.7}
CH = ("x1", "x2", "a1", "a2")


def roads():
    return {
        "chirp": (q.Chirp(z0=0.005, f0=0.5, f1=20.0, length_s=10.0), 10.0),
        "iso8608_C": (q.ISO8608.make("C", 20.0, seed=3, components=400), 10.0),
        "bump": (q.Bump(height=0.05, length=1.0, speed=5.0, start=0.5), 3.0),
    }


def noisy(truth, t, seed):
    rng = np.random.default_rng(seed)
    out = {c: truth[c] + 0.01 * np.std(truth[c]) * rng.standard_normal(len(t)) for c in ("z",) + CH}
    return q.make_log(t, out["z"], {c: out[c] for c in CH}, name=f"seed{seed}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out-dir", default=str(Path(__file__).resolve().parents[1] / "out" / "identify_from_logs")
    )
    ap.add_argument("--mc", type=int, default=20, help="Monte-Carlo realisations per log")
    args = ap.parse_args()
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    car = q.QuarterCar.preset("passenger")
    tv = np.array([float(getattr(car, n)) for n in NAMES])
    start = {n: float(getattr(car, n)) * OFF[n] for n in NAMES}
    summary = {}
    for name, (road, dur) in roads().items():
        t = np.arange(int(dur * 500) + 1) / 500.0
        t0 = time.perf_counter()
        _, truth = q.synthetic_log(car, road, t, channels=CH, noise=0.0)
        log = noisy(truth, t, 0)
        res = q.fit(car, log, init=start)
        t_fit = time.perf_counter() - t0
        q.plot_fit(res, [log], str(out_dir / f"fit_{name}.png"))
        est, se = [], []
        raw = []
        se_cr = []
        for s in range(1, args.mc + 1):
            r = q.fit(car, noisy(truth, t, s), continuation=False)
            est.append([r.params[n] for n in NAMES])
            raw.append([r.params[n] - r.bias_correction.get(n, 0.0) for n in NAMES])
            se.append([r.stderr[n] for n in NAMES])
            se_cr.append([r.stderr_cramer_rao[n] for n in NAMES])
        est, raw, se, se_cr = map(np.asarray, (est, raw, se, se_cr))
        mse = se.mean(axis=0)
        row = {
            "first_fit": {
                n: {
                    "value": res.params[n],
                    "stderr": res.stderr[n],
                    "z_score": (res.params[n] - tv[i]) / res.stderr[n],
                }
                for i, n in enumerate(NAMES)
            },
            "first_fit_warnings": res.warnings,
            "first_fit_s": t_fit,
            "scatter_over_stderr": dict(zip(NAMES, est.std(0, ddof=1) / mse, strict=True)),
            "scatter_over_cramer_rao": dict(
                zip(NAMES, est.std(0, ddof=1) / se_cr.mean(0), strict=True)
            ),
            "bias_over_stderr_raw": dict(zip(NAMES, (raw.mean(0) - tv) / mse, strict=True)),
            "bias_over_stderr_corrected": dict(zip(NAMES, (est.mean(0) - tv) / mse, strict=True)),
            "rel_stderr": dict(zip(NAMES, mse / tv, strict=True)),
        }
        summary[name] = row
        print(
            f"\n== {name}: {len(t)} samples, first fit {t_fit:.1f} s "
            f"(incl. data generation), warnings {res.warnings}"
        )
        print(
            f"{'':5s}{'rel err':>11s}{'rel se':>11s}{'z':>7s}{'scat/se':>9s}"
            f"{'scat/CR':>9s}{'bias raw':>10s}{'bias corr':>10s}  (bias in se)"
        )
        for i, n in enumerate(NAMES):
            print(
                f"{n:5s}{(res.params[n] - tv[i]) / tv[i]:11.2e}{mse[i] / tv[i]:11.2e}"
                f"{row['first_fit'][n]['z_score']:7.2f}"
                f"{row['scatter_over_stderr'][n]:9.2f}{row['scatter_over_cramer_rao'][n]:9.2f}"
                f"{row['bias_over_stderr_raw'][n]:10.2f}"
                f"{row['bias_over_stderr_corrected'][n]:10.2f}"
            )
        summary[name]["_mc"] = (est, se)

    # estimates with error bars against the truth
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(13, 3.6))
    for j, n in enumerate(NAMES):
        ax = axes[j]
        for i, row in enumerate(summary.values()):
            est, se = row["_mc"]
            rel = (est[:, j] - tv[j]) / tv[j]
            x = i + np.linspace(-0.3, 0.3, len(rel))
            ax.errorbar(x, rel, yerr=se[:, j] / tv[j], fmt=".", ms=3, lw=0.6, color=f"C{i}")
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xticks(range(len(summary)), list(summary), rotation=20, fontsize=8)
        ax.set_title(f"{n}: (estimate - truth)/truth, ±1 stderr", fontsize=9)
    fig.tight_layout()
    from qcar_jax._io import save_figure

    save_figure(fig, out_dir / "estimates_vs_truth.png")
    plt.close(fig)
    for row in summary.values():
        del row["_mc"]
    print(f"\nfigures in {out_dir}")
    print(
        json.dumps(
            {
                k: {kk: vv for kk, vv in v.items() if kk != "first_fit_warnings"}
                for k, v in summary.items()
            }
        )
    )


if __name__ == "__main__":
    main()
