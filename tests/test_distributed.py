"""Sweeps and fleet fits across processes (jax.distributed, Gloo CPU collectives).

Two local processes (subprocesses on a free localhost port) run
`distributed_exact_sweep`, `distributed_asymptotic_sweep` and
`fit_fleet_distributed`; every process must end with the whole result, equal to
the single-process computation in this (pytest) process to rounding. The shares
themselves are checked against their definition without any process started.
"""

import json
import os
import pickle
import socket
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from qcar_jax import Chirp, QuarterCar, asymptotic_sweep, exact_sweep, fit_fleet, synthetic_log
from qcar_jax._distributed import gather_objects, gather_rows, local_rows, share

OMEGAS = np.linspace(3.0, 90.0, 7)  # 7 points: shares of 4 and 3 (padded to 4)
OMEGAS_CF = np.linspace(2.0, 150.0, 101)
Z0 = 0.01
T = np.arange(201) * 5e-3  # 1 s at 200 Hz: a cheap fleet
ROAD = Chirp(z0=0.01, f0=0.5, f1=8.0, length_s=1.0)
SCALES = (1.0, 1.1, 0.9)  # three vehicles: k2, c2 scaled
FLEET_OPTS = dict(z_noise=False, bias_correction=False)

WORKER = textwrap.dedent(
    """
    import json, os, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    cache = os.environ.get("QCAR_TEST_CACHE_DIR")
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    from qcar_jax._distributed import initialize_distributed
    pid, port, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    initialize_distributed(f"localhost:{port}", 2, pid, timeout_s=120)
    import numpy as np
    from qcar_jax.steady._distributed import distributed_asymptotic_sweep, distributed_exact_sweep
    from qcar_jax.identify._fleet import fit_fleet_distributed
    spec = json.load(open(os.path.join(os.path.dirname(out), "spec.json")))
    from qcar_jax import QuarterCar
    car = QuarterCar.preset("passenger")
    om = np.array(spec["omegas"])
    ex = distributed_exact_sweep(car, om, spec["z0"], harmonics=3)
    cf = distributed_asymptotic_sweep(car, np.array(spec["omegas_cf"]), spec["z0"])
    import pickle
    with open(os.path.join(os.path.dirname(out), "fleet.pkl"), "rb") as f:
        cars, logs, init = pickle.load(f)  # the test's own logs (no simulation here)
    fl = fit_fleet_distributed(cars, logs, fit="k2,c2", init=init, **spec["fleet_opts"])
    np.savez(
        out,
        ex_mean=ex.harmonics.mean, ex_cos=ex.harmonics.cos, ex_sin=ex.harmonics.sin,
        ex_conv=ex.converged, ex_floquet=ex.stability.max_floquet,
        cf_cos=cf.harmonics.cos, cf_sin=cf.harmonics.sin, cf_mean=cf.harmonics.mean,
        fl_params=np.array([[r.params["k2"], r.params["c2"]] for r in fl]),
        fl_se=np.array([[r.stderr["k2"], r.stderr["c2"]] for r in fl]),
        n_proc=jax.process_count(),
    )
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _fleet_inputs(car):
    cars, logs = [], []
    for i, s in enumerate(SCALES):
        c = car.replace(k2=20000.0 * s, c2=1500.0 * s)
        lg, _ = synthetic_log(c, ROAD, T, channels=("x1", "a1", "a2"), noise=0.01, seed=10 + i)
        cars.append(c)
        logs.append(lg)
    init = [{"k2": 20000.0 * s * 1.1, "c2": 1500.0 * s * 0.9} for s in SCALES]
    return cars, logs, init


@pytest.fixture(scope="module")
def fleet(passenger):
    return _fleet_inputs(passenger)


@pytest.fixture(scope="module")
def two_processes(tmp_path_factory, fleet):
    """Run the worker in 2 processes; their saved results (one dict per process)."""
    d = tmp_path_factory.mktemp("dist")
    spec = dict(
        omegas=OMEGAS.tolist(),
        omegas_cf=OMEGAS_CF.tolist(),
        z0=Z0,
        fleet_opts=FLEET_OPTS,
    )
    (d / "spec.json").write_text(json.dumps(spec))
    with open(d / "fleet.pkl", "wb") as f:
        pickle.dump(fleet, f)
    (d / "worker.py").write_text(WORKER)
    port = _free_port()
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)  # one CPU device per process
    procs = [
        subprocess.Popen(
            [sys.executable, str(d / "worker.py"), str(i), str(port), str(d / f"out{i}.npz")],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in range(2)
    ]
    logs = []
    try:
        for p in procs:
            out, _ = p.communicate(timeout=600)
            logs.append(out)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, out in zip(procs, logs, strict=True):
        assert p.returncode == 0, out[-3000:]
    return [dict(np.load(d / f"out{i}.npz")) for i in range(2)]


@pytest.mark.slow
def test_two_processes_equal_one(two_processes, passenger, fleet):
    """Both processes hold the whole exact sweep, closed-form sweep and fleet fit,
    equal to the single-process results: sweeps to 1e-12 of z0 (the same
    per-point program in batches of another size: rounding only, ~1e-16 of the
    amplitudes), Floquet moduli to 1e-10, fleet estimates to 1e-6 of a standard
    error (LM iterations of identical arithmetic; batch size changes the
    vectorised rounding, ~1e-12 relative)."""
    ex = exact_sweep(passenger, OMEGAS, Z0, harmonics=3)
    cf = asymptotic_sweep(passenger, OMEGAS_CF, Z0)
    cars, logs, init = fleet
    fl = fit_fleet(cars, logs, fit="k2,c2", init=init, **FLEET_OPTS)
    ref_p = np.array([[r.params["k2"], r.params["c2"]] for r in fl])
    ref_se = np.array([[r.stderr["k2"], r.stderr["c2"]] for r in fl])
    for res in two_processes:
        assert int(res["n_proc"]) == 2
        assert np.array_equal(res["ex_conv"], np.asarray(ex.converged)) and ex.converged.all()
        for key, ref in (("mean", ex.harmonics.mean), ("cos", ex.harmonics.cos)):
            assert np.max(np.abs(res[f"ex_{key}"] - np.asarray(ref))) < 1e-12 * Z0, key
        assert np.max(np.abs(res["ex_sin"] - np.asarray(ex.harmonics.sin))) < 1e-12 * Z0
        fq = np.asarray(ex.stability.max_floquet)
        assert np.max(np.abs(res["ex_floquet"] - fq)) < 1e-10
        for key in ("mean", "cos", "sin"):
            ref = np.asarray(getattr(cf.harmonics, key))
            assert res[f"cf_{key}"].shape == ref.shape
            assert np.max(np.abs(res[f"cf_{key}"] - ref)) < 1e-12 * Z0, key
        assert res["fl_params"].shape == (len(SCALES), 2)
        assert np.max(np.abs(res["fl_params"] - ref_p) / ref_se) < 1e-6
        np.testing.assert_allclose(res["fl_se"], ref_se, rtol=1e-8)
    # and the fits found the truth (not a shared wrong answer): within 5 standard errors
    truth = np.array([[20000.0 * s, 1500.0 * s] for s in SCALES])
    assert np.all(np.abs(ref_p - truth) < 5 * ref_se)


def test_shares_cover_the_batch_once():
    """`share` blocks are contiguous, equal-length (m = ceil(n/P)), in process
    order, and cover 0..n-1 exactly once; `local_rows` pads with the last row."""
    for n in (1, 2, 5, 7, 64):
        for count in (1, 2, 3, 4):
            seen = []
            for i in range(count):
                a, b, m = share(n, i, count)
                assert m == -(-n // count) and 0 <= b - a <= m
                seen += list(range(a, b))
                rows = local_rows(np.arange(n), n, i, count)
                assert rows.shape == (m,)
                assert list(rows[: b - a]) == list(range(a, b))
                assert np.all(rows[b - a :] == n - 1)
            assert seen == list(range(n))


def test_one_process_gathers_are_identity():
    """With one process the gathers run no collective: cut to n, unchanged."""
    assert jax.process_count() == 1
    tree = {"a": np.arange(6.0).reshape(3, 2), "b": np.array([True, False, True])}
    out = gather_rows(tree, 2)
    assert np.array_equal(out["a"], tree["a"][:2]) and np.array_equal(out["b"], [True, False])
    assert gather_objects([1, "x"]) == [1, "x"]


def test_distributed_sweep_one_process_is_the_sweep(passenger):
    """`distributed_asymptotic_sweep` in a single process equals `asymptotic_sweep`
    exactly (the same call on the same points)."""
    from qcar_jax.steady._distributed import distributed_asymptotic_sweep

    a = distributed_asymptotic_sweep(passenger, OMEGAS_CF, Z0)
    b = asymptotic_sweep(passenger, OMEGAS_CF, Z0)
    assert np.array_equal(a.harmonics.cos, np.asarray(b.harmonics.cos))
    assert isinstance(passenger, QuarterCar)
