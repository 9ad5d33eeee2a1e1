"""Static equilibrium, presets, validation and the no-recompilation guarantee."""

import logging
from contextlib import contextmanager

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import qcar_jax as qj


@pytest.mark.parametrize("mu1", [-5e6, -1e6, 0.0, 1e3, 1e6, 2.9e6, 2.99814e6])
def test_static_equilibrium_solves_its_equation(mu1):
    car = qj.QuarterCar.preset("passenger").replace(mu1=mu1)
    x1s, x2s, kap = car.static_equilibrium()
    W = float(car.weight)
    # mu1 x^2 + k1 x + W = 0: residual relative to the load W, to rounding
    res = float(car.mu1 * x1s**2 + car.k1 * x1s + W)
    assert abs(res) <= 8 * np.finfo(float).eps * W
    # the sprung-mass equation: k2 (x2s - x1s) = -m2 g
    assert float(car.k2 * (x2s - x1s)) == pytest.approx(-float(car.m2 * car.g), rel=1e-14)
    # kappa is the tangent stiffness d/dx (k1 x + mu1 x^2) at x1s
    assert float(kap) == pytest.approx(float(car.k1 + 2 * car.mu1 * x1s), rel=1e-12)
    # the physical root: tends to -W/k1 as mu1 -> 0, compression
    assert float(x1s) < 0


def test_mu1_zero_limit_is_linear():
    car = qj.QuarterCar.preset("passenger").replace(mu1=0.0)
    x1s, _, kap = car.static_equilibrium()
    assert float(x1s) == pytest.approx(-float(car.weight / car.k1), rel=1e-15)
    assert float(kap) == float(car.k1)


def test_no_equilibrium_rejected(eqx_raise):
    car = qj.QuarterCar.preset("passenger")
    lim = float(car.k1**2 / (4 * car.weight))
    with pytest.raises(qj.QcarInputError, match=r"no static equilibrium.*mu1 must be <= "):
        qj.validate(car.replace(mu1=lim * 1.0001))
    qj.validate(car.replace(mu1=lim * 0.9999))
    # inside jit the public entry points carry a runtime check instead of a silent NaN
    with pytest.raises(Exception, match="no static equilibrium"):
        jax.jit(lambda c: qj.normal_form(c).static[0])(
            car.replace(mu1=lim * 1.01)
        ).block_until_ready()
    # the physics itself is pure: NaN and a flag, finite gradients
    bad = car.replace(mu1=lim * 1.01)
    assert np.all(np.isnan(np.asarray(jax.jit(lambda c: c.static_equilibrium())(bad))))
    assert not bool(bad.equilibrium_exists()) and bool(car.equilibrium_exists())
    assert float(car.mu1_limit()) == lim
    g = jax.grad(lambda c: jnp.nansum(jnp.stack(c.static_equilibrium())))(bad)
    assert all(np.isfinite(float(x)) for x in jax.tree_util.tree_leaves(g))


def test_passenger_frequencies_and_escape(passenger):
    w_eq = [float(w) for w in passenger.linear_frequencies()]
    w_0 = [float(w) for w in passenger.linear_frequencies("origin")]
    assert w_eq == pytest.approx([7.700, 67.74], abs=5e-3)
    assert w_0[1] == pytest.approx(74.20, abs=5e-3)
    x1s, _, kap = passenger.static_equilibrium()
    saddle, depth = passenger.escape()
    # the saddle is the second root of the equilibrium equation: tire load back to W
    W = float(passenger.weight)
    load = -float(passenger.k1 * saddle + passenger.mu1 * saddle**2)
    assert load == pytest.approx(W, rel=1e-12)
    assert float(saddle) < float(x1s)
    # well depth = V(saddle) - V(equilibrium), V(xi) = kappa xi^2/2 + mu1 xi^3/3
    xi = float(saddle - x1s)
    V = float(kap) * xi**2 / 2 + float(passenger.mu1) * xi**3 / 3
    assert float(depth) == pytest.approx(V, rel=1e-12)


@pytest.mark.parametrize("name", sorted(qj.PRESETS))
def test_presets_are_valid(name):
    car = qj.validate(qj.QuarterCar.preset(name))
    assert set(car.to_dict()) == set(qj.PARAM_NAMES)
    assert qj.PRESETS[name]["source"]


def test_fields_are_arrays_and_pytree(passenger):
    leaves = jax.tree_util.tree_leaves(passenger)
    assert len(leaves) == 7 and all(isinstance(x, jax.Array) for x in leaves)
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, 2 * x]), passenger)
    w = jax.vmap(lambda c: c.linear_frequencies()[0])(batch)
    assert w.shape == (2,)


def test_from_dict_rejects_unknown_and_missing():
    with pytest.raises(qj.QcarInputError, match="unknown parameter key.*'k3'"):
        qj.QuarterCar.from_dict({"m1": 1, "m2": 1, "k1": 1, "k2": 1, "c2": 1, "mu1": 0, "k3": 2})
    with pytest.raises(qj.QcarInputError, match="missing parameter key.*mu1"):
        qj.QuarterCar.from_dict({"m1": 1, "m2": 1, "k1": 1, "k2": 1, "c2": 1})
    with pytest.raises(qj.QcarInputError, match="not a number"):
        qj.QuarterCar.from_dict({"m1": "heavy", "m2": 1, "k1": 1, "k2": 1, "c2": 1, "mu1": 0})


@contextmanager
def count_compilations():
    """Count XLA compilations (as Optax's log_compilations does)."""
    records = []

    class H(logging.Handler):
        def emit(self, record):
            if "Finished XLA compilation" in record.getMessage() or (
                "Compiling" in record.getMessage()
            ):
                records.append(record.getMessage())

    h = H()
    logger = logging.getLogger("jax")
    logger.addHandler(h)
    old = logger.level
    logger.setLevel(logging.DEBUG)
    try:
        with jax.log_compiles():
            yield records
    finally:
        logger.removeHandler(h)
        logger.setLevel(old)


def test_new_values_do_not_recompile(passenger):
    f = jax.jit(lambda c: qj.normal_form(c).omega)
    sim = lambda c: qj.simulate(c, qj.Harmonic(z0=0.01, omega=20.0), 0.2, dt=0.01).x2
    f(passenger).block_until_ready()
    sim(passenger).block_until_ready()
    with count_compilations() as recs:
        other = passenger.replace(k1=2.1e5, c2=1400, mu1=-3e5)
        f(other).block_until_ready()
        sim(other).block_until_ready()
        # also a new road value and Python floats vs arrays
        qj.simulate(other, qj.Harmonic(z0=0.02, omega=25), 0.2, dt=0.01).x2.block_until_ready()
    assert recs == []
    # sanity: the counter does see a compilation of a new function
    with count_compilations() as recs2:
        jax.jit(lambda c: c.k1 * 3.0)(passenger).block_until_ready()
    assert len(recs2) >= 1


def test_float32_warns_and_library_leaves_x64_alone():
    """Without x64 the library warns instead of silently losing digits; importing it
    does not flip global JAX settings."""
    import subprocess
    import sys

    code = (
        "import warnings, jax\n"
        "import qcar_jax as qj\n"
        "assert not jax.config.jax_enable_x64\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    qj.normal_form(qj.QuarterCar.preset('passenger'))\n"
        "assert any('float32' in str(x.message) for x in w), [str(x.message) for x in w]\n"
        "print('ok')\n"
    )
    env = {k: v for k, v in __import__("os").environ.items() if k != "JAX_ENABLE_X64"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr
