"""Profile of the errors-in-variables fit of the 20 s, 1 kHz chirp: where the first call's
time goes (compilation against running), stage by stage.

The log and start of experiments/bench_fit.py (passenger car, chirp z0 = 5 mm, 0.5-20 Hz,
1 % noise on z, x1, x2, a1, a2, 30 % wrong start). The stages of `qcar_jax.fit` are wrapped
with timers; compilation time is the sum of JAX's own monitoring events (tracing, lowering,
backend compilation, persistent-cache reads) during each stage. Two calls in one fresh
process: the first (compiling) and the second (compiled).

Run: python experiments/profile_eiv.py [--cache DIR] [--estimator eiv|plain] [--calls 2]
(``--cache``: the persistent compilation cache, e.g. to measure a warm-cache first call).
Prints a table per call, then one line of JSON.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import qcar_jax as q  # noqa: E402
from qcar_jax.identify import _eiv as E  # noqa: E402
from qcar_jax.identify import _fit as F  # noqa: E402
from qcar_jax.identify import _uncertainty as U  # noqa: E402

NAMES = ("k1", "k2", "c2", "mu1")
OFF = {"k1": 1.3, "k2": 0.7, "c2": 1.3, "mu1": 0.7}
COMPILE = collections.Counter()  # seconds per JAX monitoring event
STAGES: dict[str, list] = collections.defaultdict(lambda: [0, 0.0, 0.0])  # calls, s, compile s


def _listener(event, duration, **_):
    if "compil" in event or "trace" in event or "lower" in event or "mlir" in event:
        COMPILE[event] += duration


def compile_seconds() -> float:
    return sum(v for k, v in COMPILE.items() if "cache_retrieval" not in k) + COMPILE.get(
        "/jax/compilation_cache/cache_retrieval_time_sec", 0.0
    )


def wrap(mod, name, label=None):
    fn = getattr(mod, name)
    label = label or name

    @functools.wraps(fn)
    def timed(*a, **k):
        t0, c0 = time.perf_counter(), compile_seconds()
        try:
            return fn(*a, **k)
        finally:
            st = STAGES[label]
            st[0] += 1
            st[1] += time.perf_counter() - t0
            st[2] += compile_seconds() - c0

    setattr(mod, name, timed)


STAGE_LIST = (
    (F, "_optimize", "plain stage: LM (+ retries)"),
    (F, "_auto_initial_state", "initial-state test"),
    (F, "stage_uncertainty", "  stage uncertainty (joint bound)"),
    (F, "fit_uncertainty", "  stage uncertainty (sandwich)"),
    (F, "apply_bias_correction", "bias correction"),
    (F, "_eiv_stage", "EIV stage"),
    (F, "eiv_solve", "  eiv_solve"),
    (E, "schur_terms", "    schur_terms"),
    (E, "tangent", "      tangent"),
    (E, "profile_solve", "      profile_solve (CG)"),
    (E, "_joint_loss", "    trial residuals"),
    (F, "eiv_uncertainty", "  eiv_uncertainty (model error)"),
    (F, "tension_warning", "tension warning"),
    (U, "model_error_shift", "  model error (plain)"),
)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default=None, help="persistent compilation cache folder")
    ap.add_argument("--estimator", default="eiv")
    ap.add_argument("--calls", type=int, default=2)
    ap.add_argument("--duration", type=float, default=20.0)
    a = ap.parse_args()
    if a.cache:
        jax.config.update("jax_compilation_cache_dir", a.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    jax.monitoring.register_event_duration_secs_listener(_listener)
    for mod, name, label in STAGE_LIST:
        wrap(mod, name, label)
    car = q.QuarterCar.preset("passenger")
    start = {n: float(getattr(car, n)) * OFF[n] for n in NAMES}
    road = q.Chirp(z0=0.005, f0=0.5, f1=20.0, length_s=a.duration)
    t = np.arange(int(round(a.duration * 1000)) + 1) * 1e-3
    log, _ = q.synthetic_log(car, road, t, channels=("x1", "x2", "a1", "a2"), noise=0.01, seed=1)
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"
    print(f"machine: {machine}; cache {a.cache}; estimator {a.estimator}")
    out = {"machine": machine, "cache": a.cache, "estimator": a.estimator, "calls": []}
    for call in range(a.calls):
        STAGES.clear()
        c0, t0 = compile_seconds(), time.perf_counter()
        res = q.fit(car, log, init=start, estimator=a.estimator)
        total, comp = time.perf_counter() - t0, compile_seconds() - c0
        print(f"\ncall {call + 1}: {total:.2f} s, of which compilation {comp:.2f} s")
        print(f"{'stage':40s}{'calls':>6s}{'s':>8s}{'compile s':>11s}")
        for label, (n, s, c) in STAGES.items():
            print(f"{label:40s}{n:6d}{s:8.2f}{c:11.2f}")
        se = {n: res.stderr[n] for n in NAMES}
        out["calls"].append(
            {
                "seconds": round(total, 3),
                "compile_s": round(comp, 3),
                "stages": {k: [v[0], round(v[1], 3), round(v[2], 3)] for k, v in STAGES.items()},
                "params": dict(res.params),
                "stderr": se,
                "iterations": res.iterations,
            }
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
