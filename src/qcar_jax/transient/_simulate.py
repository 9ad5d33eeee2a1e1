"""Exact time-domain simulation of the nonlinear quarter car with Diffrax.

Bilateral contact (the paper's model): one adaptive solve, stopped by an escape event.
Unilateral contact (`QuarterCar.contact`): a loop of solves, one per contact phase, each
ended by the event x1 = 0 (lift-off in contact, touchdown in flight) located by root
finding; inside a phase the vector field is that phase's smooth one (the tire law, or no
tire force), so no step straddles a switch and the accuracy stays at the solver's order.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._arrays import is_concrete
from .._checks import check, warn_if_float32
from .._errors import QcarInputError
from .._executables import filter_jit
from ..model._car import QuarterCar
from ..model._equations import (
    PAPER_CHANNELS,
    is_unilateral,
    mode_accelerations,
    output_channels,
    require_equilibrium,
    vector_field,
)
from ..model._roads import Road

SIMULATE_COLUMNS = ("t", "z", *PAPER_CHANNELS)
"""Columns of the ``qcar simulate`` CSV (docs/formats.md)."""
CONTACT_COLUMN = "contact"
"""The extra CSV column of a unilateral simulation: 1 in contact, 0 airborne."""
#: default bound on the number of contact switches (lift-offs + touchdowns) of a simulation
MAX_SWITCHES = 4096


class Simulation(eqx.Module):
    """Result of `simulate`: saved channels and flags.

    Channels (arrays over the saved times; paper coordinates, SI units):
    ``t`` [s], ``z`` road [m], ``x1`` tire elongation [m], ``x2`` sprung mass [m],
    ``v1``, ``v2`` their time derivatives [m/s], ``a1`` absolute wheel acceleration
    xb1'' [m/s^2], ``a2`` = x2'' [m/s^2], ``tire_force`` [N] (compression positive),
    ``suspension_deflection`` xb2 - xb1 - (x2s - x1s) [m].

    Flags: ``escaped`` (the tire crossed the saddle of its cubic potential: the
    integration stops there, and later samples are NaN), ``t_escape`` [s] (inf
    if not), ``tension`` (x1 > 0 at some saved sample: the bilateral model's tire pulls
    on the road where a real one would lift off; always False for the unilateral model),
    ``tension_fraction`` (of the saved samples), ``n_valid`` (samples before escape),
    ``result`` (Diffrax RESULTS: successful, or event_occurred for an escape),
    ``num_steps`` (all contact phases together).

    Contact (``contact`` is the car's contact model; with the bilateral model the wheel
    never leaves the road, so these are True / 0): ``in_contact`` per sample (bool: the
    phase the located switches put the sample in; a sample at a switch time belongs to
    the phase that begins there). From the located switch times (exact to the root
    finder's tolerance, not limited by the sampling): ``airborne_fraction`` (flight time /
    simulated time, up to t1 or the escape), ``n_flights`` (lift-offs, plus one when the
    simulation starts airborne), ``longest_flight`` [s] (a flight still under way at the
    end counts up to there), ``t_switch`` (the switch times [s], lift-offs and touchdowns
    alternating, padded with inf; shape (max_switches,)), ``n_switches``,
    ``switches_exhausted`` (more than max_switches switches before t1: the output stops
    at switch max_switches + 1, later samples are NaN and ``result`` is max_steps_reached;
    ``ok`` is False). From the
    samples: ``largest_gap`` [m] (the largest x1 at an airborne sample) and
    ``peak_touchdown_load`` [N] (the largest tire force at a sample at or after the first
    touchdown, i.e. the largest peak of the contact phases that touchdowns start; 0
    without a touchdown): both are as accurate as the sampling interval near the peak.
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
    in_contact: jnp.ndarray
    airborne_fraction: jnp.ndarray
    n_flights: jnp.ndarray
    longest_flight: jnp.ndarray
    largest_gap: jnp.ndarray
    peak_touchdown_load: jnp.ndarray
    t_switch: jnp.ndarray
    n_switches: jnp.ndarray
    switches_exhausted: jnp.ndarray
    contact: str = eqx.field(static=True, default="bilateral")

    @property
    def column_names(self) -> tuple[str, ...]:
        """The CSV header: `SIMULATE_COLUMNS`, then `CONTACT_COLUMN` for unilateral contact."""
        if self.contact == "unilateral":
            return (*SIMULATE_COLUMNS, CONTACT_COLUMN)
        return SIMULATE_COLUMNS

    def columns(self) -> dict[str, np.ndarray]:
        """The `simulate` CSV columns as NumPy arrays, truncated at an escape (with the
        ``contact`` column, 1 in contact / 0 airborne, for unilateral contact)."""
        n = int(self.n_valid)
        cols = {k: np.asarray(getattr(self, k))[:n] for k in SIMULATE_COLUMNS}
        if self.contact == "unilateral":
            cols[CONTACT_COLUMN] = np.asarray(self.in_contact)[:n].astype(np.int64)
        return cols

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
    max_switches: int = MAX_SWITCHES,
) -> Simulation:
    """Integrate the exact equations of motion from ``t0`` to ``t1`` [s].

    Args:
        car: vehicle parameters (and contact model, `QuarterCar.contact`).
        road: ground input (any `Road`).
        t1: end time [s].
        dt: output sample interval [s] (ignored when ``ts`` is given).
        ts: explicit output times (sorted, within [t0, t1]); fixed shapes avoid
            recompilation.
        y0: initial state (x1, x2, v1, v2) in paper coordinates; default: static
            equilibrium at rest on the road height at t0 (`equilibrium_state`).
            With unilateral contact, x1 > 0 starts airborne.
        solver: a Diffrax solver (default ``diffrax.Tsit5()``); adaptive step with
            ``diffrax.PIDController(rtol, atol)`` (atol in metres).
        max_steps: bound on solver steps (static); exceeding it is an error
            (``throw=True``) or sets ``result`` (``throw=False``). With unilateral
            contact it bounds the steps of each contact phase.
        adjoint: Diffrax adjoint for gradients (default RecursiveCheckpointAdjoint).
        detect_escape: stop at the saddle of the tire potential and flag it.
        throw: raise on solver failure (use False in batches and check ``result``).
        max_switches: unilateral contact only: bound (static) on the number of lift-offs
            and touchdowns (``switches_exhausted`` beyond it; an error if ``throw``).

    With ``car.contact == "unilateral"`` every lift-off (x1 rises through 0) and touchdown
    is located by root finding (Newton on the solver's dense output, to ~1e-12 relative
    in t) and the solve restarts there in the other phase, so no step straddles a switch.
    A graze (x1 reaching 0 and turning back within one step) can go unnoticed; its
    effect stays within the step's error control, but it is not counted as a flight: on
    an ISO class D road at 20 m/s 2.4 % of the lift-offs go uncounted at rtol 1e-6, 0.15 %
    at 1e-9 (the airborne fraction is the same at both; docs/tuning.md). Gradients
    through the switch times are defined (implicit function theorem at each located root)
    and correct away from grazing; the unilateral loop of phases is reverse-mode
    differentiable only.

    Jittable (``eqx.filter_jit``), vmappable over cars/roads, differentiable.
    """
    if int(max_switches) < 1:
        raise QcarInputError(f"max_switches = {max_switches} must be >= 1")
    if ts is None:
        t0f, t1f = float(t0), float(t1)
        if not (np.isfinite(t1f) and t1f > t0f):
            raise QcarInputError(f"t1 = {t1f} must be finite and greater than t0 = {t0f}")
        if not (np.isfinite(dt) and dt > 0):
            raise QcarInputError(f"dt = {float(dt)} must be positive")
        n = int(np.floor((t1f - t0f) / dt + 1e-9)) + 1
        ts = t0f + dt * np.arange(n)
    ts = jnp.asarray(ts, dtype=float)
    if is_concrete((t0, t1)):  # a sum of sinusoids becomes a table (`Road.for_span`)
        road = road.for_span(float(t0), float(t1))
    opts = _SolveOptions(
        solver=solver or diffrax.Tsit5(),
        controller=_controller(road, rtol, atol),
        adjoint=adjoint or diffrax.RecursiveCheckpointAdjoint(),
        max_steps=max_steps,
        throw=throw,
        detect_escape=detect_escape,
        max_switches=int(max_switches),
    )
    return _simulate(
        car, road, jnp.asarray(t0, dtype=float), jnp.asarray(t1, dtype=float), ts, y0, opts
    )


