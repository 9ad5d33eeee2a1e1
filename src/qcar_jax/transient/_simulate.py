"""Exact time-domain simulation of the nonlinear quarter car with Diffrax."""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._checks import warn_if_float32
from .._errors import QcarInputError
from ..model._car import QuarterCar
from ..model._equations import (
    PAPER_CHANNELS,
    output_channels,
    require_equilibrium,
    vector_field,
)
from ..model._roads import Road

SIMULATE_COLUMNS = ("t", "z", *PAPER_CHANNELS)
"""Columns of the ``qcar simulate`` CSV (docs/formats.md)."""


class Simulation(eqx.Module):
    """Result of `simulate`: saved channels and flags.

    Channels (arrays over the saved times; paper coordinates, SI units):
    ``t`` [s], ``z`` road [m], ``x1`` tire elongation [m], ``x2`` sprung mass [m],
    ``v1``, ``v2`` their time derivatives [m/s], ``a1`` absolute wheel acceleration
    xb1'' [m/s^2], ``a2`` = x2'' [m/s^2], ``tire_force`` [N] (compression positive),
    ``suspension_deflection`` xb2 - xb1 - (x2s - x1s) [m].

    Flags: ``escaped`` (the tire crossed the saddle of its cubic potential: the
    integration stops there, and later samples are NaN), ``t_escape`` [s] (inf
    if not), ``tension`` (x1 > 0 at some saved sample: the model's tire pulls on
    the road where a real one would lift off), ``tension_fraction`` (of the saved
    samples), ``n_valid`` (samples before escape), ``result`` (Diffrax RESULTS),
    ``num_steps``.
    """

    t: jnp.ndarray
    z: jnp.ndarray
    x1: jnp.ndarray
    x2: jnp.ndarray
    v1: jnp.ndarray
    v2: jnp.ndarray
    a1: jnp.ndarray
    a2: jnp.ndarray
    tire_force: jnp.ndarray
    suspension_deflection: jnp.ndarray
    escaped: jnp.ndarray
    t_escape: jnp.ndarray
    tension: jnp.ndarray
    tension_fraction: jnp.ndarray
    n_valid: jnp.ndarray
    result: diffrax.RESULTS
    num_steps: jnp.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        """The `simulate` CSV columns as NumPy arrays, truncated at an escape."""
        n = int(self.n_valid)
        return {k: np.asarray(getattr(self, k))[:n] for k in SIMULATE_COLUMNS}

    @property
    def ok(self):
        """True where the solver finished normally or stopped at an escape event."""
        return (self.result == diffrax.RESULTS.successful) | (
            self.result == diffrax.RESULTS.event_occurred
        )


def equilibrium_state(car: QuarterCar, road: Road, t0=0.0, *, static=None):
    """Paper-coordinate state (x1, x2, v1, v2) of static equilibrium at rest on the
    road height z(t0): the masses are still, so v1 = -z'(t0), v2 = 0. ``static``: the
    car's `QuarterCar.static_equilibrium` if already computed (NaN where none exists)."""
    x1s, x2s, _ = car.static_equilibrium() if static is None else static
    z, zd, _ = road(jnp.asarray(t0, dtype=float))
    return jnp.stack([x1s, x2s + z, -zd, jnp.zeros_like(x1s)])


