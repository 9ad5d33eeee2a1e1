"""The fit's model on a log's own sample grid.

Driven by the measured ground height z (a natural cubic spline through the
samples, `qcar_jax.model._spline`, differentiable in z) or by a known analytic
`Road`, started at rest in static equilibrium on z(t0) plus an optional
initial-state offset, and integrated with classical RK4 on the sample grid
(``substeps`` RK4 steps per sample interval), so the model is evaluated exactly
at the sample times and never steps across a spline knot. A Diffrax path
(``integrator="diffrax"``: ``diffeqsolve`` with ``StepTo`` on the same grid,
``SaveAt(ts=t)``, forward-mode adjoint) gives the same numbers; it is ~20-30x
slower per Jacobian for this 4-state system on CPU (`experiments/bench_fit.py`
measures both), so it is not the default.

States are absolute: y = (xb1, x2, vb1, v2) [m, m, m/s, m/s] (docs/model.md); times [s].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..model._car import QuarterCar
from ..model._equations import accelerations, vector_field
from ..model._roads import Road, Sampled
from ..model._spline import evaluate, natural_spline_second_derivatives, values_at_fractions

INTEGRATORS = ("rk4", "diffrax")

GROUNDS = ("spline", "local6")
"""How the model reads the sampled z between samples: ``"spline"`` (the natural
cubic spline, the fit's model) or ``"local6"`` (local degree-5 polynomials
through 6 neighbouring samples, O(h^6) inside the log and at its ends: the
reference that estimates the spline's interpolation error, `local_poly_weights`)."""

LOCAL_POINTS = 6


def local_poly_weights(t, n_valid, i0, targets, derivative: bool = False):
    """Weights (M, T, 6) and sample indices (M, 6) of the local degree-5 polynomial
    through the 6 samples starting at ``clip(i0 - 2, 0, n_valid - 6)`` (M,) at the
    times ``targets`` (M, T) [s]: its value there (or, ``derivative``, its time
    derivative [1/s]) is ``sum(w * z[idx][:, None, :], -1)``. Lagrange basis in
    closed form (no linear solve)."""
    n = LOCAL_POINTS
    j0 = jnp.clip(i0 - 2, 0, jnp.maximum(n_valid - n, 0))
    idx = j0[:, None] + jnp.arange(n)
    x = t[idx][:, None, :]  # (M, 1, 6)
    diff = x[..., :, None] - x[..., None, :]  # x_j - x_m, (M, 1, 6, 6)
    eye = jnp.eye(n, dtype=bool)
    denom = jnp.prod(jnp.where(eye, 1.0, diff), axis=-1)  # (M, 1, 6)
    d = targets[..., None] - x  # s - x_m, (M, T, 6)
    # numerators prod_{m != j} (s - x_m), as a (M, T, j, m) product
    terms = jnp.where(eye, 1.0, d[..., None, :])
    if not derivative:
        return jnp.prod(terms, axis=-1) / denom, idx
    # d/ds prod_{m != j} (s - x_m) = sum_{l != j} prod_{m != j, l} (s - x_m)
    drop = jnp.where(eye[:, None, :] | eye[None, :, :], 1.0, d[..., None, None, :])  # (M,T,j,l,m)
    num = jnp.sum(jnp.where(eye, 0.0, jnp.prod(drop, axis=-1)), axis=-1)
    return num / denom, idx


def stage_fractions(substeps: int):
    """The RK4 stage times' fractions k / (2 substeps), k = 0..2 substeps, of a sample
    interval."""
    K = 2 * substeps
    return jnp.arange(K + 1) / K


def stage_inputs(t, z, n_valid, road: Road | None, substeps: int, ground: str = "spline"):
    """Ground height at every RK4 stage time: (N-1, 2 substeps + 1) array, row i
    at t_i + h_i k / (2 substeps), k = 0..2 substeps; and z at the samples (N,).
    From the spline through the measured z (``road=None``; or the ``ground`` of
    `GROUNDS`) or from ``road``."""
    b = stage_fractions(substeps)
    if road is None and ground == "local6":
        i = jnp.arange(t.shape[0] - 1)
        w, idx = local_poly_weights(t, n_valid, i, t[:-1, None] + jnp.diff(t)[:, None] * b)
        return jnp.sum(w * z[idx][:, None, :], axis=-1), z
    if road is None:
        m = natural_spline_second_derivatives(t, z, n_valid)
        return values_at_fractions(t, z, m, b), z
    ts = t[:-1, None] + jnp.diff(t)[:, None] * b
    zr = lambda s: road(s)[0]
    zst = jax.vmap(jax.vmap(zr))(ts)
    return zst, jax.vmap(zr)(t)


def ground_velocity(t, z, n_valid, road: Road | None, ground: str = "spline"):
    """Ground velocity z' [m/s] at the sample times ``t`` (N,): of ``road``, or (``road``
    None) of the natural spline through the measured z that drives the model (or
    of the ``ground`` of `GROUNDS`)."""
    if road is None and ground == "local6":
        i = jnp.arange(t.shape[0])
        w, idx = local_poly_weights(t, n_valid, i - 1, t[:, None], derivative=True)
        return jnp.sum(w[:, 0] * z[idx], axis=-1)
    if road is None:
        return evaluate(t, z, natural_spline_second_derivatives(t, z, n_valid), t)[1]
    return jax.vmap(lambda s: road(s)[1])(t)


def rk4_interval(car: QuarterCar, y, h, zrow, substeps: int):
    """The state (4,) one sample interval of width ``h`` [s] after ``y`` (4,): ``substeps``
    classical RK4 steps with the ground height ``zrow`` (2 substeps + 1,) at the stage
    times of `stage_inputs`. The fit model's step map (its tangent is the errors-in-variables
    fit's linear model, `qcar_jax.identify._eiv`)."""

    def f(y, zz):
        a1, a2 = accelerations(car, y[0], y[1], y[2], y[3], zz)
        return jnp.stack([y[2], y[3], a1, a2])

    dt = h / substeps

    def rk4(j, y):
        zA, zM, zB = zrow[2 * j], zrow[2 * j + 1], zrow[2 * j + 2]
        k1 = f(y, zA)
        k2 = f(y + 0.5 * dt * k1, zM)
        k3 = f(y + 0.5 * dt * k2, zM)
        k4 = f(y + dt * k3, zB)
        return y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    if substeps <= 2:  # unrolled (fastest); a loop for more (compiles faster)
        for j in range(substeps):
            y = rk4(j, y)
        return y
    return jax.lax.fori_loop(0, substeps, rk4, y)


def integrate_rk4(car: QuarterCar, y0, t, zst, substeps: int):
    """Classical RK4 of the equations of motion in absolute coordinates
    y = (xb1, x2, vb1, v2), ``substeps`` steps per sample interval (`rk4_interval`), with
    the ground height at the stage times from `stage_inputs`. Returns (N, 4)."""

    def body(y, xs):
        h, zrow = xs
        y = rk4_interval(car, y, h, zrow, substeps)
        return y, y

    _, ys = jax.lax.scan(body, y0, (jnp.diff(t), zst))
    return jnp.concatenate([y0[None], ys])


def integrate_diffrax(car, y0, t, z, n_valid, road, substeps, *, solver=None, adjoint=None):
    """The same model through ``diffrax.diffeqsolve`` (``StepTo`` on the sample
    grid refined ``substeps`` times, ``SaveAt(ts=t)``; default Tsit5 and
    ``diffrax.ForwardMode()``, which supports ``jax.jacfwd``). Returns (N, 4)."""
    import diffrax  # here, not at import: only this integrator needs it

    if road is None:
        road = Sampled(t=t, zk=z, m=natural_spline_second_derivatives(t, z, n_valid))
    frac = jnp.arange(substeps) / substeps
    grid = jnp.concatenate([(t[:-1, None] + jnp.diff(t)[:, None] * frac).ravel(), t[-1:]])
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        solver or diffrax.Tsit5(),
        t[0],
        t[-1],
        None,
        y0,
        args=(car, road),
        saveat=diffrax.SaveAt(ts=t),
        stepsize_controller=diffrax.StepTo(ts=grid),
        adjoint=adjoint or diffrax.ForwardMode(),
        max_steps=int(grid.shape[0]),
        throw=False,
    )
    return sol.ys


def simulate_on_grid(
    car: QuarterCar, dy0, t, z, n_valid, road, substeps: int, integrator: str, ground="spline"
):
    """States (N, 4) [m, m, m/s, m/s] at the sample times ``t`` (N,) and the ground
    height z (N,) [m] there, from rest in static equilibrium on z(t0) plus ``dy0``
    (4,). ``z``: the measured ground height (its spline drives the model when
    ``road`` is None; the first ``n_valid`` samples are real); ``integrator``
    one of `INTEGRATORS`; ``ground`` one of `GROUNDS` (RK4 only)."""
    zst, zs = stage_inputs(t, z, n_valid, road, substeps, ground)
    x1s, x2s, _ = car.static_equilibrium()
    y0 = jnp.stack([x1s + zs[0], x2s + zs[0], 0.0 * x1s, 0.0 * x1s]) + dy0
    if integrator == "diffrax":
        ys = integrate_diffrax(car, y0, t, z, n_valid, road, substeps)
    else:
        ys = integrate_rk4(car, y0, t, zst, substeps)
    return ys, zs