def _controller(road: Road, rtol, atol) -> diffrax.PIDController:
    """The step-size controller: steps end on the road's breakpoints (a bump's start and
    end), so a short bump is never stepped over from rest."""
    bps = road.breakpoints()
    jump = None if not bps else jnp.stack([jnp.asarray(b, dtype=float) for b in bps])
    return diffrax.PIDController(rtol=rtol, atol=atol, jump_ts=jump)


class _SolveOptions(eqx.Module):
    solver: diffrax.AbstractSolver
    controller: diffrax.AbstractStepSizeController
    adjoint: diffrax.AbstractAdjoint
    max_steps: int = eqx.field(static=True)
    throw: bool = eqx.field(static=True)
    detect_escape: bool = eqx.field(static=True)
    max_switches: int = eqx.field(static=True)


#: the root finder of the contact switches: bisection on the dense output within the step
#: that the event was detected in (diffrax passes the step as the bracket), so it always
#: converges, grazes included. It stops when the bracket is below 1e-12 s + 1e-15 t and
#: |x1| below 1e-12 m at the switch (reachable: x1 changes by |x1'| ulp(t) between floats)
def _root_finder():
    return optx.Bisection(rtol=1e-15, atol=1e-12)


@filter_jit  # eqx.filter_jit; kept whole on disk by the CLI (`qcar_jax._executables`)
def _simulate(car, road, t0, t1, ts, y0, opts):
    warn_if_float32(car.k1, ts)
    static = require_equilibrium(car)  # the one check of the call
    if y0 is None:
        y0 = equilibrium_state(car, road, t0, static=static)
    y0 = jnp.asarray(y0, dtype=float)
    z0, zd0, _ = road(t0)
    yabs0 = jnp.stack([y0[0] + z0, y0[1], y0[2] + zd0, y0[3]])
    saddle, _ = car.escape(static)
    if is_unilateral(car):
        ys, info = _solve_unilateral(car, road, t0, t1, ts, yabs0, saddle, opts)
    else:
        ys, info = _solve_bilateral(car, road, t0, t1, ts, yabs0, saddle, opts)
    valid = jnp.all(jnp.isfinite(ys), axis=1) & (ts <= info["t_escape"])
    ys = jnp.where(valid[:, None], ys, jnp.nan)
    z, zd, _ = jax.vmap(road)(ts)
    out = output_channels(
        car, ys[:, 0], ys[:, 1], ys[:, 2], ys[:, 3], z, PAPER_CHANNELS, zdot=zd, static=static
    )
    n_valid = jnp.sum(valid)
    if is_unilateral(car):
        contact = _contact_summary(ts, valid, out, info)
        tension_mask = jnp.zeros_like(valid)
    else:
        contact = _bilateral_contact(ts)
        tension_mask = valid & (out["x1"] > 0)
    return Simulation(
        t=ts,
        z=z,
        **out,
        escaped=info["escaped"],
        t_escape=info["t_escape"],
        tension=jnp.any(tension_mask),
        tension_fraction=jnp.sum(tension_mask) / jnp.maximum(n_valid, 1),
        n_valid=n_valid,
        result=info["result"],
        num_steps=info["num_steps"],
        **contact,
        contact=car.contact,
    )


