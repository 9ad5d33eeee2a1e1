"""The abstract interface every steady-state method implements (Equinox abstract/final).

A method is a static configuration object (an `eqx.Module` of static fields): the closed
form `ClosedForm`, and the exact `HarmonicBalance` and `Shooting` (whose common part is
`AbstractPeriodicMethod`). `steady_state` dispatches on it; every method returns a
`SteadyState`. Concrete methods are final (never subclassed).
"""

from __future__ import annotations

import abc

import equinox as eqx

from ._harmonics import Harmonics
from ._result import SteadyState


class AbstractSteadyStateMethod(eqx.Module):
    """A way to compute the periodic steady state for z = z0 cos(omega t)."""

    @abc.abstractmethod
    def steady_state(
        self,
        car,
        omega,
        z0,
        *,
        harmonics: int | None = None,
        guess: Harmonics | None = None,
        guess_order: int = 1,
    ) -> SteadyState:
        """The `SteadyState` of ``car`` at ``omega`` [rad/s], ``z0`` [m].

        ``harmonics``: the number H of harmonics reported (None: the method's default);
        ``guess``, ``guess_order``: the start of an iterative method (ignored otherwise).
        """
