"""The fit's least-squares problem: `Problem`, its residuals and their Jacobian.

For each log and measured channel c, residuals r = (model + offset_c -
measured) / sigma_c (zero on padding and beyond the continuation cutoff);
``loss`` = mean of r^2 over the residuals used (about 1 at the optimum when the
noise model holds). The unknowns u: first the fitted parameters in the shared
unconstrained form of `qcar_jax.model._unknowns.ParameterTransform` (k1, k2, c2
as log(p / p_start); mu1 as (mu1 - mu1_start) / mu1_limit(start)), then per log
the optional initial-state offset (4 values, units `STATE_SCALE`) and channel
offsets (units 1 % of each channel's standard deviation).

Jacobians are forward mode (``jax.jacfwd`` through the integrator: cheapest for
a handful of parameters, and safe where a trial trajectory escapes the tire's
potential well).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._arrays import to_device
from .._errors import QcarInputError
from .._executables import filter_jit
from ..model._car import PARAM_NAMES, QuarterCar, validate
from ..model._roads import Road
from ..model._unknowns import ParameterTransform
from ._grid_model import INTEGRATORS, ground_velocity, simulate_on_grid
from ._logs import Log, model_channels

FIT_NAMES = ("k1", "k2", "c2", "mu1")
"""Parameters `fit` can identify (masses and g are known)."""

STATE_SCALE = (1e-3, 1e-3, 1e-2, 1e-2)
"""Units [m, m, m/s, m/s] of the initial-state offset's unknowns."""


class Problem(eqx.Module):
    """Everything the residual function needs (a PyTree; vmappable over vehicles).

    ``car``: known values (masses, g, and the parameters not fitted);
    ``transform``: the fitted parameters' unknowns (u = 0 at the start);
    ``logs``, ``roads`` (None: spline of the log's z);
    ``n_valid``, ``cutoff`` per log (real samples; samples used, for
    continuation on log length); ``y0_ref`` per log (start of the
    initial-state offset, [m, m, m/s, m/s]); ``off_ref``, ``off_scale`` per log
    (channel offsets' start and unit); ``ground``: how the sampled z is read
    between samples (`qcar_jax.identify._grid_model.GROUNDS`; "local6" only for
    the reference model of `qcar_jax.identify._uncertainty.model_error`).
    """

    car: QuarterCar
    transform: ParameterTransform
    logs: tuple
    roads: tuple
    n_valid: tuple
    cutoff: tuple
    y0_ref: tuple
    off_ref: tuple
    off_scale: tuple
    fit_initial_state: bool = eqx.field(static=True, default=False)
    fit_offsets: bool = eqx.field(static=True, default=False)
    substeps: int = eqx.field(static=True, default=1)
    integrator: str = eqx.field(static=True, default="rk4")
    ground: str = eqx.field(static=True, default="spline")

    @property
    def fit(self) -> tuple[str, ...]:
        """The fitted parameter names, in the order of u."""
        return self.transform.names

    @property
    def ref(self):
        """The fitted parameters' start values (u = 0) [SI]."""
        return self.transform.ref

    @property
    def mu_scale(self):
        """Unit of mu1's unknown, mu1_limit of the start [N/m^2]."""
        return self.transform.mu_scale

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
        car = self.transform.car(self.car, u)
        i = self.n_params
        per = []
        for lg, y0r, offr, offs in zip(
            self.logs, self.y0_ref, self.off_ref, self.off_scale, strict=True
        ):
            dy0 = y0r
            if self.fit_initial_state:
                dy0 = y0r + u[i : i + 4] * jnp.asarray(STATE_SCALE)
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
        return self.transform.to_unknowns(car)


def replace(prob: Problem, **kw) -> Problem:
    """A copy of ``prob`` with some fields replaced (e.g. ``cutoff``)."""
    return dataclasses.replace(prob, **kw)


# ---------------------------------------------------------------------------
# Residuals
# ---------------------------------------------------------------------------


def simulate_log(prob: Problem, car, dy0, k: int, *, z=None):
    """States (N, 4) and z at the samples for log ``k`` of ``prob`` (z: override
    the measured ground height, for derivatives with respect to it)."""
    lg = prob.logs[k]
    z = lg.z if z is None else z
    return simulate_on_grid(
        car,
        dy0,
        lg.t,
        z,
        prob.n_valid[k],
        prob.roads[k],
        prob.substeps,
        prob.integrator,
        prob.ground,
    )


def log_model(prob: Problem, u, k: int, *, z=None):
    """Model channels (N, C) of log ``k`` (with offsets) and the validity flag."""
    car, per = prob.unpack(u)
    dy0, off = per[k]
    ys, zs = simulate_log(prob, car, dy0, k, z=z)
    lg = prob.logs[k]
    zdot = None  # the ground velocity, for v1 = xb1' - z' only
    if "v1" in lg.channels:
        zk = lg.z if z is None else z
        zdot = ground_velocity(lg.t, zk, prob.n_valid[k], prob.roads[k], prob.ground)
    ch = model_channels(car, ys[:, 0], ys[:, 1], ys[:, 2], ys[:, 3], zs, lg.channels, zdot=zdot)
    return ch + off, car.equilibrium_exists()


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


def residuals_and_jacobian(u, prob: Problem):
    """(residuals, forward-mode Jacobian dr/du) at ``u`` (traceable)."""
    J, r = jax.jacfwd(lambda v: (residuals(v, prob),) * 2, has_aux=True)(u)
    return r, J


