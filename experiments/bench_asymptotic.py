"""Throughput of the jitted closed-form steady state (`qcar_jax.asymptotic_sweep`).

Measures, for batches of 1e3 .. 1e7 frequencies (passenger preset, z0 = 1 cm):

- compile time (first call minus a steady call) and steady throughput [frequencies/s]
  after warm-up, for the order-3 closed form on one XLA device and sharded over all
  host devices (``--devices``, default 2 = one per core: ``jax.shard_map`` of the same
  jitted sweep, each device running its own chunked loop): with only the harmonics the
  sweep table holds (``diagnostics=False, tire_force=False``), with every diagnostic
  (the default), and with the lift-off amplitude too (``liftoff=True``, as `qcar sweep`);
- the harmonics-only staged path of before (same values, checked), in the same run;
- the figure that counts (issue 12): the time of the harmonics-only order-3 sweep over
  that of `linear_response` on the same grid, measured in the same run (target <= 2.5),
  call by call in turn; also for the harmonics alone (the SteadyState without its omega
  and z0 fields, which echo the inputs: XLA copies them into the outputs);
- baselines in the same run: the order-1 closed form (the linear response through the
  same code path), `qcar_jax.linear_response` (a bare jitted 2x2 complex solve), and a
  per-point NumPy loop (`numpy.linalg.solve` of the 2x2 complex linear system).

Wall-clock numbers depend on what else runs on the machine: the load average and the
process CPU time are reported too ("per CPU-s" = frequencies per second of CPU time).

Usage: python experiments/bench_asymptotic.py [--max-batch 1e7] [--devices 2] [--repeat 3]
The last line is one JSON object of headline figures.
"""

from __future__ import annotations

import argparse
import os
import sys

_ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
_ap.add_argument("--max-batch", type=float, default=1e7)
_ap.add_argument("--devices", type=int, default=2, help="host devices for the sharded run")
_ap.add_argument("--repeat", type=int, default=3)
_args = _ap.parse_args()
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={_args.devices}"
)

import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

from qcar_jax import QuarterCar, asymptotic_sweep, linear_response  # noqa: E402
from qcar_jax.steady._asymptotic import SWEEP_CHUNK, _sweep_jit  # noqa: E402


def timed(fn, *args, repeat):
    """(first-call seconds, best steady wall seconds, CPU seconds of that best call)."""
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t
    best, best_cpu = np.inf, np.inf
    for _ in range(repeat):
        c = time.process_time()
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        w = time.perf_counter() - t
        if w < best:
            best, best_cpu = w, time.process_time() - c
    return first, best, best_cpu


def paired_ratios(fa, fb, x, pairs: int) -> np.ndarray:
    """Wall-time ratios fa(x) / fb(x), call by call in turn (a b a b ...): on a machine
    whose speed drifts, each ratio compares two neighbouring calls."""
    out = []
    for _ in range(pairs):
        ts = []
        for fn in (fa, fb):
            t = time.perf_counter()
            jax.block_until_ready(fn(x))
            ts.append(time.perf_counter() - t)
        out.append(ts[0] / ts[1])
    return np.array(out)


def numpy_loop_linear(car: QuarterCar, omegas: np.ndarray, z0: float) -> np.ndarray:
    """Per-point NumPy reference: the 2x2 complex linear solve, one frequency at a time."""
    p = car.to_dict()
    _, _, kap = (float(v) for v in car.static_equilibrium())
    M = np.diag([p["m1"], p["m2"]])
    C = p["c2"] * np.array([[1.0, -1.0], [-1.0, 1.0]])
    K = np.array([[kap + p["k2"], -p["k2"]], [-p["k2"], p["k2"]]])
    out = np.empty((len(omegas), 2), complex)
    for i, w in enumerate(omegas):
        b = p["k2"] + 1j * w * p["c2"]
        f = z0 * np.array([p["m1"] * w * w - b, b])
        out[i] = np.linalg.solve(K - w * w * M + 1j * w * C, f)
    return out