def _solve_bilateral(car, road, t0, t1, ts, yabs0, saddle, opts):
    """One solve over [t0, t1] with the bilateral field and the escape event."""
    event = None
    if opts.detect_escape:

        def cond(t, y, args, **kw):
            c, r = args
            x1 = y[0] - r(t)[0]
            return jnp.where(c.mu1 == 0, 1.0, (x1 - saddle) * jnp.sign(c.mu1))

        # locate the crossing itself (not just the step in which it happens)
        event = diffrax.Event(cond, root_finder=optx.Newton(rtol=1e-10, atol=1e-12))

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        opts.solver,
        t0,
        t1,
        None,
        yabs0,
        args=(car, road),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
        stepsize_controller=opts.controller,
        adjoint=opts.adjoint,
        event=event,
        max_steps=opts.max_steps,
        throw=opts.throw,
    )
    escaped = sol.result == diffrax.RESULTS.event_occurred
    info = {
        "escaped": escaped,
        "t_escape": jnp.where(escaped, sol.ts[1][-1], jnp.inf),
        "result": sol.result,
        "num_steps": sol.stats["num_steps"],
    }
    return sol.ys[0], info


def _bilateral_contact(ts):
    zero = jnp.zeros((), dtype=ts.dtype)
    return {
        "in_contact": jnp.ones(ts.shape, dtype=bool),
        "airborne_fraction": zero,
        "n_flights": jnp.zeros((), dtype=int),
        "longest_flight": zero,
        "largest_gap": zero,
        "peak_touchdown_load": zero,
        "t_switch": jnp.zeros((0,), dtype=ts.dtype),
        "n_switches": jnp.zeros((), dtype=int),
        "switches_exhausted": jnp.zeros((), dtype=bool),
    }


