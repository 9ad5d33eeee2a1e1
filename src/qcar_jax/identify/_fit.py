"""Identify k1, k2, c2, mu1 from measured logs (see docs/fitting.md).

The model: the exact equations of motion (MODEL.md), driven by the measured
ground height z (a natural cubic spline through the samples, differentiable in
z) or by a known analytic `Road`, started at rest in static equilibrium on
z(t0) (optionally plus a fitted initial-state offset), integrated with
classical RK4 on the log's own sample grid (``substeps`` RK4 steps per sample
interval, chosen from the start's wheel-hop frequency), so the model is
evaluated exactly at the sample times and never steps across a spline knot.
A Diffrax path (``integrator="diffrax"``: ``diffeqsolve`` with
``StepTo`` on the same grid, ``SaveAt(ts=t)``, forward-mode adjoint) gives
the same numbers; it is ~20-30x slower per Jacobian for this 4-state system on CPU
(`experiments/bench_fit.py` measures both), so it is not the default.

Loss: for each log and measured channel c, residuals r = (model + offset_c -
measured) / sigma_c; ``loss`` = mean of r^2 over all residuals (about 1 at the
optimum when the noise model holds). Parameters are optimised in an
unconstrained form: k1, k2, c2 as log(p / p_start); mu1 (either sign) as
(mu1 - mu1_start) / (k1_start^2 / 4W).

Jacobians are forward mode (``jax.jacfwd`` through the integrator: cheapest
for a handful of parameters, and safe where a trial trajectory escapes the
tire's potential well). Optimizers: the built-in Levenberg-Marquardt
(``"lm"``, Nielsen's damping update, Marquardt scaling), any optimistix
least-squares solver (e.g. ``optx.LevenbergMarquardt``, ``optx.GaussNewton``)
on the residual vector, or any ``optax.GradientTransformation`` (``"adam"``: a
tuned Adam with a warm-up/cosine schedule) on the loss.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import QcarInputError, warn_if_float32
from ..model._car import PARAM_NAMES, QuarterCar, validate
from ..model._equations import accelerations
from ..model._roads import Road, Sampled
from ._logs import CHANNEL_UNITS, Log, check_same_vehicle, model_channels

FIT_NAMES = ("k1", "k2", "c2", "mu1")
"""Parameters `fit` can identify (masses and g are known)."""

_STATE_SCALE = (1e-3, 1e-3, 1e-2, 1e-2)  # m, m, m/s, m/s per unit of the nuisance


# ---------------------------------------------------------------------------
# The model on a log's sample grid
# ---------------------------------------------------------------------------


def masked_spline_second_derivatives(t, z, n_valid):
    """Second derivatives of the natural cubic spline through the first
    ``n_valid`` samples (t, z); knots beyond (padding) get 0 and do not couple.
    Equals `qcar_jax.model._roads.natural_spline_second_derivatives` when n_valid = N.
    Differentiable in z (JAX tridiagonal solve); ``n_valid`` may be traced."""
    n = t.shape[0]
    h = jnp.diff(t)
    dz = jnp.diff(z)
    if n < 3:
        return jnp.zeros_like(z)
    i = jnp.arange(1, n - 1)
    active = i < n_valid - 1
    rhs = jnp.where(active, 6 * (dz[1:] / h[1:] - dz[:-1] / h[:-1]), 0.0)
    d = jnp.where(active, 2 * (h[:-1] + h[1:]), 1.0)
    dl = jnp.where(active & (i > 1), h[:-1], 0.0)
    du = jnp.where(active & (i < n - 2), h[1:], 0.0)
    inner = jax.lax.linalg.tridiagonal_solve(dl, d, du, rhs[:, None])[:, 0]
    zero = jnp.zeros(1, z.dtype)
    return jnp.concatenate([zero, inner, zero])


def stage_inputs(t, z, n_valid, road: Road | None, substeps: int):
    """Ground height at every RK4 stage time: (N-1, 2 substeps + 1) array, row i
    at t_i + h_i k / (2 substeps), k = 0..2 substeps; and z at the samples (N,).
    From the spline through the measured z (``road=None``) or from ``road``."""
    K = 2 * substeps
    b = jnp.arange(K + 1) / K
    if road is None:
        m = masked_spline_second_derivatives(t, z, n_valid)
        h = jnp.diff(t)[:, None]
        a = 1.0 - b
        zst = (
            a * z[:-1, None]
            + b * z[1:, None]
            + ((a**3 - a) * m[:-1, None] + (b**3 - b) * m[1:, None]) * h**2 / 6
        )
        return zst, z
    ts = t[:-1, None] + jnp.diff(t)[:, None] * b
    zr = lambda s: road(s)[0]
    zst = jax.vmap(jax.vmap(zr))(ts)
    return zst, jax.vmap(zr)(t)


def integrate_rk4(car: QuarterCar, y0, t, zst, substeps: int):
    """Classical RK4 of the equations of motion in absolute coordinates
    y = (xb1, x2, vb1, v2), ``substeps`` steps per sample interval, with the
    ground height at the stage times from `stage_inputs`. Returns (N, 4)."""

    def f(y, zz):
        a1, a2 = accelerations(car, y[0], y[1], y[2], y[3], zz)
        return jnp.stack([y[2], y[3], a1, a2])

    def body(y, xs):
        h, zrow = xs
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
        else:
            y = jax.lax.fori_loop(0, substeps, rk4, y)
        return y, y

    _, ys = jax.lax.scan(body, y0, (jnp.diff(t), zst))
    return jnp.concatenate([y0[None], ys])


def integrate_diffrax(car, y0, t, z, n_valid, road, substeps, *, solver=None, adjoint=None):
    """The same model through ``diffrax.diffeqsolve`` (``StepTo`` on the sample
    grid refined ``substeps`` times, ``SaveAt(ts=t)``; default Tsit5 and
    ``diffrax.ForwardMode()``, which supports ``jax.jacfwd``). Returns (N, 4)."""
    from ..model._equations import vector_field

    if road is None:
        road = Sampled(t=t, zk=z, m=masked_spline_second_derivatives(t, z, n_valid))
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


# ---------------------------------------------------------------------------
# The least-squares problem
# ---------------------------------------------------------------------------


class Problem(eqx.Module):
    """Everything the residual function needs (a PyTree; vmappable over vehicles).

    ``car``: known values (masses, g, and the parameters not fitted);
    ``ref``: the fitted parameters' start values (u = 0); ``mu_scale``: unit of
    the scaled mu1; ``logs``, ``roads`` (None: spline of the log's z);
    ``n_valid``, ``cutoff`` per log (real samples; samples used, for
    continuation on log length); ``y0_ref`` per log (start of the
    initial-state offset, [m, m, m/s, m/s]); ``off_ref``, ``off_scale`` per log
    (channel offsets' start and unit).
    """

    car: QuarterCar
    ref: jnp.ndarray
    mu_scale: jnp.ndarray
    logs: tuple
    roads: tuple
    n_valid: tuple
    cutoff: tuple
    y0_ref: tuple
    off_ref: tuple
    off_scale: tuple
    fit: tuple[str, ...] = eqx.field(static=True)
    fit_initial_state: bool = eqx.field(static=True, default=False)
    fit_offsets: bool = eqx.field(static=True, default=False)
    substeps: int = eqx.field(static=True, default=1)
    integrator: str = eqx.field(static=True, default="rk4")

    @property
    def n_params(self) -> int:
        return len(self.fit)

    @property
    def n_unknowns(self) -> int:
        n = self.n_params
        for lg in self.logs:
            n += 4 * self.fit_initial_state + len(lg.channels) * self.fit_offsets
        return n

    def unpack(self, u):
        """(car, [(dy0, offsets) per log]) for the unconstrained vector u."""
        vals = {}
        for j, name in enumerate(self.fit):
            if name == "mu1":
                vals[name] = self.ref[j] + self.mu_scale * u[j]
            else:
                vals[name] = self.ref[j] * jnp.exp(u[j])
        car = self.car.replace(**vals)
        i = self.n_params
        per = []
        for lg, y0r, offr, offs in zip(
            self.logs, self.y0_ref, self.off_ref, self.off_scale, strict=True
        ):
            dy0 = y0r
            if self.fit_initial_state:
                dy0 = y0r + u[i : i + 4] * jnp.asarray(_STATE_SCALE)
                i += 4
            off = offr
            if self.fit_offsets:
                C = len(lg.channels)
                off = offr + u[i : i + C] * offs
                i += C
            per.append((dy0, off))
        return car, per

    def pack_params(self, car: QuarterCar):
        """The u entries of the fitted parameters of ``car``."""
        out = []
        for j, name in enumerate(self.fit):
            v = getattr(car, name)
            out.append(
                (v - self.ref[j]) / self.mu_scale if name == "mu1" else jnp.log(v / self.ref[j])
            )
        return jnp.stack(out)


def _with(prob: Problem, **kw) -> Problem:
    return dataclasses.replace(prob, **kw)


def simulate_log(prob: Problem, car, dy0, k: int, *, z=None):
    """States (N, 4) and z at the samples for log ``k`` of ``prob`` (z: override
    the measured ground height, for derivatives with respect to it)."""
    lg, road = prob.logs[k], prob.roads[k]
    z = lg.z if z is None else z
    zst, zs = stage_inputs(lg.t, z, prob.n_valid[k], road, prob.substeps)
    x1s, x2s, _, _ = car.static_equilibrium_unchecked()
    y0 = jnp.stack([x1s + zs[0], x2s + zs[0], 0.0 * x1s, 0.0 * x1s]) + dy0
    if prob.integrator == "diffrax":
        ys = integrate_diffrax(car, y0, lg.t, z, prob.n_valid[k], road, prob.substeps)
    else:
        ys = integrate_rk4(car, y0, lg.t, zst, prob.substeps)
    return ys, zs


def log_model(prob: Problem, u, k: int, *, z=None):
    """Model channels (N, C) of log ``k`` (with offsets) and the validity flag."""
    car, per = prob.unpack(u)
    dy0, off = per[k]
    ys, zs = simulate_log(prob, car, dy0, k, z=z)
    ch = model_channels(car, ys[:, 0], ys[:, 1], ys[:, 2], ys[:, 3], zs, prob.logs[k].channels)
    _, _, _, ok = car.static_equilibrium_unchecked()
    return ch + off, ok


def log_residuals(prob: Problem, u, k: int, *, z=None):
    """Weighted residuals (N, C) of log ``k``: (model - measured)/sigma, zero on
    padding and beyond the continuation cutoff; NaN where the trial parameters
    have no static equilibrium, non-finite where the trajectory escaped (the
    optimizers reject such trial points)."""
    lg = prob.logs[k]
    model, ok = log_model(prob, u, k, z=z)
    w = lg.weight * (jnp.arange(lg.t.shape[0]) < prob.cutoff[k])
    r = (model - lg.y) / lg.sigma
    r = jnp.where(ok, r, jnp.nan)
    return jnp.where(w[:, None] > 0, w[:, None] * r, 0.0)


def residuals(u, prob: Problem):
    """All weighted residuals, flattened and concatenated over the logs."""
    return jnp.concatenate([log_residuals(prob, u, k).ravel() for k in range(len(prob.logs))])


def _res_jac(u, prob):
    J, r = jax.jacfwd(lambda v: (residuals(v, prob),) * 2, has_aux=True)(u)
    return r, J


def _n_used(prob):
    n = 0.0
    for k, lg in enumerate(prob.logs):
        w = lg.weight * (jnp.arange(lg.t.shape[0]) < prob.cutoff[k])
        n = n + jnp.sum(w > 0) * len(lg.channels)
    return jnp.maximum(n, 1.0)


# ---------------------------------------------------------------------------
# Levenberg-Marquardt (built in: pure steps, so it runs in a host loop with
# progress and checkpoints, or in lax.while_loop under vmap for fleets)
# ---------------------------------------------------------------------------


class LMState(eqx.Module):
    """State of the built-in Levenberg-Marquardt iteration."""

    u: jnp.ndarray
    r: jnp.ndarray
    J: jnp.ndarray
    lam: jnp.ndarray
    nu: jnp.ndarray
    iteration: jnp.ndarray
    done: jnp.ndarray
    converged: jnp.ndarray


def lm_init(u, prob, lam=1e-3):
    r, J = _res_jac(u, prob)
    f = jnp.asarray(0.0)
    return LMState(
        u=u,
        r=r,
        J=J,
        lam=jnp.asarray(lam) + f,
        nu=jnp.asarray(2.0),
        iteration=jnp.asarray(0),
        done=~jnp.all(jnp.isfinite(J)),
        converged=jnp.asarray(False),
    )


def lm_step(state: LMState, prob, xtol=1e-10, ftol=1e-13):
    """One Levenberg-Marquardt trial step (accepted or not)."""
    u, r, J, lam, nu = state.u, state.r, state.J, state.lam, state.nu
    A = J.T @ J
    g = J.T @ r
    dA = jnp.diag(A)
    dA = jnp.maximum(dA, 1e-12 * jnp.max(dA) + 1e-300)
    Mx = A + lam * jnp.diag(dA)
    # solve in the Marquardt-scaled variables for conditioning
    s = 1.0 / jnp.sqrt(dA)
    delta = -s * jnp.linalg.solve(Mx * s[:, None] * s[None, :], g * s)
    un = u + delta
    rn, Jn = _res_jac(un, prob)
    loss, lossn = 0.5 * jnp.sum(r**2), 0.5 * jnp.sum(rn**2)
    pred = -(g @ delta) - 0.5 * delta @ A @ delta
    actual = loss - lossn
    rho = actual / jnp.where(pred > 0, pred, 1e-300)
    ok = jnp.isfinite(lossn) & jnp.all(jnp.isfinite(Jn)) & (actual > 0) & (pred > 0)
    step_small = jnp.max(jnp.abs(delta)) <= xtol * (1.0 + jnp.max(jnp.abs(u)))
    f_small = actual <= ftol * loss
    converged = (ok & (step_small | f_small)) | (~ok & step_small)
    stuck = lam > 1e16
    lam_new = jnp.where(ok, lam * jnp.maximum(1 / 3, 1 - (2 * rho - 1) ** 3), lam * nu)
    nu_new = jnp.where(ok, 2.0, nu * 2.0)
    pick = lambda a, b: jnp.where(ok, a, b)
    return LMState(
        u=pick(un, u),
        r=pick(rn, r),
        J=pick(Jn, J),
        lam=jnp.maximum(lam_new, 1e-12),
        nu=nu_new,
        iteration=state.iteration + 1,
        done=converged | stuck,
        converged=converged,
    )


def lm_solve(u0, prob, max_steps: int, xtol=1e-10, ftol=1e-13, lam0=1e-3):
    """The whole LM solve as one ``lax.while_loop`` (vmappable)."""
    st = lm_init(u0, prob, lam0)

    def cond(s):
        return (~s.done) & (s.iteration < max_steps)

    return jax.lax.while_loop(cond, lambda s: lm_step(s, prob, xtol, ftol), st)


lm_solve_jit = eqx.filter_jit(lm_solve)
_res_jac_jit = eqx.filter_jit(_res_jac)


def evaluate(u, prob: Problem):
    """Weighted residuals and their Jacobian at ``u`` as host arrays (one
    compiled function per problem structure, shared by every stage of a fit:
    new values, cutoffs and start points never recompile)."""
    r, J = _res_jac_jit(jnp.asarray(u, dtype=float), prob)
    return np.asarray(r), np.asarray(J)


def _n_used_host(prob) -> int:
    n = 0
    for k, lg in enumerate(prob.logs):
        w = np.asarray(lg.weight) * (np.arange(lg.n_samples) < int(prob.cutoff[k]))
        n += int(np.sum(w > 0)) * len(lg.channels)
    return max(n, 1)


def _split(prob, r):
    """Per-log (N, C) blocks of a flat residual vector."""
    out, i = [], 0
    for lg in prob.logs:
        m = lg.n_samples * len(lg.channels)
        out.append(r[i : i + m].reshape(lg.n_samples, len(lg.channels)))
        i += m
    return out


def lm_host(
    u,
    prob,
    steps,
    *,
    xtol=1e-10,
    ftol=1e-13,
    lam=1e-3,
    callback=None,
    it0=0,
    on_iterate=None,
    rj=None,
):
    """The built-in Levenberg-Marquardt in a host loop (same update as `lm_step`).

    Each iteration: one compiled residual-and-Jacobian evaluation (forward
    mode) at the trial point; the P x P damped normal equations are solved on
    the host. Returns (u, r, J, iterations, converged)."""
    rj = rj or (lambda v: evaluate(v, prob))
    u = np.asarray(u, dtype=float)
    r, J = rj(u)
    n_used = _n_used_host(prob) if isinstance(prob, Problem) else max(r.size, 1)
    nu = 2.0
    converged = False
    it = 0
    while it < steps:
        it += 1
        A = J.T @ J
        g = J.T @ r
        dA = np.maximum(np.diag(A), 1e-12 * np.max(np.diag(A)) + 1e-300)
        sc = 1.0 / np.sqrt(dA)
        Mx = (A + lam * np.diag(dA)) * np.outer(sc, sc)
        try:
            delta = -sc * np.linalg.solve(Mx, g * sc)
        except np.linalg.LinAlgError:
            delta = -sc * np.linalg.lstsq(Mx, g * sc, rcond=None)[0]
        un = u + delta
        rn, Jn = rj(un)
        loss, lossn = 0.5 * float(r @ r), 0.5 * float(rn @ rn)
        pred = float(-(g @ delta) - 0.5 * delta @ A @ delta)
        actual = loss - lossn
        ok = bool(np.isfinite(lossn) and np.all(np.isfinite(Jn)) and actual > 0 and pred > 0)
        step_small = float(np.max(np.abs(delta))) <= xtol * (1.0 + float(np.max(np.abs(u))))
        if ok:
            rho = actual / pred
            lam = max(lam * max(1 / 3, 1 - (2 * rho - 1) ** 3), 1e-12)
            nu = 2.0
            u, r, J = un, rn, Jn
            if on_iterate is not None:
                on_iterate(u, it0 + it)
        else:
            lam *= nu
            nu *= 2.0
        if callback is not None:
            callback(it0 + it, float(r @ r) / n_used)
        if (ok and (step_small or actual <= ftol * loss)) or (not ok and step_small):
            converged = True
            break
        if lam > 1e16:
            break
    return u, r, J, it, converged


@eqx.filter_jit
def _optx_solve(u0, prob, solver, max_steps):
    import optimistix as optx

    sol = optx.least_squares(
        residuals, solver, u0, args=prob, max_steps=max_steps, throw=False, options={"jac": "fwd"}
    )
    return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]


def default_adam(steps: int):
    """The default optax transformation: Adam on the unconstrained parameters
    (log k1, k2, c2; scaled mu1) with a 5 % linear warm-up to 0.05 and a cosine
    decay to 1e-6 over ``steps``, gradient clipped to norm 1e3."""
    import optax

    sched = optax.warmup_cosine_decay_schedule(
        init_value=1e-3,
        peak_value=0.05,
        warmup_steps=max(1, steps // 20),
        decay_steps=max(2, steps),
        end_value=1e-6,
    )
    return optax.chain(optax.clip_by_global_norm(1e3), optax.adam(sched))


# ---------------------------------------------------------------------------
# Result
# ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FitResult:
    """Result of `fit` (host values; `to_json` gives the FORMATS.md document).

    ``car``: the fitted vehicle; ``params``: its seven values; ``fit``: names
    fitted; ``stderr``: standard errors {name: value} (sandwich estimator with
    the noise of the measured z propagated, when ``z_noise``); ``stderr_cramer_rao``:
    the Cramér-Rao bound (measurement noise only); ``correlation``: in ``fit``
    order; ``cov``: covariance [SI^2]; ``loss``: mean squared weighted residual;
    ``rms_residual`` {channel: RMS of model - measured, channel units};
    ``converged``, ``iterations``, ``seconds``, ``warnings``; ``nuisance``:
    fitted initial-state offsets and channel offsets per log; ``noise``: the
    noise levels used {log: {channel: sigma}}; ``substeps``, ``optimizer``;
    ``bias_correction``: {name: correction applied} for the errors-in-variables
    bias due to the noise of z (already included in ``params``; ``loss`` and
    ``rms_residual`` are at the corrected parameters).
    """

    car: QuarterCar
    params: dict
    fit: tuple
    stderr: dict
    stderr_cramer_rao: dict
    correlation: list
    cov: np.ndarray
    loss: float
    rms_residual: dict
    converged: bool
    iterations: int
    seconds: float
    warnings: list
    nuisance: dict
    noise: dict
    substeps: int
    optimizer: str
    u: np.ndarray = dataclasses.field(repr=False, default=None)
    problem: Problem = dataclasses.field(repr=False, default=None)
    bias_correction: dict = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict:
        """The FORMATS.md JSON keys (plus ``stderr_cramer_rao``, ``nuisance``,
        ``noise``, ``optimizer``)."""
        return {
            "params": self.params,
            "stderr": self.stderr,
            "correlation": self.correlation,
            "loss": self.loss,
            "rms_residual": self.rms_residual,
            "converged": self.converged,
            "iterations": self.iterations,
            "seconds": self.seconds,
            "warnings": list(self.warnings),
            "fit": list(self.fit),
            "stderr_cramer_rao": self.stderr_cramer_rao,
            "nuisance": self.nuisance,
            "noise": self.noise,
            "optimizer": self.optimizer,
            "bias_correction": self.bias_correction,
        }


# ---------------------------------------------------------------------------
# Building the problem
# ---------------------------------------------------------------------------


def _parse_fit(fit) -> tuple[str, ...]:
    if isinstance(fit, str):
        fit = [s.strip() for s in fit.split(",") if s.strip()]
    fit = tuple(fit)
    bad = [f for f in fit if f not in FIT_NAMES]
    if bad:
        raise QcarInputError(
            f"cannot fit {', '.join(map(repr, bad))}: fittable parameters are "
            f"{', '.join(FIT_NAMES)} (masses and g are known)"
        )
    if len(set(fit)) != len(fit):
        raise QcarInputError(f"parameter named twice in fit={','.join(fit)}")
    if not fit:
        raise QcarInputError("nothing to fit: name at least one of k1, k2, c2, mu1")
    return fit


def auto_substeps(car: QuarterCar, logs: Sequence[Log], *, target: float = 0.05) -> int:
    """RK4 steps per sample interval so that omega_max * dt <= ``target``, with
    omega_max 1.3 x the start's linear wheel-hop frequency about x = 0 (an upper
    bound for the fit's excursions). RK4's error then is far below the noise."""
    w1, w2 = car.linear_frequencies("origin")
    wmax = 1.3 * float(max(w1, w2))
    hmax = max(float(np.max(np.diff(np.asarray(lg.t)))) for lg in logs)
    return max(1, int(math.ceil(hmax * wmax / target)))


def _as_list(x, n, what):
    if x is None:
        return [None] * n
    if isinstance(x, (Road, Log)) or not isinstance(x, Sequence):
        x = [x]
    x = list(x)
    if len(x) != n:
        raise QcarInputError(f"{len(x)} {what} given for {n} logs")
    return x


def _start_car(car: QuarterCar, init) -> QuarterCar:
    if init is None:
        start = car
    elif isinstance(init, QuarterCar):
        start = init
    else:
        init = dict(init)
        bad = sorted(set(init) - set(PARAM_NAMES))
        if bad:
            raise QcarInputError(
                f"unknown parameter(s) in init: {', '.join(bad)}; allowed {', '.join(FIT_NAMES)}"
            )
        start = car.replace(**{k: float(v) for k, v in init.items()})
    return validate(start)


def build_problem(
    car: QuarterCar,
    logs: Sequence[Log],
    *,
    fit=FIT_NAMES,
    roads=None,
    fit_initial_state: bool = False,
    fit_offsets: bool = False,
    substeps: int | None = None,
    integrator: str = "rk4",
) -> Problem:
    """The least-squares `Problem` for logs of one vehicle started at ``car``."""
    fit = _parse_fit(fit)
    logs = list(logs)
    roads = _as_list(roads, len(logs), "roads")
    if integrator not in ("rk4", "diffrax"):
        raise QcarInputError(f"integrator {integrator!r}: use 'rk4' or 'diffrax'")
    sub = auto_substeps(car, logs) if substeps is None else int(substeps)
    if sub < 1:
        raise QcarInputError(f"substeps = {substeps} must be >= 1")
    W = float(car.weight)
    k1 = float(car.k1)
    return Problem(
        car=car,
        ref=jnp.asarray([float(getattr(car, n)) for n in fit]),
        mu_scale=jnp.asarray(k1**2 / (4 * W)),
        # names are static: stripped so that logs of one shape share compiled code
        logs=tuple(dataclasses.replace(lg, name="", vehicle=None) for lg in logs),
        roads=tuple(roads),
        n_valid=tuple(jnp.asarray(int(np.sum(np.asarray(lg.weight) > 0))) for lg in logs),
        cutoff=tuple(jnp.asarray(lg.n_samples) for lg in logs),
        y0_ref=tuple(jnp.zeros(4) for _ in logs),
        off_ref=tuple(jnp.zeros(len(lg.channels)) for lg in logs),
        off_scale=tuple(
            jnp.asarray(np.maximum(np.std(np.asarray(lg.y), axis=0), 1e-300) * 1e-2) for lg in logs
        ),
        fit=fit,
        fit_initial_state=bool(fit_initial_state),
        fit_offsets=bool(fit_offsets),
        substeps=sub,
        integrator=integrator,
    )


def _first_bad_time(prob: Problem, r) -> float | None:
    """Time of the first non-finite model sample (escape, or no equilibrium)."""
    for lg, rk in zip(prob.logs, _split(prob, r), strict=True):
        fin = np.all(np.isfinite(rk), axis=1)
        if not fin.all():
            return float(np.asarray(lg.t)[np.argmin(fin)])
    return None


# ---------------------------------------------------------------------------
# fit
# ---------------------------------------------------------------------------


def fit(
    car: QuarterCar,
    logs: Log | Sequence[Log],
    *,
    fit: Sequence[str] | str = FIT_NAMES,
    init: Mapping[str, float] | QuarterCar | None = None,
    optimizer="lm",
    steps: int | None = None,
    roads=None,
    fit_initial_state: bool = False,
    fit_offsets: bool = False,
    substeps: int | None = None,
    integrator: str = "rk4",
    continuation: bool | str = "auto",
    z_noise: bool = True,
    same_vehicle: bool = False,
    callback: Callable[[int, float], None] | None = None,
    checkpoint: str | None = None,
    resume: bool = False,
    xtol: float = 1e-10,
    ftol: float = 1e-13,
    bias_correction: bool = True,
) -> FitResult:
    """Fit parameters of ``car`` to one or more logs of one vehicle.

    Args:
        car: the vehicle: known masses and g, values of the parameters not
            fitted, and (unless ``init``) the start of the fitted ones.
        logs: one `Log` or several of the same vehicle (they share the
            parameters; each keeps its own initial state and offsets).
        fit: names among k1, k2, c2, mu1 (default all four), or "k1,mu1".
        init: start values {name: value} (or a QuarterCar) overriding ``car``.
        optimizer: ``"lm"`` (built-in Levenberg-Marquardt, default), ``"adam"``
            (`default_adam`), any ``optax.GradientTransformation``, or any
            optimistix least-squares solver (e.g. ``optx.LevenbergMarquardt(
            rtol=1e-10, atol=1e-10)``).
        steps: iteration limit (default 100 for LM/optimistix, 2000 for optax).
        roads: per log, a known analytic `Road` instead of the spline of the
            measured z (None: use z).
        fit_initial_state: also fit each log's initial state (4 values) as an
            offset from rest in static equilibrium.
        fit_offsets: also fit a constant offset per log and channel.
        substeps: RK4 steps per sample interval (default `auto_substeps`).
        integrator: ``"rk4"`` (lean scan, default) or ``"diffrax"``.
        continuation: fit growing prefixes of the logs (1/8, 1/4, 1/2, all)
            before the whole, for robustness to a poor start on long logs.
            ``"auto"`` (default): fit directly first, and repeat with
            continuation if that does not converge to a loss near the one the
            noise levels predict; True: always; False: never.
        z_noise: account for the noise of the measured z (which drives the
            model) in the standard errors (sandwich estimator, see
            `qcar_jax.identify._uncertainty`). Only for logs driven by their z.
        same_vehicle: fit logs that name different vehicles as one anyway.
        bias_correction: remove the first-order errors-in-variables bias that
            the noise of the measured z causes (`qcar_jax.identify._uncertainty.
            input_noise_bias`; with ``z_noise``, for logs driven by their z).
        callback: ``callback(iteration, loss)`` after each iteration.
        checkpoint: file (.npz) to save the iterate to, atomically, as it goes;
            ``resume=True`` starts from it.

    Raises `QcarInputError` for bad input, including a start whose simulation
    escapes the tire's potential well even after retrying from a safer start
    (smaller mu1).
    """
    from ._uncertainty import fit_uncertainty

    t_start = time.perf_counter()
    logs = [logs] if isinstance(logs, Log) else list(logs)
    if not logs:
        raise QcarInputError("no logs to fit")
    if not same_vehicle:
        check_same_vehicle(logs)
    fit = _parse_fit(fit)
    start = _start_car(car, init)
    warnings: list[str] = []
    warn_if_float32(start.k1, logs[0].t)

    ckpt = None
    if resume:
        if checkpoint is None:
            raise QcarInputError("resume needs a checkpoint file")
        ckpt = _load_checkpoint(checkpoint, fit, logs)
        if ckpt is not None:
            start = start.replace(**{n: float(v) for n, v in zip(fit, ckpt["params"], strict=True)})
    prob = build_problem(
        start,
        logs,
        fit=fit,
        roads=roads,
        fit_initial_state=fit_initial_state,
        fit_offsets=fit_offsets,
        substeps=substeps,
        integrator=integrator,
    )
    n_res = sum(lg.n_samples * len(lg.channels) for lg in logs)
    if n_res <= prob.n_unknowns:
        raise QcarInputError(
            f"too few samples: {n_res} measured values for {prob.n_unknowns} unknowns"
        )
    u0 = jnp.zeros(prob.n_unknowns)
    if ckpt is not None and ckpt["u"].shape == u0.shape:
        u0 = u0.at[len(fit) :].set(jnp.asarray(ckpt["u"][len(fit) :]))

    # a start that escapes the well: retry from a safer (less nonlinear) start
    r0, _ = evaluate(u0, prob)
    bad_t = _first_bad_time(prob, r0)
    if bad_t is not None:
        tried = []
        if "mu1" in fit:
            j = fit.index("mu1")
            mu_start = float(prob.ref[j])
            for factor in (0.5, 0.25, 0.0):
                u_try = u0.at[j].set(mu_start * (factor - 1.0) / float(prob.mu_scale))
                tried.append(f"{mu_start * factor:.4g}")
                if _first_bad_time(prob, evaluate(u_try, prob)[0]) is None:
                    warnings.append(
                        f"the start's simulation escaped the tire's potential well at t = "
                        f"{bad_t:.6g} s; retried from the safer start mu1 = "
                        f"{mu_start * factor:.6g} N/m^2"
                    )
                    u0 = u_try
                    bad_t = None
                    break
        if bad_t is not None:
            raise QcarInputError(
                f"the simulation from the start ({_fmt_params(start, fit)}) escapes the tire's "
                f"potential well (or has no static equilibrium) at t = {bad_t:.6g} s"
                + (f", also from mu1 = {', '.join(tried)}" if tried else "")
                + "; give a start closer to the truth with --init"
            )

    is_optax = _is_optax(optimizer)
    name = _optimizer_name(optimizer)
    if steps is None:
        steps = 2000 if is_optax else 100
    steps = int(steps)
    if steps < 1:
        raise QcarInputError(f"steps = {steps} must be >= 1")

    first_stage = 0 if ckpt is None else int(ckpt["stage"])
    total_it = 0 if ckpt is None else int(ckpt["iteration"])
    u = np.asarray(u0)

    def saver(stage):
        if checkpoint is None:
            return None
        return lambda v, it: _save_checkpoint(checkpoint, prob, v, fit, logs, stage, it)

    final_stage = len(CONTINUATION)

    def direct(u_start, it0, stage0):
        if is_optax:
            tx = default_adam(steps) if optimizer == "adam" else optimizer
            return _run_optax(tx, u_start, prob, steps, callback, it0, saver(final_stage))
        u_c, it_c = u_start, 0
        if stage0 < final_stage:  # continuation on log length
            for stage, frac in enumerate(CONTINUATION):
                if stage < stage0:
                    continue
                cut = tuple(jnp.asarray(max(int(lg.n_samples * frac), 8)) for lg in logs)
                u_c, it, _ = _run_ls(
                    optimizer,
                    u_c,
                    _with(prob, cutoff=cut),
                    steps,
                    1e-6,
                    1e-8,
                    callback,
                    it0 + it_c,
                    saver(stage),
                )
                it_c += it
        u_c, it, conv = _run_ls(
            optimizer, u_c, prob, steps, xtol, ftol, callback, it0 + it_c, saver(final_stage)
        )
        return u_c, it_c + it, conv

    if continuation is True or (ckpt is not None and first_stage < final_stage):
        u, total, converged = direct(u, total_it, first_stage)
    else:
        u, total, converged = direct(u, total_it, final_stage)
    total_it = total
    r, J = evaluate(u, prob)
    unc = fit_uncertainty(u, prob, z_noise=z_noise, rj=(r, J))
    n_used = _n_used_host(prob)
    loss = float(r @ r) / n_used
    misfit = not np.isfinite(loss) or loss > 2.0 * unc["expected_loss"] + 1.0
    if continuation == "auto" and not is_optax and (misfit or not converged):
        # a poor start on a long log: fit growing prefixes, keep the better fit
        u2, it2, conv2 = direct(np.asarray(u0), total_it, 0)
        total_it = it2
        r2, J2 = evaluate(u2, prob)
        loss2 = float(r2 @ r2) / n_used
        if np.isfinite(loss2) and not loss2 >= loss:
            u, r, J, loss, converged = u2, r2, J2, loss2, conv2
            unc = fit_uncertainty(u, prob, z_noise=z_noise, rj=(r, J))
            warnings.append(
                "the direct fit from the start did not converge to a good fit; "
                "the fit was repeated with continuation on log length"
            )
    u, r, J, unc, bias = _apply_bias_correction(
        u, prob, r, J, unc, bias_correction and z_noise, warnings
    )
    loss = float(r @ r) / n_used
    if not np.all(np.isfinite(r)):
        warnings.append(
            "the fitted model's simulation is not finite on some samples "
            "(escaped the well); the result is not reliable"
        )
    warnings += unc["warnings"]
    if not converged:
        warnings.append(f"the optimizer did not converge in {steps} steps")
    expected = unc["expected_loss"]
    if np.isfinite(loss) and loss > 2.0 * expected + 1.0:
        warnings.append(
            f"the loss {loss:.3g} is far above the {expected:.3g} expected from the noise "
            "levels: the model does not fit these logs well (wrong masses, unmodelled "
            "dynamics, a local minimum) or the noise levels are too small; the standard "
            "errors assume a good fit"
        )
    return _make_result(
        u,
        prob,
        r,
        unc,
        converged,
        total_it,
        time.perf_counter() - t_start,
        warnings,
        name,
        [lg.name for lg in logs],
        bias,
    )


def _apply_bias_correction(u, prob, r, J, unc, enabled, warnings, probes=16):
    """Correct the errors-in-variables bias due to the noise of z (see
    `qcar_jax.identify._uncertainty.input_noise_bias`); returns the new (u, r, J, unc,
    {name: applied correction})."""
    from ._uncertainty import fit_uncertainty, input_noise_bias

    if not enabled or not np.all(np.isfinite(r)):
        return u, r, J, unc, {}
    du, cdu = input_noise_bias(u, prob, r, J, probes=probes)
    if not np.any(du):
        return u, r, J, unc, {}
    u_new = np.asarray(u) + du
    r_new, J_new = evaluate(u_new, prob)
    if not np.all(np.isfinite(r_new)):
        warnings.append(
            "the errors-in-variables correction was not applied (its model escaped the well)"
        )
        return u, r, J, unc, {}
    unc_new = fit_uncertainty(u_new, prob, z_noise=True, rj=(r_new, J_new), extra_cov_u=cdu)
    car0, _ = prob.unpack(jnp.asarray(u))
    car1, _ = prob.unpack(jnp.asarray(u_new))
    bias = {n: float(getattr(car1, n)) - float(getattr(car0, n)) for n in prob.fit}
    se = np.sqrt(np.maximum(np.diag(unc_new["cov"]), 0))
    big = [
        f"{n} by {abs(bias[n]) / s:.2g}"
        for n, s in zip(prob.fit, se, strict=True)
        if s > 0 and abs(bias[n]) > s
    ]
    if big:
        warnings.append(
            "the noise of the measured z biases plain least squares (errors in variables) "
            f"by more than a standard error ({', '.join(big)} standard errors); the estimates "
            "are corrected to first order, but a larger residual bias is possible: a log "
            "that excites the wheel hop, or a cleaner z, reduces it"
        )
    return u_new, r_new, J_new, unc_new, bias


CONTINUATION = (1 / 8, 1 / 4, 1 / 2)
"""Fractions of each log fitted in turn before the whole (``continuation``)."""


def _fmt_params(car, names):
    return ", ".join(f"{n} = {float(getattr(car, n)):.6g}" for n in names)


def _is_optax(opt) -> bool:
    if isinstance(opt, str):
        return opt == "adam"
    try:
        import optax

        return isinstance(opt, optax.GradientTransformation)
    except ImportError:  # pragma: no cover
        return False


def _optimizer_name(opt) -> str:
    if isinstance(opt, str):
        if opt not in ("lm", "adam"):
            raise QcarInputError(
                f"optimizer {opt!r}: use 'lm', 'adam', an optax "
                "GradientTransformation or an optimistix least-squares solver"
            )
        return opt
    return type(opt).__name__


def _run_ls(optimizer, u, prob, steps, xtol, ftol, callback, it0, on_iterate):
    """Least-squares optimizer: built-in LM in a host loop, or optimistix."""
    if not isinstance(optimizer, str):
        import optimistix as optx

        if not isinstance(optimizer, optx.AbstractLeastSquaresSolver):
            raise QcarInputError(f"unsupported optimizer {optimizer!r}")
        u_new, ok, n = _optx_solve(jnp.asarray(u), prob, optimizer, steps)
        u_new, n = np.asarray(u_new), int(n)
        if callback is not None:
            r, _ = evaluate(u_new, prob)
            callback(it0 + n, float(r @ r) / _n_used_host(prob))
        if on_iterate is not None:
            on_iterate(u_new, it0 + n)
        return u_new, n, bool(ok)
    u, _, _, it, conv = lm_host(
        u, prob, steps, xtol=xtol, ftol=ftol, callback=callback, it0=it0, on_iterate=on_iterate
    )
    return u, it, conv


def _run_optax(tx, u, prob, steps, callback, it0, on_iterate):
    """Any optax transformation on the loss (mean squared weighted residual);
    the gradient is 2 J^T r / n from the forward-mode Jacobian. Keeps the best
    iterate."""
    n = _n_used_host(prob)
    update = jax.jit(tx.update)
    u = jnp.asarray(u)
    opt_state = tx.init(u)
    best_u, best_loss = np.asarray(u), np.inf
    losses = []
    for i in range(steps):
        r, J = evaluate(u, prob)
        loss = float(r @ r) / n
        grad = 2.0 * (J.T @ r) / n
        ok = np.isfinite(loss) and np.all(np.isfinite(grad))
        if ok and loss < best_loss:
            best_u, best_loss = np.asarray(u), loss
        if not ok:
            grad = np.zeros_like(grad)
        losses.append(loss)
        updates, opt_state = update(jnp.asarray(grad), opt_state, u)
        u = u + updates
        if callback is not None:
            callback(it0 + i + 1, loss)
        if on_iterate is not None and (i % 50 == 49 or i == steps - 1):
            on_iterate(best_u, it0 + i + 1)
    r, _ = evaluate(u, prob)
    final = float(r @ r) / n
    if np.isfinite(final) and final < best_loss:
        best_u, best_loss = np.asarray(u), final
    tail = [v for v in losses[-max(2, steps // 10) :] if np.isfinite(v)]
    converged = bool(
        tail and np.isfinite(best_loss) and (max(tail) - min(tail)) <= 1e-6 * max(best_loss, 1e-300)
    )
    return best_u, steps, converged


# ---------------------------------------------------------------------------
# Checkpoints
# ---------------------------------------------------------------------------


def _fingerprint(fit, logs) -> str:
    import hashlib

    h = hashlib.sha256()
    h.update(",".join(fit).encode())
    for lg in logs:
        h.update(np.asarray(lg.t).tobytes())
        h.update(np.asarray(lg.z).tobytes())
        h.update(",".join(lg.channels).encode())
    return h.hexdigest()[:32]


def _save_checkpoint(path, prob, u, fit, logs, stage, iteration):
    import io

    from .._io import atomic_write_bytes

    car, _ = prob.unpack(u)
    params = np.array([float(getattr(car, n)) for n in fit])
    buf = io.BytesIO()
    np.savez(
        buf,
        params=params,
        u=np.asarray(u),
        stage=stage,
        iteration=iteration,
        fingerprint=np.array(_fingerprint(fit, logs)),
    )
    atomic_write_bytes(path, buf.getvalue())


def _load_checkpoint(path, fit, logs):
    from pathlib import Path

    if not Path(path).is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as f:
            d = {k: np.asarray(f[k]) for k in f.files}
    except Exception as e:  # noqa: BLE001
        raise QcarInputError(f"checkpoint {str(path)!r} is not readable: {e}") from e
    if str(d.get("fingerprint", "")) != _fingerprint(fit, logs):
        raise QcarInputError(
            f"checkpoint {str(path)!r} is from a different fit (other logs or --fit); "
            "remove it or drop --resume"
        )
    return {
        "params": d["params"],
        "u": d["u"],
        "stage": int(d["stage"]),
        "iteration": int(d["iteration"]),
    }


# ---------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------


def _make_result(
    u, prob, r, unc, converged, iterations, seconds, warnings, name, log_names=None, bias=None
) -> FitResult:
    log_names = log_names or [f"log{k}" for k in range(len(prob.logs))]
    car, per = prob.unpack(jnp.asarray(u))
    fit = prob.fit
    cov = np.asarray(unc["cov"])
    cov_cr = np.asarray(unc["cov_cramer_rao"])
    se = np.sqrt(np.maximum(np.diag(cov), 0))
    se_cr = np.sqrt(np.maximum(np.diag(cov_cr), 0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    rms: dict[str, list] = {}
    for lg, rk in zip(prob.logs, _split(prob, r), strict=True):
        w = np.asarray(lg.weight)
        d = (rk * np.asarray(lg.sigma))[w > 0] / w[w > 0, None]
        for i, c in enumerate(lg.channels):
            rms.setdefault(c, []).append(d[:, i])
    rms_res = {c: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for c, v in rms.items()}
    nuisance = {}
    for k, (lg, (dy0, off)) in enumerate(zip(prob.logs, per, strict=True)):
        key = log_names[k] or f"log{k}"
        ent = {}
        if prob.fit_initial_state:
            ent["initial_state"] = dict(
                zip(("xb1", "x2", "vb1", "v2"), np.asarray(dy0).tolist(), strict=True)
            )
        if prob.fit_offsets:
            ent["offsets"] = dict(zip(lg.channels, np.asarray(off).tolist(), strict=True))
        if ent:
            nuisance[key] = ent
    noise = {
        (log_names[k] or f"log{k}"): {"z": float(lg.sigma_z)}
        | dict(zip(lg.channels, np.asarray(lg.sigma).tolist(), strict=True))
        for k, lg in enumerate(prob.logs)
    }
    loss = float(r @ r) / _n_used_host(prob)
    return FitResult(
        car=car,
        params=car.to_dict(),
        fit=fit,
        stderr={n: float(v) for n, v in zip(fit, se, strict=True)},
        stderr_cramer_rao={n: float(v) for n, v in zip(fit, se_cr, strict=True)},
        correlation=np.where(np.isfinite(corr), corr, np.nan).tolist(),
        cov=cov,
        loss=loss,
        rms_residual=rms_res,
        converged=bool(converged),
        iterations=int(iterations),
        seconds=float(seconds),
        warnings=list(warnings),
        nuisance=nuisance,
        noise=noise,
        substeps=prob.substeps,
        optimizer=name,
        u=np.asarray(u),
        problem=prob,
        bias_correction=dict(bias or {}),
    )


def fitted_channels(result: FitResult, k: int = 0) -> np.ndarray:
    """Fitted model channels (N, C) of the fit's log ``k`` (with its fitted
    offsets and initial state), in the order of that log's ``channels``."""
    model, _ = _log_model_jit(result.problem, jnp.asarray(result.u), k)
    return np.asarray(model)


_log_model_jit = eqx.filter_jit(log_model)


__all__ = ["FIT_NAMES", "FitResult", "fit", "fitted_channels", "CHANNEL_UNITS"]