def simulate(
    car: QuarterCar,
    road: Road,
    t1,
    *,
    dt: float = 1e-3,
    ts=None,
    t0=0.0,
    y0=None,
    solver: diffrax.AbstractSolver | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    max_steps: int = 2**16,
    adjoint: diffrax.AbstractAdjoint | None = None,
    detect_escape: bool = True,
    throw: bool = True,
) -> Simulation:
    """Integrate the exact equations of motion from ``t0`` to ``t1`` [s].

    Args:
        car: vehicle parameters.
        road: ground input (any `Road`).
        t1: end time [s].
        dt: output sample interval [s] (ignored when ``ts`` is given).
        ts: explicit output times (sorted, within [t0, t1]); fixed shapes avoid
            recompilation.
        y0: initial state (x1, x2, v1, v2) in paper coordinates; default: static
            equilibrium at rest on the road height at t0 (`equilibrium_state`).
        solver: a Diffrax solver (default ``diffrax.Tsit5()``); adaptive step with
            ``diffrax.PIDController(rtol, atol)`` (atol in metres).
        max_steps: bound on solver steps (static); exceeding it is an error
            (``throw=True``) or sets ``result`` (``throw=False``).
        adjoint: Diffrax adjoint for gradients (default RecursiveCheckpointAdjoint).
        detect_escape: stop at the saddle of the tire potential and flag it.
        throw: raise on solver failure (use False in batches and check ``result``).

    Jittable (``eqx.filter_jit``), vmappable over cars/roads, differentiable.
    """
    if ts is None:
        t0f, t1f = float(t0), float(t1)
        if not (np.isfinite(t1f) and t1f > t0f):
            raise QcarInputError(f"t1 = {t1f} must be finite and greater than t0 = {t0f}")
        if not (np.isfinite(dt) and dt > 0):
            raise QcarInputError(f"dt = {float(dt)} must be positive")
        n = int(np.floor((t1f - t0f) / dt + 1e-9)) + 1
        ts = t0f + dt * np.arange(n)
    ts = jnp.asarray(ts, dtype=float)
    return _simulate(
        car,
        road,
        jnp.asarray(t0, dtype=float),
        jnp.asarray(t1, dtype=float),
        ts,
        y0,
        solver or diffrax.Tsit5(),
        rtol,
        atol,
        max_steps,
        adjoint,
        detect_escape,
        throw,
    )


@eqx.filter_jit
def _simulate(
    car, road, t0, t1, ts, y0, solver, rtol, atol, max_steps, adjoint, detect_escape, throw
):
    warn_if_float32(car.k1, ts)
    static = require_equilibrium(car)  # the one check of the call
    if y0 is None:
        y0 = equilibrium_state(car, road, t0, static=static)
    y0 = jnp.asarray(y0, dtype=float)
    z0, zd0, _ = road(t0)
    yabs0 = jnp.stack([y0[0] + z0, y0[1], y0[2] + zd0, y0[3]])
    saddle, _ = car.escape(static)

    event = None
    if detect_escape:

        def cond(t, y, args, **kw):
            c, r = args
            x1 = y[0] - r(t)[0]
            return jnp.where(c.mu1 == 0, 1.0, (x1 - saddle) * jnp.sign(c.mu1))

        # locate the crossing itself (not just the step in which it happens)
        event = diffrax.Event(cond, root_finder=optx.Newton(rtol=1e-10, atol=1e-12))

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        solver,
        t0,
        t1,
        None,
        yabs0,
        args=(car, road),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        adjoint=adjoint or diffrax.RecursiveCheckpointAdjoint(),
        event=event,
        max_steps=max_steps,
        throw=throw,
    )
    ys = sol.ys[0]
    escaped = sol.result == diffrax.RESULTS.event_occurred
    t_escape = jnp.where(escaped, sol.ts[1][-1], jnp.inf)
    valid = jnp.all(jnp.isfinite(ys), axis=1) & (ts <= t_escape)
    ys = jnp.where(valid[:, None], ys, jnp.nan)
    z, zd, _ = jax.vmap(road)(ts)
    out = output_channels(
        car, ys[:, 0], ys[:, 1], ys[:, 2], ys[:, 3], z, PAPER_CHANNELS, zdot=zd, static=static
    )
    tension_mask = valid & (out["x1"] > 0)
    n_valid = jnp.sum(valid)
    return Simulation(
        t=ts,
        z=z,
        **out,
        escaped=escaped,
        t_escape=t_escape,
        tension=jnp.any(tension_mask),
        tension_fraction=jnp.sum(tension_mask) / jnp.maximum(n_valid, 1),
        n_valid=n_valid,
        result=sol.result,
        num_steps=sol.stats["num_steps"],
    )
