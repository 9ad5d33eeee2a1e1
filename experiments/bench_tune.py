"""Benchmark: suspension tuning and Pareto fronts (wall time including compilation).

Targets (issue 5): one tuning run < 20 s on 2 CPU cores including compile; a
50-point Pareto front < 60 s; (issue 12) the tension-limited tune <= 6 s cold. Each
configuration is timed cold (first call in this process: trace + compile + run) and
warm (a second call with new values, no recompilation). Baseline for the ratios: one
warm evaluation of the metrics and their gradient, i.e. the cost of a single
optimisation step. The cold time is mostly XLA compiling the solve, whose program
holds three evaluation sites of the metrics (docs/tuning.md, "Tuning").

Run: python experiments/bench_tune.py [--liftoff]   (last line: JSON of headline
figures; ``--liftoff`` adds comfort tuning with max_liftoff_probability = 0.03 on ISO D
at 20 m/s, about a minute cold)
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

from qcar_jax import QuarterCar, RoadSpectrum, pareto_front, road_metrics, tune  # noqa: E402


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(jax.tree_util.tree_leaves(out))
    return time.perf_counter() - t0, out


def main() -> None:
    car = QuarterCar.preset("passenger")
    sp = RoadSpectrum.iso8608("C", 20.0)
    sp2 = RoadSpectrum.iso8608("C", 25.0)
    sp_d = RoadSpectrum.iso8608("D", 20.0)

    step = eqx.filter_jit(
        jax.value_and_grad(
            lambda k2c2: (
                road_metrics(car.replace(k2=k2c2[0], c2=k2c2[1]), sp, nonlinear=False).rms_a2_wk
            )
        )
    )
    x = jax.numpy.array([2e4, 1500.0])
    x2 = jax.numpy.array([2.1e4, 1400.0])
    timed(lambda: step(x))
    t_step = min(timed(lambda: step(x2))[0] for _ in range(20))

    rows = []
    t_cold, r = timed(lambda: tune(car, sp, objective="weighted:0.5", max_travel=0.012))
    t_warm, _ = timed(
        lambda: tune(car.replace(m2=320.0), sp2, objective="weighted:0.3", max_travel=0.013)
    )
    rows.append(("tune k2,c2 + travel limit", t_cold, t_warm, bool(r.converged)))

    t_cold_t, rt = timed(
        lambda: tune(car, sp_d, objective="weighted:0.5", max_travel=0.02, max_tension=0.01)
    )
    t_warm_t, _ = timed(
        lambda: tune(car, sp_d, objective="weighted:0.6", max_travel=0.02, max_tension=0.01)
    )
    rows.append(("tune + tension limit (skew)", t_cold_t, t_warm_t, bool(rt.converged)))

    liftoff = "--liftoff" in sys.argv[1:]
    if liftoff:
        t_cold_l, rl = timed(
            lambda: tune(car, sp_d, objective="comfort", max_liftoff_probability=0.03)
        )
        t_warm_l, _ = timed(
            lambda: tune(car, sp_d, objective="weighted:0.9", max_liftoff_probability=0.03)
        )
        rows.append(("tune + lift-off limit", t_cold_l, t_warm_l, bool(rl.converged)))

    w = np.linspace(0.0, 1.0, 50)
    t_cold_p, P = timed(lambda: pareto_front(car, sp, w, max_travel=0.012))
    t_warm_p, _ = timed(lambda: pareto_front(car.replace(m2=320.0), sp, w, max_travel=0.012))
    rows.append(
        (
            "Pareto front, 50 weights",
            t_cold_p,
            t_warm_p,
            bool(np.all(P.converged) & np.all(P.satisfied)),
        )
    )

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"jax {jax.__version__} ({jax.default_backend()})"
    )
    print(f"baseline: one metrics+gradient evaluation (warm) = {1e3 * t_step:.3f} ms")
    print(f"{'configuration':<32}{'cold [s]':>10}{'warm [s]':>10}{'warm/step':>12}  ok")
    for name, c, wm, ok in rows:
        print(f"{name:<32}{c:>10.2f}{wm:>10.3f}{wm / t_step:>12.0f}  {ok}")
    print(
        f"targets: tune < 20 s cold ({'met' if t_cold < 20 else 'MISSED'}), "
        f"50-point Pareto < 60 s cold ({'met' if t_cold_p < 60 else 'MISSED'}), "
        f"tension-limited tune <= 6 s cold ({'met' if t_cold_t <= 6 else 'MISSED'})"
    )
    extra = {}
    if liftoff:
        extra = {
            "tune_liftoff_cold_s": round(t_cold_l, 3),
            "tune_liftoff_warm_s": round(t_warm_l, 3),
        }
    print(
        json.dumps(
            {
                **extra,
                "tune_cold_s": round(t_cold, 3),
                "tune_warm_s": round(t_warm, 4),
                "tune_tension_cold_s": round(t_cold_t, 3),
                "tune_tension_warm_s": round(t_warm_t, 4),
                "pareto50_cold_s": round(t_cold_p, 3),
                "pareto50_warm_s": round(t_warm_p, 4),
                "metrics_grad_step_ms": round(1e3 * t_step, 4),
                "cpus": os.cpu_count(),
            }
        )
    )


if __name__ == "__main__":
    main()
