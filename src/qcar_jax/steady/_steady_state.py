"""One entry point for the periodic steady state, over the method objects.

`steady_state` computes the response to z = z0 cos(omega t) by the closed form
(`ClosedForm`, the regular expansion of order N), harmonic balance (`HarmonicBalance`) or
shooting (`Shooting`), each an `AbstractSteadyStateMethod`, and returns the one
`SteadyState` type. `asymptotic_steady_state` and `periodic_steady_state` are the same
calls for one kind of method; `asymptotic_sweep`, `exact_sweep` and `continuation` the
batched forms.
"""

from __future__ import annotations

from ..model._car import QuarterCar
from ._asymptotic import ClosedForm
from ._harmonics import Harmonics
from ._method import AbstractSteadyStateMethod
from ._periodic import periodic_method
from ._result import SteadyState

__all__ = ["resolve_method", "steady_state"]

#: method names accepted by `steady_state` for the closed form (order 3)
CLOSED_FORM_NAMES = ("closed-form", "asymptotic")


def resolve_method(method, car: QuarterCar | None = None) -> AbstractSteadyStateMethod:
    """The method object ``method`` names: None (`HarmonicBalance()`; `Shooting()` for a
    unilateral-contact ``car``), an `AbstractSteadyStateMethod`, or ``"harmonic-balance"``
    / ``"hb"``, ``"shooting"``, ``"closed-form"`` / ``"asymptotic"`` (`ClosedForm()`,
    order 3)."""
    if isinstance(method, str) and method in CLOSED_FORM_NAMES:
        return ClosedForm()
    if isinstance(method, AbstractSteadyStateMethod):
        return method
    return periodic_method(method, car)


def steady_state(
    car: QuarterCar,
    omega,
    z0,
    *,
    method: AbstractSteadyStateMethod | str | None = None,
    harmonics: int | None = None,
    guess: Harmonics | None = None,
    guess_order: int = 1,
) -> SteadyState:
    """Periodic steady state of ``car`` for the road z = z0 cos(omega t).

    Args:
        car: vehicle parameters.
        omega: forcing frequency [rad/s]; z0: ground amplitude [m]. The closed form is
            elementwise over any shape; the exact methods take one point (``jax.vmap`` or
            `exact_sweep` for batches).
        method: ``ClosedForm(order=3)``, ``HarmonicBalance(...)`` (default) or
            ``Shooting(...)`` (the default for a unilateral-contact car: it locates
            lift-off and touchdown), or a name (see `resolve_method`).
        harmonics: harmonics H reported (None: 3 for the exact methods, the order N for
            the closed form).
        guess, guess_order: the Newton start of an exact method (default: the closed
            form of order ``guess_order``, 1 = the linear response).

    Returns a `SteadyState`: `Harmonics` of xi = x - xs [m], ``converged`` (= ``valid``),
    ``tire_tension``, ``escaped``, ``x1_min``/``x1_max`` [m], the `RESULTS` code
    ``result``, and the method's diagnostics (``stability`` and ``stats``, or
    ``expansion``). Never raises on values (except the closed form's check that the car
    has a static equilibrium): failures are flagged.
    """
    return resolve_method(method, car).steady_state(
        car, omega, z0, harmonics=harmonics, guess=guess, guess_order=guess_order
    )
