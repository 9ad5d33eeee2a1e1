"""The package's compiled-program wrappers (`qcar_jax._executables`): the same values
eagerly (a top-level program with the package's XLA options), inside a trace (plain jit:
JAX refuses compiler options on a nested jit) and under grad and vmap."""

import jax
import jax.numpy as jnp
import numpy as np

from qcar_jax import _executables as ex


def _f(x, scale):
    return jnp.sum(jnp.sin(scale * x) * jnp.exp(-x))


def test_options_on_cpu():
    opts = ex.options({"xla_backend_optimization_level": 0})
    if jax.default_backend() == "cpu":
        assert opts == {**ex.CPU_OPTIONS, "xla_backend_optimization_level": 0}
    else:
        assert opts == {"xla_backend_optimization_level": 0}


def test_wrappers_top_level_and_nested_agree():
    fj, j = ex.filter_jit(_f), ex.jit(_f)
    x = jnp.linspace(0.0, 2.0, 7)
    ref = float(np.sum(np.sin(1.5 * np.asarray(x)) * np.exp(-np.asarray(x))))
    assert abs(float(fj(x, 1.5)) - ref) < 1e-15
    assert abs(float(j(x, 1.5)) - ref) < 1e-15
    # inside an outer jit, grad and vmap the wrappers must inline (no compiler options)
    assert abs(float(jax.jit(lambda x: fj(x, 1.5))(x)) - ref) < 1e-15
    assert abs(float(jax.jit(lambda x: j(x, 1.5))(x)) - ref) < 1e-15
    g = jax.grad(lambda x: fj(x, 1.5))(x)
    gx = 1.5 * np.cos(1.5 * np.asarray(x)) * np.exp(-np.asarray(x)) - np.sin(
        1.5 * np.asarray(x)
    ) * np.exp(-np.asarray(x))
    np.testing.assert_allclose(np.asarray(g), gx, rtol=1e-14, atol=1e-15)
    v = jax.vmap(lambda s: j(x, s))(jnp.array([1.5, 0.5]))
    assert abs(float(v[0]) - ref) < 1e-15
