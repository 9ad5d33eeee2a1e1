"""Exact periodic steady state for the harmonic ground input z = z0 cos(omega t).

The periodic orbit is found directly, not by integrating until transients die, started
from the closed-form (asymptotic) steady state of order ``guess_order`` or from the linear
frequency response (order 1). Two methods (`AbstractPeriodicMethod`), one result type
(`SteadyState`):

* `HarmonicBalance` (default, `._harmonic_balance`): Newton on the Fourier coefficients of
  xi = x - xs (16 harmonics; the quadratic tire term evaluated alias-free at collocation
  points, exact Jacobian), which is algebraic and cheap; the Floquet multipliers come from
  the variational equation along that orbit, integrated by the fourth-order Magnus method
  (`._floquet`, exact for mu1 = 0).
* `Shooting` (`._shooting`): Newton on the one-period map of the exact equations,
  integrated by Diffrax together with the 4x4 variational matrix and the Fourier
  quadratures of the orbit; the converged monodromy matrix gives the Floquet multipliers.
  Independent of the HB truncation, slower: used as a check and for the benchmark.

Conventions (docs/model.md): xi = x - xs measured from the static equilibrium, x1 the tire
elongation, x2 the sprung-mass position; ``xi(t) = mean + sum_k (c_k cos k w t + s_k sin
k w t)``. Internally the state is scaled by z0 and integrated in the phase tau = omega t
(`._scaled`). No host callbacks are used (no ``eqx.error_if``, ``throw=False``
everywhere), so sweeps compile once and are stored in JAX's persistent cache.
"""

from __future__ import annotations

from ..model._car import QuarterCar
from ..model._equations import is_unilateral
from ._harmonic_balance import HarmonicBalance
from ._harmonics import Harmonics
from ._orbit import AbstractPeriodicMethod
from ._result import SteadyState
from ._scaled import linear_guess
from ._shooting import Shooting

__all__ = [
    "HarmonicBalance",
    "PeriodicSteadyState",
    "Shooting",
    "linear_guess",
    "periodic_method",
    "periodic_steady_state",
]

#: the exact methods' result type: the one `SteadyState` (old name kept). Their
#: diagnostics: ``r.stability`` (`Stability`: ``floquet``, ``max_floquet``, ``stable``,
#: ``monodromy``) and ``r.stats`` (`SolverStats`: ``iterations``, ``newton_step``,
#: ``state0``), each also a property of the result.
PeriodicSteadyState = SteadyState


def periodic_method(method, car: QuarterCar | None = None) -> AbstractPeriodicMethod:
    """The exact method ``method`` names: None (the default: `HarmonicBalance()`, or
    `Shooting()` for a ``car`` with unilateral contact, the method that keeps the 1e-8 z0
    contract through flight phases), ``"harmonic-balance"`` or ``"hb"``, ``"shooting"``,
    or a `HarmonicBalance` / `Shooting` itself."""
    if method is None:
        if car is not None and is_unilateral(car):
            return Shooting()
        return HarmonicBalance()
    if isinstance(method, str):
        if method in ("shooting",):
            return Shooting()
        if method in ("harmonic-balance", "hb"):
            return HarmonicBalance()
        raise ValueError(f"unknown method {method!r}: use 'shooting' or 'harmonic-balance'")
    if not isinstance(method, (Shooting, HarmonicBalance)):
        raise TypeError(f"method must be Shooting or HarmonicBalance, got {type(method)}")
    return method


def periodic_steady_state(
    car: QuarterCar,
    omega,
    z0,
    *,
    harmonics: int = 3,
    method: Shooting | HarmonicBalance | str | None = None,
    guess: Harmonics | None = None,
    guess_order: int = 1,
) -> SteadyState:
    """Exact periodic steady state for the ground input z = z0 cos(omega t).

    Args:
        car: vehicle (unbatched; use ``jax.vmap`` or `exact_sweep` for batches).
        omega: forcing frequency [rad/s] (> 0); z0: ground amplitude [m].
        harmonics: number H >= 1 of harmonics reported.
        method: `HarmonicBalance` (default: Newton on the Fourier coefficients,
            Floquet multipliers by Magnus integration along the orbit) or
            `Shooting` (Newton on the one-period map integrated by Diffrax with the
            variational matrix; harmonic-balance start by default; slower, an
            independent check; the default for a unilateral-contact car, with
            lift-off and touchdown located). Strings ``"harmonic-balance"``,
            ``"shooting"``.
        guess: starting `Harmonics` of xi [m] (any number of harmonics); default
            the closed form of order ``guess_order`` (1: the linear response).

    Returns a `SteadyState` (``stability`` and ``stats`` set). Never raises on values:
    failures are flagged (``converged=False``, a `RESULTS` code, NaN coefficients).
    Jittable and vmappable; float64 strongly recommended (the accuracy target is 1e-9 z0
    on the coefficients). The same as ``steady_state(car, omega, z0, method=method)``.
    """
    return periodic_method(method, car).steady_state(
        car, omega, z0, harmonics=harmonics, guess=guess, guess_order=guess_order
    )