# ---------------------------------------------------------------------------
# unilateral contact: one solve per contact phase


def _mode_field(t, y, args):
    """The vector field of one contact phase; ``args = (car, road, airborne)``."""
    car, road, airborne = args[0], args[1], args[2]
    z, _, _ = road(t)
    a1, a2 = mode_accelerations(car, y[0], y[1], y[2], y[3], z, airborne)
    return jnp.stack([y[2], y[3], a1, a2])


def _switch_event(saddle, detect_escape: bool) -> diffrax.Event:
    """One scalar condition that rises through 0 at the end of a contact phase: in contact
    max(x1, saddle - x1) (lift-off, x1 up through 0; with ``detect_escape`` and mu1 > 0
    also the escape, x1 down through the saddle of the tire potential), airborne -x1
    (touchdown, x1 down through 0). Scalar, so the switch time is found by bisection in
    the step that detected it. ``args = (car, road, airborne, t_start)``: at the phase's
    start time the condition is -1 whatever the rounding of x1 there, so a flight (or a
    contact) shorter than one step still ends in that step instead of being missed (a
    missed touchdown would let the wheel fall through the road). `_escaped_at` tells the
    escape from a lift-off afterwards."""

    def cond(t, y, args, **kw):
        car, road, air, t_start = args
        x1 = y[0] - road(t)[0]
        esc = jnp.where(car.mu1 > 0, saddle - x1, -jnp.inf) if detect_escape else -jnp.inf
        value = jnp.where(air, -x1, jnp.maximum(x1, esc))
        return jnp.where(t <= t_start, -1.0, value)

    return diffrax.Event(cond, root_finder=_root_finder(), direction=True)


def _escaped_at(car, saddle, x1_end, airborne):
    """True where a contact phase ended at the saddle (x1 nearer the saddle than 0)."""
    return ~airborne & (car.mu1 > 0) & (x1_end < 0.5 * saddle)


def _phase_solve(car, road, c, t1, ts, event, opts):
    """One contact phase from the carry's (t, y, airborne) to t1 or the next event."""
    return diffrax.diffeqsolve(
        diffrax.ODETerm(_mode_field),
        opts.solver,
        c["t"],
        t1,
        None,
        c["y"],
        args=(car, road, c["air"], c["t"]),
        saveat=diffrax.SaveAt(
            subs=[diffrax.SubSaveAt(ts=jnp.clip(ts, c["t"], t1)), diffrax.SubSaveAt(t1=True)]
        ),
        stepsize_controller=opts.controller,
        adjoint=opts.adjoint,
        event=event,
        max_steps=opts.max_steps,
        throw=opts.throw,
    )


