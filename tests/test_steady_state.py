"""The one steady-state entry point: method objects, one result type, status codes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import qcar_jax as qj
from qcar_jax import (
    ClosedForm,
    HarmonicBalance,
    Shooting,
    SteadyState,
    SteadyStateResults,
    steady_state,
)

H = 8


def test_old_result_names_are_the_one_type():
    assert qj.AsymptoticSteadyState is SteadyState
    assert qj.PeriodicSteadyState is SteadyState
    for m in (ClosedForm(), HarmonicBalance(), Shooting()):
        assert isinstance(m, qj.AbstractSteadyStateMethod)
    assert isinstance(HarmonicBalance(), qj.AbstractPeriodicMethod)
    assert not isinstance(ClosedForm(), qj.AbstractPeriodicMethod)


def test_closed_form_entry_point_equals_wrapper(passenger):
    om = jnp.array([5.0, 30.0, 67.7])
    a = qj.asymptotic_steady_state(passenger, om, 0.01, order=3)
    b = steady_state(passenger, om, 0.01, method=ClosedForm(order=3))
    c = steady_state(passenger, om, 0.01, method="closed-form")
    for r in (b, c):
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(r), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert a.expansion is not None and a.stability is None and a.stats is None
    np.testing.assert_array_equal(a.valid, a.converged)
    ok = np.asarray(a.result == SteadyStateResults.successful)
    np.testing.assert_array_equal(ok, np.asarray(a.converged))
    with pytest.raises(AttributeError, match="stability"):
        _ = a.max_floquet
    padded = steady_state(passenger, om, 0.01, method=ClosedForm(order=3), harmonics=5)
    assert padded.harmonics.cos.shape == (3, 2, 5)
    np.testing.assert_array_equal(padded.harmonics.cos[..., :3], a.harmonics.cos)
    np.testing.assert_array_equal(padded.harmonics.cos[..., 3:], 0.0)


def test_closed_form_result_codes(passenger):
    """Each failing validity check gives its own code; a valid point is successful."""
    R = SteadyStateResults
    for method, code in (
        (ClosedForm(), R.successful),
        (ClosedForm(tol=1e-12), R.truncation),
        (ClosedForm(resonance_tol=0.0), R.near_resonance),
        (ClosedForm(escape_tol=1.0), R.near_escape),
    ):
        r = steady_state(passenger, jnp.array([30.0]), 0.001, method=method)
        assert bool(jnp.all(r.result == code)), method
        assert bool(r.converged[0]) == (code == R.successful)
    assert not bool(jnp.any(r.escaped))


@pytest.mark.slow
def test_exact_entry_point_equals_wrapper_and_sweep(passenger):
    om = jnp.array([10.0, 67.7])
    f = jax.jit(
        jax.vmap(lambda w: steady_state(passenger, w, 0.01, method=HarmonicBalance(), harmonics=H))
    )
    g = jax.jit(jax.vmap(lambda w: qj.periodic_steady_state(passenger, w, 0.01, harmonics=H)))
    a, b = f(om), g(om)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert a.expansion is None and a.stability is not None
    np.testing.assert_array_equal(a.valid, a.converged)
    assert bool(jnp.all(a.result == SteadyStateResults.successful))
    s = qj.exact_sweep(passenger, np.asarray(om), 0.01, harmonics=H, chunk_size=16)
    np.testing.assert_allclose(s.harmonics.cos, np.asarray(a.harmonics.cos), atol=1e-15)
    assert bool(np.all(s.result == SteadyStateResults.successful))


def test_exact_escape_code(passenger):
    s = qj.exact_sweep(
        passenger, np.array([67.7, 67.7]), np.array([0.01, 0.2]), harmonics=H, chunk_size=16
    )
    assert s.escaped.tolist() == [False, True]
    assert np.asarray(s.result == SteadyStateResults.escaped).tolist() == [False, True]
    assert not s.converged[1] and np.isnan(s.max_floquet[1])


def test_unknown_method_names():
    with pytest.raises(ValueError, match="unknown method"):
        steady_state(qj.QuarterCar.preset("passenger"), 10.0, 0.01, method="newton")
    with pytest.raises(TypeError):
        qj.periodic_steady_state(qj.QuarterCar.preset("passenger"), 10.0, 0.01, method=ClosedForm())
