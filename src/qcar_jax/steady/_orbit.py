"""What the exact methods share: `AbstractPeriodicMethod`, the Newton start, the result.

An exact method (`HarmonicBalance`, `Shooting`) finds the periodic orbit by Newton's
method from a start guess (the closed form of order ``guess_order``, or the linear
response for order 1, `start_vector`) and reports it through `orbit_result`, which sets
the flags of `SteadyState` the same way for both: no host callbacks (no
``eqx.error_if``), failures flagged and NaN-filled, never raised.
"""

from __future__ import annotations

import abc

import jax
import jax.numpy as jnp

from .._checks import warn_if_float32
from ..model._car import QuarterCar
from ._asymptotic import closed_form_start
from ._contact_shooting import sampled_flight
from ._floquet import floquet_multipliers
from ._harmonics import Harmonics, pad_harmonics
from ._method import AbstractSteadyStateMethod
from ._result import RESULTS, Flight, SolverStats, Stability, SteadyState, where_result
from ._scaled import ScaledPoint, linear_guess, scaled_point, to_vec

#: harmonics reported by the exact methods unless asked otherwise
DEFAULT_HARMONICS = 3


class AbstractPeriodicMethod(AbstractSteadyStateMethod):
    """An exact method: Newton on the periodic orbit (scalar point; vmap for batches).

    Subclasses give `hb_size` (the harmonic-balance truncation used internally, which
    sizes the coefficient vector of the start and of the solution) and `solve` (one
    point from such a vector); `steady_state` is shared.
    """

    @abc.abstractmethod
    def hb_size(self, H: int) -> int:
        """Harmonics H_hb of the internal coefficient vectors for H reported harmonics."""

    @abc.abstractmethod
    def solve(self, car: QuarterCar, omega, z0, c_guess, harmonics: int, *, lapack=True):
        """(`SteadyState`, scaled HB coefficient vector of the solution) of one point.

        ``c_guess``: scaled HB coefficients, shape (2 (2 H_hb + 1),), H_hb =
        ``hb_size(harmonics)`` (`start_vector`). ``lapack=False``: no LAPACK calls (see
        `solve_linear`; the multipliers are then NaN, filled in on the host).
        """

    def steady_state(self, car, omega, z0, *, harmonics=None, guess=None, guess_order=1):
        H = DEFAULT_HARMONICS if harmonics is None else harmonics
        if int(H) < 1:
            raise ValueError(f"harmonics must be >= 1, got {H}")
        H = int(H)
        warn_if_float32(car.k1, jnp.asarray(omega))
        H_hb = self.hb_size(H)
        c0 = start_vector(car, omega, z0, guess, H_hb, guess_order)
        return self.solve(car, omega, z0, c0, H)[0]


def start_guess(car: QuarterCar, omega, z0, H: int, order) -> Harmonics:
    """Closed-form start of order ``order`` (1: the linear response), H harmonics [m];
    ``"auto"``: the order-3 closed form where its validity checks pass (``valid``), else
    the linear response (the default of `exact_sweep`: Newton then needs one iteration
    less at most points, and starts where it did before wherever the series fails)."""
    if order == "auto":
        r = closed_form_start(car, omega, z0, order=3, diagnostics=True)
        lin = linear_guess(car, omega, z0, harmonics=H)
        h3 = pad_harmonics(r.harmonics, H)
        return where_result(r.valid, h3, lin)
    if order > 1:
        h = closed_form_start(car, omega, z0, order=order, diagnostics=False).harmonics
        return pad_harmonics(h, H)
    return linear_guess(car, omega, z0, harmonics=H)


def start_vector(car: QuarterCar, omega, z0, guess: Harmonics | None, H_hb: int, order: int):
    """Scaled HB coefficient vector (2 (2 H_hb + 1),) of ``guess`` (default `start_guess`)."""
    p = scaled_point(car, omega, z0)
    if guess is None:
        guess = start_guess(car, omega, z0, H_hb, order)
    return to_vec(pad_harmonics(guess, H_hb), p.scale)


def orbit_result(
    p: ScaledPoint, z0, harm, Phi, u1s, w, conv, dn, it, left, lapack=True, flight=None
):
    """The `SteadyState` of an exact method's last iterate (flags as documented there).

    ``harm``: `Harmonics` [m]; ``Phi``: monodromy; ``u1s``: scaled u1 samples over a
    period; ``w``: scaled state at tau = 0; ``conv``: Newton converged; ``dn``: last step;
    ``it``: iterations; ``left``: an iterate left the potential well; ``flight``:
    (airborne fraction, flights) when the method located the switches (default: from
    ``u1s`` taken as uniform samples, `sampled_flight`).
    """
    mult = floquet_multipliers(Phi, lapack)
    x1 = p.x1s + p.scale * u1s
    frac, nfl = sampled_flight(p, u1s) if flight is None else flight
    gap_max = jnp.maximum(jnp.max(x1), 0.0) if p.unilateral else jnp.zeros_like(p.x1s)
    out_of_well = jnp.where(p.mus > 0, u1s < p.usad, u1s > p.usad)
    escaped = jnp.any(out_of_well) | ~jnp.all(jnp.isfinite(u1s)) | ~jnp.isfinite(dn)
    converged = conv & ~escaped & jnp.all(jnp.isfinite(Phi))
    escaped = escaped | (left & ~converged)
    maxf = jnp.where(converged, jnp.abs(mult[0]), jnp.nan)
    nanh = jax.tree.map(lambda a: jnp.where(converged, a, jnp.nan), harm)
    state0 = jnp.concatenate([w[:2], w[2:] * p.omega]) * p.scale
    code = where_result(escaped, RESULTS.escaped, RESULTS.not_converged)
    return SteadyState(
        omega=p.omega,
        z0=jnp.asarray(z0, dtype=float),
        harmonics=nanh,
        converged=converged,
        tire_tension=converged & (jnp.max(x1) > 0) & (not p.unilateral),
        escaped=escaped,
        x1_min=jnp.where(converged, jnp.min(x1), jnp.nan),
        x1_max=jnp.where(converged, jnp.max(x1), jnp.nan),
        result=where_result(converged, RESULTS.successful, code),
        stability=Stability(
            floquet=jnp.where(converged, mult, jnp.nan),
            max_floquet=maxf,
            stable=converged & (maxf < 1.0),
            monodromy=jnp.where(converged, Phi, jnp.nan),
        ),
        stats=SolverStats(
            iterations=it, newton_step=dn, state0=jnp.where(converged, state0, jnp.nan)
        ),
        flight=Flight(
            airborne_fraction=jnp.where(converged, frac, jnp.nan),
            flights=jnp.where(converged, nfl, -1),
            max_gap=jnp.where(converged, gap_max, jnp.nan),
        ),
    )