def main() -> None:
    car = QuarterCar.preset("passenger")
    z0 = 0.01
    devs = jax.devices()
    nd = len(devs)
    mesh = Mesh(np.array(devs), ("x",))
    shard = NamedSharding(mesh, P("x"))

    def sweep(order, **kw):
        return jax.jit(lambda om: asymptotic_sweep(car, om, z0, order=order, **kw))

    def sharded(**kw):
        return jax.jit(
            jax.shard_map(
                lambda om: asymptotic_sweep(car, om, z0, order=3, **kw),
                mesh=mesh,
                in_specs=P("x"),
                out_specs=P("x"),
            )
        )

    bare = dict(diagnostics=False, tire_force=False)

    def staged(om):  # the harmonics-only path before the fused loops (same values)
        return _sweep_jit(
            car,
            om,
            z0,
            0.1,
            0.5,
            0.1,
            order=3,
            about="equilibrium",
            chunk=SWEEP_CHUNK,
            outputs=(False, False, False),
            fuse=False,
        )

    single3s = jax.jit(staged)
    sharded3, sharded3h = sharded(), sharded(**bare)
    single3, single1 = sweep(3), sweep(1)
    single3h, single3l = sweep(3, **bare), sweep(3, liftoff=True)
    # the harmonics alone (mean, cos, sin): without the SteadyState's omega and z0, the
    # inputs echoed (XLA copies them into the outputs: 16 of the 128 bytes written per
    # point), as `linear_response` returns only what it computes
    single3h_alone = jax.jit(lambda om: asymptotic_sweep(car, om, z0, order=3, **bare).harmonics)
    linear = jax.jit(lambda om: linear_response(car, om))

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"{nd} XLA host devices, jax {jax.__version__}; load average "
        f"{os.getloadavg()[0]:.2f} at start"
    )
    print(
        "order-3 closed form: harmonics = harmonics 0-3 of x1, x2 only (the sweep table's); "
        "full = + tire load, every diagnostic; +liftoff = + the lift-off amplitude"
    )
    hdr = (
        f"{'batch':>9} {'variant':>22} {'compile s':>10} {'wall s':>9} "
        f"{'freq/s':>10} {'per CPU-s':>10} {'vs linear':>9}"
    )
    print(hdr)
    sizes = [int(10**e) for e in range(3, 8) if 10**e <= _args.max_batch]
    res = {}
    for n in sizes:
        nn = n - n % nd
        om = jnp.linspace(1.0, 150.0, nn)
        om_sh = jax.device_put(om, shard)
        rows = []
        for name, fn, x in (
            ("linear_response", linear, om),
            ("order 1 (1 device)", single1, om),
            ("o3 harmonics (1 dev)", single3h, om),
            ("o3 harm. staged (before)", single3s, om),
            (f"o3 harmonics ({nd} dev)", sharded3h, om_sh),
            ("order 3 (1 device)", single3, om),
            (f"order 3 ({nd} devices)", sharded3, om_sh),
            ("o3 +liftoff (1 dev)", single3l, om),
        ):
            first, wall, cpu = timed(fn, x, repeat=_args.repeat)
            rows.append((name, first - wall, wall, nn / wall, nn / max(cpu, 1e-9)))
        lin_rate = rows[0][3]
        for name, comp, wall, rate, cpu_rate in rows:
            print(
                f"{nn:>9d} {name:>22} {comp:>10.2f} {wall:>9.4f} {rate:>10.3g} "
                f"{cpu_rate:>10.3g} {rate / lin_rate:>9.3f}"
            )
            res[(nn, name)] = (comp, rate, cpu_rate)
        sys.stdout.flush()
    # per-point NumPy loop baseline
    nl = 2000
    oml = np.linspace(1.0, 150.0, nl)
    t = time.perf_counter()
    ref = numpy_loop_linear(car, oml, z0)
    loop_rate = nl / (time.perf_counter() - t)
    H = np.asarray(linear_response(car, jnp.asarray(oml))) * z0
    assert np.allclose(H, ref, rtol=1e-10, atol=1e-16)
    big = sizes[-1] - sizes[-1] % nd
    r3 = res[(big, f"order 3 ({nd} devices)")]
    r31 = res[(big, "order 3 (1 device)")]
    h1 = res[(big, "o3 harmonics (1 dev)")]
    hn = res[(big, f"o3 harmonics ({nd} dev)")]
    lin = res[(big, "linear_response")]
    ratio = lin[1] / h1[1]  # time ratio on the same grid, same device count
    before = res[(big, "o3 harm. staged (before)")]
    ratio_before = lin[1] / before[1]
    om_big = jnp.linspace(1.0, 150.0, big)
    new_h, old_h = single3h(om_big).harmonics, single3s(om_big).harmonics
    diff = max(
        float(jnp.max(jnp.abs(getattr(new_h, f) - getattr(old_h, f))))
        / float(jnp.max(jnp.abs(getattr(old_h, f))))
        for f in ("mean", "cos", "sin")
    )
    hlo = single3h.lower(om_big).compile().as_text()
    loops = (hlo.count(" fusion("), hlo.count(" while("))
    hlo_s = single3s.lower(om_big).compile().as_text()
    loops_s = (hlo_s.count(" fusion("), hlo_s.count(" while("))
    print(
        f"harmonics only, fused loops vs staged (before), {big} points: time / linear_response "
        f"{ratio:.2f} vs {ratio_before:.2f}; max difference {diff:.1e} of each field's size; "
        f"HLO fusions / while loops {loops[0]} / {loops[1]} (before {loops_s[0]} / {loops_s[1]})"
    )
    # the target's figure: the ratio call by call in turn, median of 15 pairs, at each size
    paired, alone = {}, {}
    for n in sizes:
        om_n = jnp.linspace(1.0, 150.0, n - n % nd)
        r = paired_ratios(single3h, linear, om_n, 15)
        paired[n] = (float(np.median(r)), float(np.min(r)), float(np.max(r)))
        print(
            f"o3 harmonics (1 dev) / linear_response, {n} points, 15 calls each in turn: "
            f"median {paired[n][0]:.2f} (range {paired[n][1]:.2f}-{paired[n][2]:.2f})"
        )
        jax.block_until_ready(single3h_alone(om_n))  # compiled before it is timed
        ra = paired_ratios(single3h_alone, linear, om_n, 15)
        alone[n] = float(np.median(ra))
        print(
            f"  the harmonics alone (no omega, z0 echoed) / linear_response, {n} points: "
            f"median {alone[n]:.2f} (range {np.min(ra):.2f}-{np.max(ra):.2f})"
        )
    ratio_paired = paired[sizes[-1]][0]
    print(
        f"order 3, harmonics only, {big} points: paired median time / linear_response "
        f"{ratio_paired:.2f} (target <= 2.5)"
    )
    print(
        f"order 3, harmonics only, {big} points: {h1[1]:.3g} freq/s on 1 device, "
        f"{hn[1]:.3g} on {nd}; time / linear_response time = {ratio:.2f} (target <= 2.5); "
        f"every diagnostic: {max(r31[1], r3[1]):.3g} freq/s"
    )
    print(
        f"numpy per-point loop (linear 2x2 solve): {loop_rate:.3g} freq/s; order 3 on "
        f"{nd} devices is {r3[1] / loop_rate:.0f}x faster than the linear NumPy loop"
    )
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    best = max(v[1] for k, v in res.items() if k[1].startswith("order 3"))  # full
    out = {
        "machine": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "devices": nd,
        "batch_max": big,
        "order3_freq_per_s": r3[1],
        "order3_harmonics_freq_per_s": max(h1[1], hn[1]),
        "order3_harmonics_freq_per_s_1device": h1[1],
        "order3_harmonics_time_over_linear_response": ratio,
        "order3_harmonics_time_over_linear_response_paired_median": ratio_paired,
        "order3_harmonics_time_over_linear_response_paired_by_size": {
            str(n): v[0] for n, v in paired.items()
        },
        "order3_harmonics_alone_time_over_linear_response_paired_by_size": {
            str(n): v for n, v in alone.items()
        },
        "order3_harmonics_staged_before_time_over_linear_response": ratio_before,
        "order3_harmonics_fused_vs_staged_max_rel_diff": diff,
        "order3_harmonics_hlo_fusions": loops[0],
        "order3_harmonics_staged_hlo_fusions": loops_s[0],
        "order3_liftoff_freq_per_s_1device": res[(big, "o3 +liftoff (1 dev)")][1],
        "order3_freq_per_s_1device": r31[1],
        "order3_freq_per_cpu_s": r31[2],
        "order3_best_freq_per_s": best,
        "order3_compile_s": res[(sizes[0], "order 3 (1 device)")][0],
        "order1_freq_per_s": res[(big, "order 1 (1 device)")][1],
        "linear_response_freq_per_s": res[(big, "linear_response")][1],
        "numpy_loop_freq_per_s": loop_rate,
        "speedup_vs_numpy_loop": r3[1] / loop_rate,
        "load_average": os.getloadavg()[0],
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