def _phase_step(car, road, t1, ts, event, saddle, opts):
    """The loop body: solve one phase, keep its samples, record the switch ending it."""

    def body(c):
        sol = _phase_solve(car, road, c, t1, ts, event, opts)
        t_end, y_end = sol.ts[1][-1], sol.ys[1][-1]
        hit = sol.result == diffrax.RESULTS.event_occurred
        escaped = hit & _escaped_at(car, saddle, y_end[0] - road(t_end)[0], c["air"])
        switched = hit & ~escaped
        take = (ts >= c["t"]) & (ts <= t_end)
        span = t_end - c["t"]
        air = c["air"]
        return {
            "k": c["k"] + 1,
            "t": t_end,
            "y": y_end,
            "air": jnp.where(switched, ~air, air),
            "done": ~switched,
            "escaped": escaped,
            "result": diffrax.RESULTS.where(switched, diffrax.RESULTS.successful, sol.result),
            "ys": jnp.where(take[:, None], sol.ys[0], c["ys"]),
            "air_s": jnp.where(take, air, c["air_s"]),
            "t_switch": c["t_switch"].at[c["n_sw"]].set(jnp.where(switched, t_end, jnp.inf)),
            "n_sw": c["n_sw"] + switched,
            "airborne": c["airborne"] + jnp.where(air, span, 0.0),
            "longest": jnp.maximum(c["longest"], jnp.where(air, span, 0.0)),
            "n_flights": c["n_flights"] + (switched & ~air),
            "first_td": jnp.where(switched & air, jnp.minimum(c["first_td"], t_end), c["first_td"]),
            "num_steps": c["num_steps"] + sol.stats["num_steps"],
        }

    return body


def _solve_unilateral(car, road, t0, t1, ts, yabs0, saddle, opts):
    """The loop of contact phases (at most max_switches + 1; reverse-differentiable)."""
    n = opts.max_switches
    air0 = (yabs0[0] - road(t0)[0]) > 0
    inf = jnp.asarray(jnp.inf, dtype=ts.dtype)
    zero = jnp.zeros((), dtype=ts.dtype)
    init = {
        "k": jnp.zeros((), dtype=int),
        "t": t0,
        "y": yabs0,
        "air": air0,
        "done": jnp.zeros((), dtype=bool),
        "escaped": jnp.zeros((), dtype=bool),
        "result": diffrax.RESULTS.successful,
        "ys": jnp.full((ts.shape[0], 4), jnp.nan, dtype=ts.dtype),
        "air_s": jnp.zeros(ts.shape, dtype=bool),
        "t_switch": jnp.full((n + 1,), jnp.inf, dtype=ts.dtype),
        "n_sw": jnp.zeros((), dtype=int),
        "airborne": zero,
        "longest": zero,
        "n_flights": air0.astype(int),
        "first_td": inf,
        "num_steps": jnp.zeros((), dtype=int),
    }
    event = _switch_event(saddle, opts.detect_escape)
    c = eqxi.while_loop(
        lambda c: ~c["done"] & (c["k"] <= n),
        _phase_step(car, road, t1, ts, event, saddle, opts),
        init,
        max_steps=n + 1,
        kind="checkpointed",
    )
    exhausted = ~c["done"]
    result = diffrax.RESULTS.where(exhausted, diffrax.RESULTS.max_steps_reached, c["result"])
    ys = c["ys"]
    if opts.throw:
        ys = check(
            ys, exhausted, f"more than max_switches = {n} lift-offs and touchdowns before t1"
        )
    info = {
        "escaped": c["escaped"],
        "t_escape": jnp.where(c["escaped"], c["t"], jnp.inf),
        "result": result,
        "num_steps": c["num_steps"],
        "t_reached": c["t"],
        "t0": t0,
        "air_s": c["air_s"],
        "t_switch": c["t_switch"][:n],
        "n_sw": jnp.minimum(c["n_sw"], n),
        "exhausted": exhausted,
        "airborne": c["airborne"],
        "longest": c["longest"],
        "n_flights": c["n_flights"],
        "first_td": c["first_td"],
    }
    return ys, info


def _contact_summary(ts, valid, out, info):
    """The contact fields of `Simulation` from the located switches and the samples."""
    air_s = info["air_s"] & valid
    after_td = valid & ~info["air_s"] & (ts >= info["first_td"])
    duration = jnp.maximum(info["t_reached"] - info["t0"], jnp.finfo(ts.dtype).tiny)
    return {
        "in_contact": ~info["air_s"],
        "airborne_fraction": info["airborne"] / duration,
        "n_flights": info["n_flights"],
        "longest_flight": info["longest"],
        "largest_gap": jnp.max(jnp.where(air_s, out["x1"], 0.0), initial=0.0),
        "peak_touchdown_load": jnp.max(jnp.where(after_td, out["tire_force"], 0.0), initial=0.0),
        "t_switch": info["t_switch"],
        "n_switches": info["n_sw"],
        "switches_exhausted": info["exhausted"],
    }
