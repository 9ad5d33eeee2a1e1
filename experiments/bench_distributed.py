"""Benchmark: exact and closed-form sweeps across 1 and 2 processes (jax.distributed).

The same sweep (passenger car, z0 = 1 cm, harmonic balance with 3 harmonics on N
frequencies 2-150 rad/s; the order-3 closed form on 100 N frequencies) run:
1. in one process with one CPU device (the baseline),
2. in one process with 2 host CPU devices (``--xla_force_host_platform_device_count=2``,
   `exact_sweep`'s own sharding),
3. in 2 processes on localhost (`qcar_jax._distributed.initialize_distributed`, Gloo collectives),
   each solving half and all-gathering the whole (`distributed_exact_sweep`,
   `distributed_asymptotic_sweep`).
Each is timed warm (a first call compiles; best of 3 after a barrier), and the
2-process results are checked against the baseline. Prints the ratios, then one
JSON line. Run: python experiments/bench_distributed.py [N]
"""

from __future__ import annotations

import json
import os
import platform
import socket
import subprocess
import sys
import time

N_DEFAULT = 1000


def _worker(mode: str, n: int, pid: int, port: int) -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    if mode == "dist":
        from qcar_jax._distributed import initialize_distributed

        initialize_distributed(f"localhost:{port}", 2, pid, timeout_s=300)
    import numpy as np
    from jax.experimental import multihost_utils

    import qcar_jax as q
    from qcar_jax.steady._distributed import (
        distributed_asymptotic_sweep,
        distributed_exact_sweep,
    )

    car = q.QuarterCar.preset("passenger")
    om = np.linspace(2.0, 150.0, n)
    om_cf = np.linspace(2.0, 150.0, 100 * n)
    if mode == "dist":
        ex_fn = lambda: distributed_exact_sweep(car, om, 0.01, harmonics=3)
        cf_fn = lambda: distributed_asymptotic_sweep(car, om_cf, 0.01)
        sync = lambda: multihost_utils.sync_global_devices("bench")
    else:
        ex_fn = lambda: q.exact_sweep(car, om, 0.01, harmonics=3)
        cf_fn = lambda: jax.tree.map(np.asarray, q.asymptotic_sweep(car, om_cf, 0.01))
        sync = lambda: None
    out = {}
    for name, fn in (("exact", ex_fn), ("closed_form", cf_fn)):
        res = fn()  # compile
        best = np.inf
        for _ in range(3):
            sync()
            t0 = time.perf_counter()
            res = fn()
            best = min(best, time.perf_counter() - t0)
        out[name] = best
        out[name + "_cos"] = np.asarray(res.harmonics.cos)[:, 1, 0].tolist()
    out["devices"] = len(jax.devices())
    if pid == 0:
        print("RESULT " + json.dumps(out), flush=True)


def _run(mode: str, n: int, nproc: int) -> dict:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    if mode == "devices2":
        env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    procs = [
        subprocess.Popen(
            [sys.executable, __file__, "--worker", mode, str(n), str(i), str(port)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in range(nproc)
    ]
    outs = [p.communicate(timeout=1800)[0] for p in procs]
    for p, o in zip(procs, outs, strict=True):
        if p.returncode != 0:
            raise SystemExit(f"{mode} worker failed:\n{o[-3000:]}")
    line = [ln for ln in outs[0].splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT ") :])


def main() -> None:
    import numpy as np

    n = int(sys.argv[1]) if len(sys.argv) > 1 else N_DEFAULT
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"
    print(f"machine: {machine}; exact sweep of {n} omegas, closed form of {100 * n}")
    base = _run("single", n, 1)
    dev2 = _run("devices2", n, 1)
    dist = _run("dist", n, 2)
    for r, label in ((dev2, "2 devices"), (dist, "2 processes")):
        for k in ("exact", "closed_form"):
            d = np.max(np.abs(np.array(r[k + "_cos"]) - np.array(base[k + "_cos"])))
            assert d < 1e-12, (label, k, d)
    rows = (("1 process, 1 device", base), ("1 process, 2 devices", dev2), ("2 processes", dist))
    print(f"{'':24s}{'exact [s]':>12s}{'speed-up':>10s}{'closed form [s]':>17s}{'speed-up':>10s}")
    for label, r in rows:
        print(
            f"{label:24s}{r['exact']:12.3f}{base['exact'] / r['exact']:10.2f}"
            f"{r['closed_form']:17.4f}{base['closed_form'] / r['closed_form']:10.2f}"
        )
    out = {
        "machine": machine,
        "n_omega_exact": n,
        "n_omega_closed_form": 100 * n,
        "exact_1proc_s": base["exact"],
        "exact_2dev_s": dev2["exact"],
        "exact_2proc_s": dist["exact"],
        "exact_speedup_2proc": base["exact"] / dist["exact"],
        "exact_speedup_2dev": base["exact"] / dev2["exact"],
        "closed_form_1proc_s": base["closed_form"],
        "closed_form_2proc_s": dist["closed_form"],
        "closed_form_speedup_2proc": base["closed_form"] / dist["closed_form"],
        "closed_form_speedup_2dev": base["closed_form"] / dev2["closed_form"],
        "results_equal_to_1e-12": True,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        _worker(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]))
    else:
        main()
