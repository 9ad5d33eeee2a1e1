"""The one result type of every steady-state method, and its status codes.

Every method (`ClosedForm`, `HarmonicBalance`, `Shooting`) returns a `SteadyState` for
the road z = z0 cos(omega t): the `Harmonics` of xi = x - xs [m] (measured from the static
equilibrium, docs/model.md), one set of flags with the same meaning for every method, and a
status code ``result`` (a `RESULTS` item, in the manner of ``diffrax.RESULTS``) saying why
a point is not trusted. What only one kind of method computes sits in optional sub-PyTrees
(None for the other methods): `Stability` (Floquet multipliers of an exact orbit),
`SolverStats` (Newton iterations of an exact method), `Flight` (contact loss on an exact
orbit) and `Expansion` (the closed form's order and validity diagnostics); properties
forward their fields, so ``r.max_floquet`` or ``r.truncation_ratio`` read as before.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ._harmonics import ChannelHarmonics, Harmonics


class RESULTS(eqx.Enumeration):
    """Status of a steady state (``SteadyState.result``); ``successful`` iff converged.

    Compare with ``r.result == RESULTS.successful``; ``RESULTS[item]`` gives the message.
    Exact methods give ``successful``, ``escaped`` or ``not_converged``; the closed form
    gives ``successful`` or the first failing validity check, in the order ``not_finite``,
    ``near_escape``, ``tire_tension``, ``truncation``, ``near_resonance``.
    """

    successful = ""
    not_converged = (
        "Newton's method did not converge, or the retained harmonics do not resolve the orbit "
        "(raise the number of harmonics)"
    )
    escaped = "the orbit leaves the tire potential well: no periodic orbit inside it was found"
    not_finite = "closed form: the series is not finite"
    near_escape = (
        "closed form: too close to the saddle of the tire potential (escape_margin < escape_tol)"
    )
    tire_tension = "closed form: the tire is in tension (x1 > 0) on the orbit"
    truncation = (
        "closed form: the last retained order is too large (truncation_ratio > tol): the "
        "expansion does not hold here"
    )
    near_resonance = (
        "closed form: too near a lightly damped resonance (resonance_ratio > resonance_tol): "
        "use an exact method or the multiple-scales frequency response"
    )


#: the public name of `RESULTS` (``qcar_jax.SteadyStateResults``)
SteadyStateResults = RESULTS


def where_result(pred, a, b):
    """`RESULTS.where` elementwise for a boolean ``pred`` of any shape: ``a`` where true."""
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)


class Stability(eqx.Module):
    """Floquet stability of an exact periodic orbit (NaN where not converged).

    ``floquet``: the four multipliers (complex, eigenvalues of ``monodromy``), by
    decreasing modulus; ``max_floquet``: the largest modulus; ``stable``: converged and
    ``max_floquet < 1``; ``monodromy``: (4, 4) monodromy matrix over one period (shooting:
    of the z0-scaled state (u, du/dtau); harmonic balance: of a diagonally balanced version
    of it).
    """

    floquet: jnp.ndarray
    max_floquet: jnp.ndarray
    stable: jnp.ndarray
    monodromy: jnp.ndarray


class SolverStats(eqx.Module):
    """Newton statistics of an exact method and the orbit's initial state.

    ``iterations``: Newton iterations (shooting: integrations over one period);
    ``newton_step``: size of the last Newton step [units of z0]; ``state0``: (xi1, xi2,
    xi1_dot, xi2_dot) at t = 0 [m, m/s] (NaN where not converged).
    """

    iterations: jnp.ndarray
    newton_step: jnp.ndarray
    state0: jnp.ndarray


class Expansion(eqx.Module):
    """The closed form's order and validity diagnostics (see `ClosedForm`).

    ``order`` N and ``about`` (``"equilibrium"`` or ``"origin"``) static. ``tire_force``:
    dynamic tire load F_t(t) - (m1+m2) g [N] (compression positive), harmonics 0..N.
    ``truncation_ratio``: RMS of the last retained order over the first (N = 1: of the
    order-2 term). ``escape_margin``: 1 - excursion of xi1 toward the saddle of the tire
    potential / the saddle distance kappa/|mu1| (1 far, 0 at the saddle).
    ``resonance_ratio`` (..., 2): per mode, backbone shift at this amplitude over the
    distance to the damped linear resonance. ``liftoff_z0`` [m]: the road amplitude at
    which the series' tire first loses contact at this omega (min over the period of x1
    reaches 0; NaN where the series has no such amplitude or about the origin). A field
    the caller did not ask for (``diagnostics``, ``tire_force``, ``liftoff`` options of
    `ClosedForm`) is None.
    """

    order: int = eqx.field(static=True)
    about: str = eqx.field(static=True)
    tire_force: ChannelHarmonics | None
    truncation_ratio: jnp.ndarray | None
    escape_margin: jnp.ndarray | None
    resonance_ratio: jnp.ndarray | None
    liftoff_z0: jnp.ndarray | None = None


class Flight(eqx.Module):
    """Contact loss along an exact periodic orbit (unilateral contact; all zero for the
    bilateral model, whose tire never leaves the road: see ``tire_tension`` there).

    ``airborne_fraction``: fraction of the period with the wheel off the road (x1 > 0);
    exact (from the located switching times) for `Shooting`, from the collocation samples
    (linear interpolation of the crossings) for `HarmonicBalance`. ``flights``: lift-offs
    per period. ``max_gap``: largest gap x1 between tire and road over the period [m]
    (0 without flight).
    """

    airborne_fraction: jnp.ndarray
    flights: jnp.ndarray
    max_gap: jnp.ndarray


class SteadyState(eqx.Module):
    """Periodic steady state for z = z0 cos(omega t), from any method (batch dims first).

    Attributes:
        omega: forcing frequency [rad/s]; z0: ground amplitude [m].
        harmonics: `Harmonics` of xi = x - xs [m] (x1 tire elongation, x2 sprung mass,
            from the true static equilibrium); NaN where an exact method did not converge.
        converged: the point is trusted: exact methods: Newton converged to its tolerance
            with a finite orbit inside the tire potential well and resolved harmonics; the
            closed form: every validity check holds. ``valid`` is the same flag.
        tire_tension: the tire elongation x1 = x1s + xi1 is positive somewhere on the orbit
            (the model's tire pulls on the road; a real one lifts off).
        escaped: the orbit leaves the tire potential well (crosses the saddle x1 = x1s -
            kappa/mu1) or is not finite (closed form: its excursion passes the saddle,
            ``escape_margin < 0``).
        x1_min, x1_max: extremes of the tire elongation x1 over a period [m] (paper
            coordinates, from the unstretched spring).
        result: a `RESULTS` item: ``RESULTS.successful`` where converged, else why not.
        stability: `Stability` (exact methods) or None.
        stats: `SolverStats` (exact methods) or None.
        expansion: `Expansion` (closed form) or None.
        flight: `Flight` (exact methods: airborne fraction, flights, largest gap) or None.
    """

    omega: jnp.ndarray
    z0: jnp.ndarray
    harmonics: Harmonics
    converged: jnp.ndarray
    tire_tension: jnp.ndarray
    escaped: jnp.ndarray
    x1_min: jnp.ndarray
    x1_max: jnp.ndarray
    result: RESULTS
    stability: Stability | None = None
    stats: SolverStats | None = None
    expansion: Expansion | None = None
    flight: Flight | None = None

    @property
    def valid(self):
        """The same flag as ``converged`` (the closed form's historical name)."""
        return self.converged

    def _part(self, name: str):
        part = getattr(self, name)
        if part is None:
            raise AttributeError(f"this steady state has no {name} (computed by another method)")
        return part

    # exact methods ---------------------------------------------------------------
    @property
    def stable(self):
        return self._part("stability").stable

    @property
    def max_floquet(self):
        return self._part("stability").max_floquet

    @property
    def floquet(self):
        return self._part("stability").floquet

    @property
    def monodromy(self):
        return self._part("stability").monodromy

    @property
    def iterations(self):
        return self._part("stats").iterations

    @property
    def newton_step(self):
        return self._part("stats").newton_step

    @property
    def state0(self):
        return self._part("stats").state0

    @property
    def airborne_fraction(self):
        return self._part("flight").airborne_fraction

    @property
    def flights(self):
        return self._part("flight").flights

    @property
    def max_gap(self):
        return self._part("flight").max_gap

    # closed form ------------------------------------------------------------------
    @property
    def order(self) -> int:
        return self._part("expansion").order

    @property
    def about(self) -> str:
        return self._part("expansion").about

    @property
    def tire_force(self) -> ChannelHarmonics:
        return self._part("expansion").tire_force

    @property
    def truncation_ratio(self):
        return self._part("expansion").truncation_ratio

    @property
    def escape_margin(self):
        return self._part("expansion").escape_margin

    @property
    def resonance_ratio(self):
        return self._part("expansion").resonance_ratio

    @property
    def liftoff_z0(self):
        return self._part("expansion").liftoff_z0

    # derived channels (every method) ----------------------------------------------
    @property
    def suspension_deflection(self) -> ChannelHarmonics:
        """xb2 - xb1 - (x2s - x1s) = xi2 - xi1 - z [m] (zero at rest)."""
        h = self.harmonics
        first = (jnp.arange(1, h.n_harmonics + 1) == 1).astype(h.cos.dtype)
        return ChannelHarmonics(
            h.mean[..., 1] - h.mean[..., 0],
            h.cos[..., 1, :] - h.cos[..., 0, :] - jnp.asarray(self.z0)[..., None] * first,
            h.sin[..., 1, :] - h.sin[..., 0, :],
        )

    @property
    def sprung_acceleration(self) -> ChannelHarmonics:
        """x2'' [m/s^2] (no mean)."""
        h = self.harmonics
        kw2 = (jnp.arange(1, h.n_harmonics + 1) * jnp.asarray(self.omega)[..., None]) ** 2
        return ChannelHarmonics(
            jnp.zeros_like(h.mean[..., 1]), -kw2 * h.cos[..., 1, :], -kw2 * h.sin[..., 1, :]
        )
