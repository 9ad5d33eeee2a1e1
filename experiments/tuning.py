"""Experiment: suspension tuning of the passenger car on an ISO 8608 class C road.

1. Pareto front comfort (rms_a2_wk) vs road holding (rms_tire_load) under a
   working-space limit, 41 weights in one vmapped call.
2. The weighted:0.5 optimum against a brute-force 161 x 161 grid over the bounds
   (objective map, feasible region, grid optimum).
3. Validation by simulation: the optimum (and the initial design) simulated on
   a 300 s realisation of the road; simulated metrics with batch-means
   standard errors against the frequency-domain ones.

Run: python experiments/tuning.py [--out-dir DIR]  (writes tuning.png, tuning.json)
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from qcar_jax import (  # noqa: E402
    ISO8608,
    METRIC_NAMES,
    QuarterCar,
    RoadSpectrum,
    pareto_front,
    road_metrics,
    simulated_metrics,
    tune,
)

TRAVEL = 0.012
W = 0.5


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out-dir", default="experiments/out")
    ap.add_argument("--t1", type=float, default=300.0, help="simulated seconds")
    a = ap.parse_args()
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    car = QuarterCar.preset("passenger")
    road = ISO8608.make("C", 20.0, 7, components=600)
    sp = RoadSpectrum.from_road(road)
    m0 = road_metrics(car, sp, nonlinear=False)
    scales = (float(m0.rms_a2_wk), float(m0.rms_tire_load))

    t0 = time.perf_counter()
    res = tune(car, sp, objective=W, max_travel=TRAVEL, scales=scales)
    t_tune = time.perf_counter() - t0
    t0 = time.perf_counter()
    ws = np.linspace(0, 1, 41)
    front = pareto_front(car, sp, ws, max_travel=TRAVEL, scales=scales)
    t_front = time.perf_counter() - t0

    # brute-force grid
    @eqx.filter_jit
    def grid(k2, c2):
        def one(k, c):
            m = road_metrics(car.replace(k2=k, c2=c), sp, nonlinear=False)
            return (
                W * m.rms_a2_wk / scales[0] + (1 - W) * m.rms_tire_load / scales[1],
                m.rms_travel,
            )

        return jax.vmap(one)(k2, c2)

    lk = np.linspace(np.log(4e3), np.log(1e5), 161)
    lc = np.linspace(np.log(300.0), np.log(7500.0), 161)
    K, C = np.meshgrid(np.exp(lk), np.exp(lc), indexing="ij")
    t0 = time.perf_counter()
    J, T = (
        np.asarray(x).reshape(K.shape) for x in grid(jnp.asarray(K.ravel()), jnp.asarray(C.ravel()))
    )
    t_grid = time.perf_counter() - t0
    Jf = np.where(T <= TRAVEL, J, np.inf)
    ig = np.unravel_index(np.argmin(Jf), J.shape)

    # validation by simulation
    t0 = time.perf_counter()
    sim_opt, se_opt, _ = simulated_metrics(res.car, road, a.t1, batches=10)
    sim_ini, se_ini, _ = simulated_metrics(car, road, a.t1, batches=10)
    t_sim = time.perf_counter() - t0
    fd_opt, fd_ini = res.metrics.to_dict(), road_metrics(car, sp).to_dict()

    print(
        f"tune: {t_tune:.2f} s, Pareto 41: {t_front:.2f} s, grid 161^2: {t_grid:.2f} s, "
        f"simulations 2 x {a.t1:g} s: {t_sim:.1f} s"
    )
    print(
        f"optimum   k2 = {float(res.values[0]):10.2f} N/m, c2 = {float(res.values[1]):8.2f} "
        f"N s/m, J = {float(res.objective):.6f}, travel = {float(res.metrics.rms_travel):.6f}"
    )
    print(
        f"grid best k2 = {K[ig]:10.2f} N/m, c2 = {C[ig]:8.2f} N s/m, J = {Jf[ig]:.6f} "
        f"(tuned is {100 * (Jf[ig] / float(res.objective) - 1):.3f} % better)"
    )
    print(f"{'metric':<20}{'freq. domain':>14}{'simulated':>14}{'s.e.':>11}{'z':>7}")
    rows = {}
    for k in METRIC_NAMES:
        e, s, f = float(sim_opt[k]), float(se_opt[k]), fd_opt[k]
        z = (e - f) / s if s > 0 else float("nan")
        rows[k] = {
            "frequency_domain": f,
            "simulated": e,
            "stderr": s,
            "z": z,
            "initial_frequency_domain": fd_ini[k],
            "initial_simulated": float(sim_ini[k]),
        }
        print(f"{k:<20}{f:>14.6g}{e:>14.6g}{s:>11.3g}{z:>7.2f}")

    fig, ax = plt.subplots(1, 3, figsize=(16, 4.8))
    x = np.asarray(front.metrics.rms_tire_load)
    y = np.asarray(front.metrics.rms_a2_wk)
    sc = ax[0].scatter(x, y, c=ws, cmap="viridis", s=16)
    ax[0].plot(x, y, color="0.6", lw=0.8)
    fig.colorbar(sc, ax=ax[0], label="comfort weight W")
    ax[0].plot(
        fd_ini["rms_tire_load"],
        fd_ini["rms_a2_wk"],
        "s",
        color="tab:red",
        label="initial (passenger)",
    )
    ax[0].plot(
        fd_opt["rms_tire_load"],
        fd_opt["rms_a2_wk"],
        "*",
        ms=14,
        mec="k",
        color="tab:orange",
        label=f"optimum W = {W}",
    )
    ax[0].errorbar(
        float(sim_opt.rms_tire_load),
        float(sim_opt.rms_a2_wk),
        xerr=2 * float(se_opt.rms_tire_load),
        yerr=2 * float(se_opt.rms_a2_wk),
        fmt="o",
        mfc="none",
        color="k",
        label="simulated (±2 s.e.)",
    )
    ax[0].set_xlabel("rms_tire_load [N]")
    ax[0].set_ylabel("rms_a2_wk [m/s²]")
    ax[0].set_title(f"Pareto front, ISO C at 20 m/s, rms_travel ≤ {TRAVEL} m")
    ax[0].legend(fontsize=8)
    cs = ax[1].contourf(np.log10(K), np.log10(C), np.log10(J), 30, cmap="magma_r")
    fig.colorbar(cs, ax=ax[1], label="log10 J")
    ax[1].contour(np.log10(K), np.log10(C), T, levels=[TRAVEL], colors="c")
    ax[1].plot(np.log10(K[ig]), np.log10(C[ig]), "bx", ms=10, mew=2, label="grid optimum")
    ax[1].plot(
        np.log10(float(res.values[0])),
        np.log10(float(res.values[1])),
        "*",
        color="tab:orange",
        ms=12,
        mec="k",
        label="tuned",
    )
    ax[1].plot(
        np.log10(np.asarray(front.values[:, 0])),
        np.log10(np.asarray(front.values[:, 1])),
        ".",
        color="tab:green",
        ms=4,
        label="Pareto designs",
    )
    ax[1].set_xlabel("log10 k2 [N/m]")
    ax[1].set_ylabel("log10 c2 [N s/m]")
    ax[1].set_title("objective W = 0.5 on the bounds; cyan: travel limit")
    ax[1].legend(fontsize=8, loc="upper left")
    names = [k for k in METRIC_NAMES if k != "rms_tire_load_rel" and rows[k]["stderr"] > 0]
    zs = [rows[k]["z"] for k in names]
    ax[2].axhspan(-2, 2, color="0.9")
    ax[2].axhline(0, color="k", lw=0.8)
    ax[2].plot(range(len(names)), zs, "o", color="tab:blue", ms=9)
    ax[2].set_ylim(-4, 4)
    ax[2].set_xticks(range(len(names)), names, rotation=30, fontsize=8)
    ax[2].set_ylabel("(simulated - frequency domain) / s.e.")
    ax[2].set_title(f"validation: {a.t1:g} s simulation of the optimum")
    fig.tight_layout()
    fig.savefig(out / "tuning.png", dpi=120)
    (out / "tuning.json").write_text(
        json.dumps(
            {
                "optimum": {
                    "k2": float(res.values[0]),
                    "c2": float(res.values[1]),
                    "objective": float(res.objective),
                },
                "grid_optimum": {
                    "k2": float(K[ig]),
                    "c2": float(C[ig]),
                    "objective": float(Jf[ig]),
                },
                "validation": rows,
                "seconds": {
                    "tune": t_tune,
                    "pareto41": t_front,
                    "grid": t_grid,
                    "simulation": t_sim,
                },
            },
            indent=2,
        )
    )
    print(f"wrote {out / 'tuning.png'}, {out / 'tuning.json'}")


if __name__ == "__main__":
    main()
