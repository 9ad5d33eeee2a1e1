"""The closed form's fast path (issue 12 item 1) and its lift-off onset (issue 11 item 4).

- The real-arithmetic order-1..3 terms (`series_terms3`) equal the complex recursion
  (`series_terms`, the path every other order uses) to rounding, for softening,
  hardening and linear tires over a grid through both resonances.
- A sweep that asks only for the harmonics (the fused fast path) returns the same
  harmonics as the full one to rounding, and None for what it did not compute; the
  chunked sweep equals the unchunked form.
- The lift-off amplitude (`liftoff_z0`) against an independent exact solution: the
  harmonic-balance orbit's first contact loss (max x1 = 0) found by a secant iteration on
  z0 with the exact solver.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qcar_jax import QuarterCar, asymptotic_steady_state, asymptotic_sweep, linear_response
from qcar_jax.steady._asymptotic import _to_real, liftoff_amplitude, series_terms, series_terms3
from qcar_jax.steady._sweep import exact_sweep

Z0 = 0.01
OMEGAS = np.linspace(1.0, 150.0, 301)  # through body bounce (~7.7) and wheel hop (~68)


@pytest.fixture(scope="module")
def cars():
    p = QuarterCar.preset("passenger")
    return {
        "passenger": p,
        "nonlinear-tire": QuarterCar.preset("nonlinear-tire"),
        "hardening": p.replace(mu1=-2e6),
        "linear": p.replace(mu1=0.0),
    }


def _real_terms(D_list, N, shape):
    return [np.stack(_to_real(D, N, shape)[1:]) for D in D_list]


@pytest.mark.parametrize("name", ["passenger", "nonlinear-tire", "hardening", "linear"])
def test_real_terms_equal_complex_recursion(cars, name):
    """Every term of orders 1..3 (both channels and the square of x1) to rounding: 1e-13
    of the largest coefficient of its order (a few ulp of the terms' own size; the two
    algebras differ only in rounding)."""
    car = cars[name]
    kt = car.static_equilibrium()[2]
    om = jnp.asarray(OMEGAS)
    ref = series_terms(car, om, Z0, 3)
    got = series_terms3(car, om, Z0, kt)
    for a_list, b_list in zip(ref, got, strict=True):
        for n, (a, b) in enumerate(zip(a_list, b_list, strict=True)):
            assert sorted(a) == sorted(b), (name, n)
            for k in a:
                x, y = np.asarray(a[k]), np.asarray(b[k])
                scale = max(max(np.max(np.abs(np.asarray(v))) for v in a.values()), 1e-300)
                np.testing.assert_allclose(y, x, rtol=0, atol=1e-13 * scale, err_msg=(name, n, k))


@pytest.mark.slow  # ~30 s of compilation on 2 loaded cores (chunked, 3 variants)
def test_requested_outputs_only(cars):
    """Harmonics alone: the same numbers as the full sweep; the rest None. The chunked
    sweep (several chunks, fusion barriers) equals the unchunked closed form to rounding."""
    car = cars["passenger"]
    om = np.linspace(1.0, 150.0, 40_000)  # > one chunk
    full = asymptotic_sweep(car, om, Z0, liftoff=True)
    bare = asymptotic_sweep(car, om, Z0, diagnostics=False, tire_force=False)
    for f in ("mean", "cos", "sin"):  # fused loops vs the staged path: rounding only
        ref = np.asarray(getattr(full.harmonics, f))
        np.testing.assert_allclose(
            getattr(bare.harmonics, f), ref, rtol=0, atol=1e-14 * np.max(np.abs(ref))
        )
    assert bare.converged is None and bare.x1_max is None and bare.result is None
    assert bare.expansion.tire_force is None and bare.expansion.truncation_ratio is None
    assert bare.liftoff_z0 is None
    one = asymptotic_steady_state(car, jnp.asarray(om[::997]), Z0)
    scale = float(np.max(np.abs(np.asarray(full.harmonics.cos))))
    for f in ("mean", "cos", "sin"):
        np.testing.assert_allclose(
            getattr(one.harmonics, f),
            getattr(full.harmonics, f)[::997],
            rtol=0,
            atol=1e-14 * scale,
        )
    np.testing.assert_array_equal(one.converged, np.asarray(full.converged)[::997])


@pytest.mark.parametrize("order", [2, 3])
def test_fused_harmonics_equal_the_staged_series(cars, order):
    """The harmonics-only fast path (`harmonics3_fused`: three fused loops, docs/asymptotic.md
    section 4) equals the staged complex/real series of the full closed form to rounding:
    1e-14 of each field's largest entry (measured 2e-16 to 5e-16), for softening, hardening
    and linear tires through both resonances, 1-D sweeps and a 2-D (omega, z0) batch."""
    om = jnp.asarray(OMEGAS)
    for name, car in cars.items():
        full = asymptotic_sweep(car, om, Z0, order=order)
        bare = asymptotic_sweep(car, om, Z0, order=order, diagnostics=False, tire_force=False)
        grid = asymptotic_steady_state(
            car,
            om[::50, None],
            jnp.array([0.005, 0.02]),
            order=order,
            diagnostics=False,
            tire_force=False,
        )
        ref2 = asymptotic_steady_state(car, om[::50, None], jnp.array([0.005, 0.02]), order=order)
        for got, ref in ((bare, full), (grid, ref2)):
            for f in ("mean", "cos", "sin"):
                a, b = np.asarray(getattr(got.harmonics, f)), np.asarray(getattr(ref.harmonics, f))
                assert a.shape == b.shape, (name, f)
                scale = max(np.max(np.abs(b)), 1e-300)
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-14 * scale, err_msg=(name, f))
        assert bare.converged is None and bare.expansion.truncation_ratio is None


def test_liftoff_amplitude_is_the_series_tension_threshold(cars):
    """By construction the series' x1_max is 0 at the predicted amplitude: tension just
    above it, none just below (1e-6 relative either side)."""
    car = cars["passenger"]
    om = np.array([20.0, 40.0, 55.0, 90.0, 120.0])
    zl = np.asarray(asymptotic_sweep(car, om, Z0, liftoff=True).liftoff_z0)
    assert np.all(np.isfinite(zl)) and np.all(zl > 0)
    below = asymptotic_sweep(car, om, zl * (1 - 1e-6))
    above = asymptotic_sweep(car, om, zl * (1 + 1e-6))
    assert not np.any(np.asarray(below.tire_tension))
    assert np.all(np.asarray(above.tire_tension))
    # the one-step solver agrees with the vectorised one
    kt = car.static_equilibrium()[2]
    X1 = series_terms3(car, jnp.asarray(om), 1.0, kt)[0]
    per = [_to_real(D, 3, om.shape) for D in X1]
    solve = jax.jit(liftoff_amplitude)
    np.testing.assert_allclose(solve(car.static_equilibrium()[0], per), zl, rtol=1e-12)


def _exact_onset(car, om, z_start):
    """z0 with max_t x1 = 0 on the exact bilateral harmonic-balance orbit (the same event
    as the first airborne point of a unilateral sweep), by a secant iteration on z0."""
    za, zb = z_start, z_start * 1.02
    fa = np.asarray(exact_sweep(car, om, za, harmonics=16, progress=False).x1_max)
    for _ in range(6):
        r = exact_sweep(car, om, zb, harmonics=16, progress=False)
        assert np.all(np.asarray(r.converged))
        fb = np.asarray(r.x1_max)
        step = np.where(fb != fa, fb * (zb - za) / np.where(fb != fa, fb - fa, 1.0), 0.0)
        za, fa, zb = zb, fb, zb - step
    return zb


def test_liftoff_amplitude_against_exact_orbit(cars):
    """Predicted onset vs the exact orbit's, where the closed form holds. Tolerance: the
    truncation ratio at the onset amplitude (size of the last retained order, z0^3, over
    the first): the omitted orders are smaller than it wherever the series converges
    (measured: 0.002-0.25 of it). The linear estimate (order 1: x1s + |xi1^(1)| = 0) is
    off by much more: the test resolves the series' nonlinear terms."""
    car = cars["passenger"]
    om = np.array([20.0, 40.0, 55.0, 90.0, 120.0])
    pred = asymptotic_sweep(car, om, Z0, liftoff=True)
    zl = np.asarray(pred.liftoff_z0)
    ze = _exact_onset(car, om, zl)
    ratio = np.asarray(asymptotic_sweep(car, om, zl).truncation_ratio)
    err = np.abs(zl - ze) / ze
    assert np.all(err < ratio), (err, ratio)
    h1 = np.abs(np.asarray(linear_response(car, jnp.asarray(om)))[:, 0])  # |xi1| per unit z0
    z_lin = -float(car.static_equilibrium()[0]) / h1
    err_lin = np.abs(z_lin - ze) / ze
    assert np.all(err < 0.2 * err_lin), (err, err_lin)
