"""Harmonic balance against shooting, coefficient by coefficient.

The two methods share no numerics (Newton on Fourier coefficients with collocation,
against Newton on the one-period map integrated by Diffrax with quadrature of the
coefficients). Shooting starts here from the closed form of order 3
(``Shooting(start="guess")``, ``guess_order=3``), not from the harmonic-balance orbit,
and harmonic balance keeps 32 harmonics so that its truncation is far below rounding.

Measured agreement: <= 2.5e-14 z0 near the resonances, 5e-13 z0 at worst (mid
frequency; the x2 sine coefficients fall as 1/k there, the signature of the
shooting quadrature's ~1e-12 z0 periodicity mismatch); the bound 2e-12 z0 is 500
times tighter than either method's test against SciPy (1e-9 z0).
"""

import numpy as np
import pytest

import qcar_jax as qj

H = 8
POINTS = [  # (label, parameter overrides, omega [rad/s], z0 [m])
    ("body resonance", {}, 7.7, 0.01),
    ("mid", {}, 30.0, 0.01),
    ("wheel hop", {}, 67.7, 0.01),
    ("wheel hop, large", {}, 67.7, 0.02),
    ("light damping, body", {"c2": 400.0}, 7.8, 0.003),
    ("light damping, wheel hop", {"c2": 400.0}, 66.0, 0.003),
]


def _coefficients(h, i):
    """All coefficients of point i as one vector [m]: mean, cos, sin of x1 and x2."""
    return np.concatenate([np.ravel(h.mean[i]), np.ravel(h.cos[i]), np.ravel(h.sin[i])])


@pytest.mark.slow
def test_harmonic_balance_equals_shooting_from_the_closed_form(passenger):
    cars = [passenger.replace(**o) for _, o, _, _ in POINTS]
    batch = qj.QuarterCar(*(np.array([float(getattr(c, k)) for c in cars]) for k in qj.PARAM_NAMES))
    om = np.array([p[2] for p in POINTS])
    z0 = np.array([p[3] for p in POINTS])
    hb = qj.exact_sweep(
        batch, om, z0, harmonics=H, method=qj.HarmonicBalance(harmonics=32), chunk_size=8
    )
    sh = qj.exact_sweep(
        batch, om, z0, harmonics=H, method=qj.Shooting(start="guess"), guess_order=3, chunk_size=8
    )
    assert np.all(hb.converged) and np.all(sh.converged)
    for i, (label, _, w, a) in enumerate(POINTS):
        exact = _coefficients(sh.harmonics, i)
        # shooting had to work: its start (the closed form) is off by > 1e-6 z0
        start = qj.asymptotic_steady_state(cars[i], w, a, order=3).harmonics
        k = min(np.shape(start.cos)[-1], H)
        off = max(
            np.max(np.abs(np.asarray(start.cos)[..., :k] - sh.harmonics.cos[i][:, :k])),
            np.max(np.abs(np.asarray(start.sin)[..., :k] - sh.harmonics.sin[i][:, :k])),
        )
        assert off > 1e-6 * a and int(sh.iterations[i]) >= 2, (label, off / a)
        err = np.max(np.abs(_coefficients(hb.harmonics, i) - exact))
        assert err < 2e-12 * a, (label, err / a)
        # the orbit is not trivial: the first harmonic is of order z0
        assert np.max(np.abs(exact)) > 0.1 * a