# compiled programs of the fit (`qcar_jax._executables.filter_jit`: eqx.filter_jit, kept
# whole on disk when the CLI enables it, so a warm `qcar fit` does not trace them)
residuals_and_jacobian_jit = filter_jit(residuals_and_jacobian)
residuals_jit = filter_jit(residuals)
log_model_jit = filter_jit(log_model)


_EVALUATED: list = []
"""The last few (problem, u, (r, J)) that `evaluate` computed, newest last."""
_EVALUATED_KEPT = 3


def evaluate(u, prob: Problem):
    """Weighted residuals and their Jacobian at ``u`` as host arrays (one
    compiled function per problem structure, shared by every stage of a fit:
    new values, cutoffs and start points never recompile). The last few results are
    kept: a fit asks again for the points it has just evaluated (its start's escape
    check and the first step; the optimum after the last accepted step), 70 ms each on
    a 20 s log at 1 kHz. The arrays are read-only (they are shared)."""
    key = np.asarray(u, dtype=float).tobytes()
    for p, k, out in _EVALUATED:
        if p is prob and k == key:
            return out
    r, J = residuals_and_jacobian_jit(to_device(u, float), prob)
    out = (np.asarray(r), np.asarray(J))
    for a in out:
        a.setflags(write=False)
    _EVALUATED.append((prob, key, out))
    del _EVALUATED[:-_EVALUATED_KEPT]
    return out


def n_used(prob: Problem) -> int:
    """Number of residuals used (weight > 0 and before the cutoff), at least 1."""
    n = 0
    for k, lg in enumerate(prob.logs):
        w = np.asarray(lg.weight) * (np.arange(lg.n_samples) < int(prob.cutoff[k]))
        n += int(np.sum(w > 0)) * len(lg.channels)
    return max(n, 1)


def split_residuals(prob: Problem, r):
    """Per-log (N, C) blocks of a flat residual vector."""
    out, i = [], 0
    for lg in prob.logs:
        m = lg.n_samples * len(lg.channels)
        out.append(r[i : i + m].reshape(lg.n_samples, len(lg.channels)))
        i += m
    return out


def first_bad_time(prob: Problem, r) -> float | None:
    """Time [s] of the first non-finite model sample (escape, or no equilibrium)."""
    for lg, rk in zip(prob.logs, split_residuals(prob, r), strict=True):
        fin = np.all(np.isfinite(rk), axis=1)
        if not fin.all():
            return float(np.asarray(lg.t)[np.argmin(fin)])
    return None


# ---------------------------------------------------------------------------
# Building the problem
# ---------------------------------------------------------------------------


def parse_fit_names(fit) -> tuple[str, ...]:
    """The fitted parameter names of ``fit`` (a sequence or "k1,mu1"), checked:
    known (`FIT_NAMES`), none twice, at least one (QcarInputError otherwise)."""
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


def start_car(car: QuarterCar, init) -> QuarterCar:
    """The validated start: ``car`` with ``init`` ({name: value} or a QuarterCar,
    None: ``car`` itself) applied."""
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


def auto_substeps(car: QuarterCar, logs: Sequence[Log], *, target: float = 0.05) -> int:
    """RK4 steps per sample interval so that omega_max * dt <= ``target``, with
    omega_max 1.3 x the start's linear wheel-hop frequency about x = 0 (an upper
    bound for the fit's excursions). RK4's error then is far below the noise."""
    # the larger root of det(K - w^2 M) = 0 about x = 0 (`linear_frequencies("origin")`),
    # in NumPy on the host: the car's numbers are concrete here
    m1, m2, k1, k2 = (float(getattr(car, n)) for n in ("m1", "m2", "k1", "k2"))
    K_over_M = np.array([[(k1 + k2) / m1, -k2 / m1], [-k2 / m2, k2 / m2]])
    wmax = 1.3 * float(np.sqrt(np.max(np.linalg.eigvals(K_over_M).real)))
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
    fit = parse_fit_names(fit)
    logs = list(logs)
    roads = _as_list(roads, len(logs), "roads")
    if integrator not in INTEGRATORS:
        raise QcarInputError(f"integrator {integrator!r}: use 'rk4' or 'diffrax'")
    sub = auto_substeps(car, logs) if substeps is None else int(substeps)
    if sub < 1:
        raise QcarInputError(f"substeps = {substeps} must be >= 1")
    return Problem(
        car=car,
        transform=ParameterTransform.at(car, fit),
        # names are static: stripped so that logs of one shape share compiled code
        logs=tuple(dataclasses.replace(lg, name="", vehicle=None) for lg in logs),
        roads=tuple(roads),
        n_valid=tuple(to_device(int(np.sum(np.asarray(lg.weight) > 0))) for lg in logs),
        cutoff=tuple(to_device(lg.n_samples) for lg in logs),
        y0_ref=tuple(to_device(np.zeros(4)) for _ in logs),
        off_ref=tuple(to_device(np.zeros(len(lg.channels))) for lg in logs),
        off_scale=tuple(
            to_device(np.maximum(np.std(np.asarray(lg.y), axis=0), 1e-300) * 1e-2) for lg in logs
        ),
        fit_initial_state=bool(fit_initial_state),
        fit_offsets=bool(fit_offsets),
        substeps=sub,
        integrator=integrator,
    )
