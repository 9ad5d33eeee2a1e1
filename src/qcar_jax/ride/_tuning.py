"""Gradient-based suspension tuning on a random road, Pareto fronts, sensitivities.

Problem. Choose the tuned parameters p (default k2, c2; any of k1, k2, c2, mu1)
to minimise

    J(p) = w C(p)/C0 + (1 - w) R(p)/R0,

C = comfort (``rms_a2_wk`` with ``weighting="wk"``, else ``rms_a2``), R = road
holding (``rms_tire_load``), C0, R0 their values at the initial design (the
normalisation is held fixed), w = 1 for ``"comfort"``, 0 for
``"road-holding"``, W for ``"weighted:W"``; subject to

    rms_travel <= max_travel,  tension_fraction <= max_tension,
    liftoff_probability <= max_liftoff_probability  (road holding: the predicted
        airborne fraction of a unilateral tire, `_liftoff.airborne_fraction`),
    static_sag = m2 g / k2 <= max_static_sag  (when k2 is tuned),
    equilibrium_margin = mu1 / (k1^2 / (4 W)) <= 0.9  (when k1 and mu1 are both tuned:
        the box alone holds soft tires with a large mu1, which have no static
        equilibrium; every step is also projected onto it),  lo <= p <= hi.

Metrics are the frequency-domain ones (`road_metrics`), differentiable. The static
sag limit is on by default (`DEFAULT_MAX_STATIC_SAG` = 0.25 m, a body bounce
frequency sqrt(g / sag) / (2 pi) of at least 1.0 Hz, the soft end of passenger
cars; docs/tuning.md): without it a comfort objective softens k2 without end,
down to whatever bound stops it.

Method. Unknowns u: u = ln(p/p0) for k1, k2, c2 (positivity by
reparametrisation), u = (mu1 - mu1_0)/mu_s for mu1 (mu_s = k1^2/(4 W), the
equilibrium limit): the `ParameterTransform` of `qcar_jax.model._unknowns`, shared
with the fits, at the initial design. Constraints in the scaled form g(u) <= 0: ln(value/limit)
for the metrics and the static sag, (u - u_hi)/span and (u_lo - u)/span for the bounds.

1. Augmented Lagrangian (Powell-Hestenes-Rockafellar) for the metric
   constraints: ``outer`` multiplier updates lambda <- max(0, lambda + rho g),
   each after ``inner`` steps of any `optax.GradientTransformation` (default
   Adam, lr 0.05) on L = J + sum(max(0, lambda + rho g)^2 - lambda^2) / (2 rho),
   each step projected onto the bounds (a box in u): outer * inner + 1 steps, each
   one evaluation of (J, g) with its pullback (the gradient of L is one reverse pass).
2. Newton polish of the KKT system on the active set the AL found (lambda_i +
   rho g_i > 0 for metric constraints; a bound is active where the iterate sits on
   it and the projected gradient points outward), updated over a few primal-dual
   active-set rounds (a Newton path that crosses a constraint steps back to the first
   one crossed and activates it): F(u, lambda) = [grad J +
   sum_a lambda_a grad g_a; g_a (active); lambda_i (inactive)] = 0, to rounding,
   so active constraints hold exactly. F is exact (first derivatives); its Jacobian
   takes the Hessian of the Lagrangian by central differences of that exact gradient
   (at u +- h_j e_j), the other blocks exactly. Both phases run in one loop with one
   evaluation site of the metrics (`_tuning_solve`: XLA compiles each call site
   separately, and the metrics are most of the program). The polished point is kept
   only if it is feasible, has lambda >= 0, a small residual and an objective no worse
   than the AL point's (or its Lagrangian's, where that point is infeasible); otherwise
   the AL point is returned (``converged`` False).
3. Sensitivities of the optimum to the vehicle parameters theta (the ones not
   tuned) by the implicit function theorem on F(u*, lambda*; theta) = 0:
   d(u*, lambda*)/d theta = -(dF/d(u, lambda))^-1 dF/d theta (`sensitivities`).

The Pareto front (`pareto_front`) vmaps the whole solve over w: one compiled call.

Diagnostics (host side): `bound_warnings` names every tuned parameter whose optimum
sits on a bound; `pareto_collapse` finds runs of consecutive Pareto points that are
one design (the weight range and the constraints and bounds active there).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._errors import QcarInputError
from .._executables import filter_jit, name_static
from ..model._car import PARAM_NAMES, QuarterCar, validate
from ..model._roads import RoadSpectrum
from ..model._unknowns import LOG_PARAMS, TRANSFORMABLE, ParameterTransform
from ._defaults import DEFAULT_MAX_STATIC_SAG
from ._liftoff import airborne_fraction
from ._metrics import (
    Metrics,
    metrics_from_statistics,
    road_metrics,
    static_sag,
)
from ._spectral import METHODS, response_statistics
from ._tuning_solve import polish_accepted, solve

TUNABLE = TRANSFORMABLE  # k1, k2, c2 on log scale, mu1 shifted (model/_unknowns)
CONSTRAINT_NAMES = (
    "rms_travel",
    "tension_fraction",
    "liftoff_probability",
    "static_sag",
    "equilibrium_margin",
)
EQUILIBRIUM_MARGIN = 0.9
"""Where k1 and mu1 are both tuned, the constraint ``equilibrium_margin`` = mu1 / (k1^2 /
(4 W)) <= this (the default upper bound of mu1 at the start): the box alone holds soft
tires with a large mu1, which have no static equilibrium, so the metrics are undefined
there. The steps are also projected onto it (`_Problem.project`)."""
DEFAULT_BOUND_FACTOR = 5.0
UNITS = {"k1": "N/m", "k2": "N/m", "c2": "N s/m", "mu1": "N/m^2"}
COLLAPSE_RTOL = 1e-6
"""Consecutive Pareto designs closer than this (in the unknowns u: relative for
k1, k2, c2) are one design (`pareto_collapse`)."""


def parse_objective(objective) -> float:
    """``"comfort"`` -> 1, ``"road-holding"`` -> 0, ``"weighted:W"`` -> W in [0, 1]."""
    if isinstance(objective, (int, float)) and not isinstance(objective, bool):
        w = float(objective)
    elif objective == "comfort":
        return 1.0
    elif objective in ("road-holding", "road_holding"):
        return 0.0
    elif isinstance(objective, str) and objective.startswith("weighted:"):
        txt = objective.partition(":")[2]
        try:
            w = float(txt)
        except ValueError:
            raise QcarInputError(
                f"objective {objective!r}: weight {txt!r} is not a number"
            ) from None
    else:
        raise QcarInputError(
            f"unknown objective {objective!r}; use comfort, road-holding or weighted:W "
            "(W in [0, 1]: weight of comfort)"
        )
    if not (math.isfinite(w) and 0.0 <= w <= 1.0):
        raise QcarInputError(f"objective weight W = {w:g} must be in [0, 1]")
    return w


class TuningResult(eqx.Module):
    """Result of `tune` (fields batched along a leading axis for `pareto_front`).

    ``names``: tuned parameter names (static). ``values``: their optimal values
    (SI, in ``names`` order). ``car``: the tuned `QuarterCar`. ``metrics``: its
    frequency-domain `Metrics` (nonlinear, Wk included). ``objective``: J.
    ``constraint_names`` (static), ``constraint_values`` / ``constraint_limits``:
    the metric constraints; ``satisfied``: value <= limit (1e-9 relative slack).
    ``multipliers``: Lagrange multipliers of all scaled constraints (metric
    constraints, then upper bounds, then lower bounds). ``active``: which were
    active. ``kkt_residual``: max |F| after the polish. ``converged``: the
    polish succeeded. ``weight``: w. ``liftoff_probability``: the predicted probability
    that the tire is off the road at the optimum, the airborne fraction of a unilateral
    tire (`_liftoff.airborne_fraction`, with the nonlinear corrections unless the problem
    is linear), constrained or not.
    """

    names: tuple = eqx.field(static=True)
    constraint_names: tuple = eqx.field(static=True)
    values: jnp.ndarray
    car: QuarterCar
    metrics: Metrics
    objective: jnp.ndarray
    constraint_values: jnp.ndarray
    constraint_limits: jnp.ndarray
    satisfied: jnp.ndarray
    multipliers: jnp.ndarray
    active: jnp.ndarray
    kkt_residual: jnp.ndarray
    converged: jnp.ndarray
    weight: jnp.ndarray
    u: jnp.ndarray
    liftoff_probability: jnp.ndarray

    def params(self) -> dict[str, float]:
        """All seven parameters of the tuned car (unbatched)."""
        return self.car.to_dict()


class _Problem(eqx.Module):
    """Everything that defines the optimisation except the weight (a PyTree).

    ``transform``: unknowns u <-> tuned values (u = 0 at the start ``car0``);
    ``lo``, ``hi``: the bounds [SI], ``u_lo``, ``u_hi`` the same in unknowns (a box);
    ``limits``: of the metric constraints (and the static sag); ``scales``: the
    normalisation (C0, R0); ``sag_limit``: the static sag limit asked for [m] (NaN for
    none; a constraint only where k2 is tuned); ``given_bounds``: the names whose bounds
    were given (the others have the default bounds).
    """

    names: tuple = eqx.field(static=True)
    constraint_names: tuple = eqx.field(static=True)
    comfort: str = eqx.field(static=True)
    method: str = eqx.field(static=True)
    nonlinear: bool = eqx.field(static=True)
    nodes: int = eqx.field(static=True)
    skew_nodes: int = eqx.field(static=True)
    car0: QuarterCar
    spectrum: RoadSpectrum
    transform: ParameterTransform
    lo: jnp.ndarray
    hi: jnp.ndarray
    u_lo: jnp.ndarray
    u_hi: jnp.ndarray
    limits: jnp.ndarray
    scales: jnp.ndarray  # (C0, R0)
    sag_limit: jnp.ndarray
    given_bounds: tuple = eqx.field(static=True, default=())

    @property
    def need_skew(self) -> bool:
        return self.nonlinear and any(
            c in self.constraint_names for c in ("tension_fraction", "liftoff_probability")
        )

    @property
    def projected(self):
        """(nc,) bool: the metric constraints that `project` keeps every step on."""
        return jnp.asarray([c == "equilibrium_margin" for c in self.constraint_names], bool)

    def project(self, u):
        """``u`` projected onto the box and, with the ``equilibrium_margin`` constraint,
        mu1 onto at most `EQUILIBRIUM_MARGIN` of the k1 there's equilibrium limit (so that
        every iterate has a static equilibrium; the constraint's own row in g makes the
        polish see it)."""
        u = jnp.clip(u, self.u_lo, self.u_hi)
        if "equilibrium_margin" not in self.constraint_names:
            return u
        j = self.names.index("mu1")
        limit = EQUILIBRIUM_MARGIN * self.car_of(u).mu1_limit()
        return u.at[j].set(jnp.minimum(u[j], self.transform.unknown(j, limit)))

    def params_of(self, u):
        """The tuned values [SI] (in ``names`` order) at unknowns ``u``."""
        return jnp.stack([self.transform.value(j, u[j]) for j in range(len(self.names))])

    def car_of(self, u, theta=None):
        """The car at unknowns ``u``: ``theta`` (default the start) with the tuned values."""
        return self.transform.car(self.car0 if theta is None else theta, u)

    def metrics_of(self, u, theta=None, *, full=False):
        """The `Metrics` of the car at ``u``: those the problem needs, or (``full``) all
        six with the nonlinear corrections."""
        return self.metrics_of_car(self.car_of(u, theta), full=full)

    def metrics_of_car(self, car, *, full=False):
        return self.metrics_and_liftoff(car, full=full)[0]

    def metrics_and_liftoff(self, car, *, full=False):
        """(`Metrics`, lift-off probability) of ``car``: those the problem needs (the
        lift-off probability None unless constrained), or (``full``) all of them with the
        nonlinear corrections. The lift-off probability is the predicted airborne fraction
        of a unilateral tire (`_liftoff.airborne_fraction`)."""
        st, lift = self.statistics_and_liftoff(car, full=full)
        return metrics_from_statistics(st), lift

    def statistics_and_liftoff(self, car, *, full=False):
        """(`ResponseStatistics`, lift-off probability) behind `metrics_and_liftoff`."""
        nonlinear = self.nonlinear if full else self.need_skew
        st = response_statistics(
            car,
            self.spectrum,
            method=self.method,
            nonlinear=nonlinear,
            wk=full or self.comfort == "rms_a2_wk",
            nodes=self.nodes,
            skew_nodes=self.skew_nodes,
        )
        want = full or "liftoff_probability" in self.constraint_names
        return st, self.liftoff(car, st, nonlinear) if want else None

    def liftoff(self, car, st, nonlinear: bool):
        """The predicted airborne fraction of ``car`` with its statistics ``st``."""
        return airborne_fraction(car, self.spectrum, st, nonlinear=nonlinear, nodes=self.nodes)

    @property
    def full_statistics(self) -> bool:
        """Whether the statistics the problem evaluates are the full ones of the result
        (the nonlinear corrections as asked, Wk weighting): then the result reuses them."""
        return self.need_skew == self.nonlinear and self.comfort == "rms_a2_wk"

    def parts(self, u, w, theta=None):
        """(J, g) at u: objective and scaled constraints (metric, upper, lower)."""
        return self.parts_and_statistics(u, w, theta)[0]

    def parts_and_statistics(self, u, w, theta=None):
        """((J, g), (statistics, lift-off probability or None)) at u (`parts`, with what
        `statistics_and_liftoff` gave on the way)."""
        car = self.car_of(u, theta)
        st, lift = self.statistics_and_liftoff(car)
        m = metrics_from_statistics(st)
        J = w * m[self.comfort] / self.scales[0] + (1 - w) * m.rms_tire_load / self.scales[1]
        gm = [
            jnp.log(jnp.maximum(constraint_value(c, m, car, lift), 1e-300) / self.limits[i])
            for i, c in enumerate(self.constraint_names)
        ]
        span = self.u_hi - self.u_lo
        g = jnp.concatenate(
            [jnp.stack(gm) if gm else jnp.zeros(0), (u - self.u_hi) / span, (self.u_lo - u) / span]
        )
        return (J, g), (st, lift)


def constraint_value(name: str, metrics: Metrics, car: QuarterCar, liftoff=None):
    """The value of constraint ``name`` (in `CONSTRAINT_NAMES`): `static_sag` of
    ``car`` [m], ``liftoff`` (the predicted airborne fraction) for ``"liftoff_probability"``,
    else the metric of that name."""
    if name == "static_sag":
        return static_sag(car)
    if name == "equilibrium_margin":
        return car.mu1 / car.mu1_limit()
    return liftoff if name == "liftoff_probability" else metrics[name]


def _kkt(problem, z, w, active, theta=None):
    n = len(problem.names)
    u, lam = z[:n], z[n:]

    def lag(u):
        J, g = problem.parts(u, w, theta)
        return J + jnp.sum(jnp.where(active, lam, 0.0) * g)

    gl = jax.grad(lag)(u)
    _, g = problem.parts(u, w, theta)
    return jnp.concatenate([gl, jnp.where(active, g, lam)])


def _tuning_result(problem: _Problem, w, u, J, lam, active, res, ok, aux) -> TuningResult:
    """The `TuningResult` at unknowns ``u`` with objective ``J`` there (full nonlinear,
    Wk metrics of the car there): from ``aux``, the (statistics, lift-off probability)
    that the solve's evaluation at u gave, where they are the full ones
    (`_Problem.full_statistics`; the lift-off probability computed here unless
    constrained), else computed again."""
    nc = len(problem.constraint_names)
    car = problem.car_of(u)
    if problem.full_statistics:
        st, lift = aux
        met = metrics_from_statistics(st)
        lift = problem.liftoff(car, st, problem.nonlinear) if lift is None else lift
    else:
        met, lift = problem.metrics_and_liftoff(car, full=True)
    cv = (
        jnp.stack([constraint_value(c, met, car, lift) for c in problem.constraint_names])
        if nc
        else jnp.zeros(0)
    )
    return TuningResult(
        names=problem.names,
        constraint_names=problem.constraint_names,
        values=problem.params_of(u),
        car=car,
        metrics=met,
        objective=J,
        constraint_values=cv,
        constraint_limits=problem.limits,
        satisfied=cv <= problem.limits * (1 + 1e-9),
        multipliers=lam,
        active=active,
        kkt_residual=res,
        converged=ok,
        weight=jnp.asarray(w, dtype=float),
        u=u,
        liftoff_probability=lift,
    )


@filter_jit
def _solve(problem: _Problem, w, optimizer, inner: int, outer: int, rho, newton: int):
    """The whole solve at comfort weight ``w``: augmented Lagrangian, then the KKT
    polish on the active set it found, in one loop with one evaluation site of the
    metrics (`_tuning_solve.solve`); the polished point is kept only if accepted
    (`polish_accepted`), else the AL point. The result's full metrics reuse the
    statistics of the solve's evaluation there where they are the full ones; else they
    are the program's second site (`_tuning_result`)."""
    n = len(problem.names)
    (u_al, J_al, g_al, _, aux_al), _, lam0, (z, active, ev_n, aux_n) = solve(
        problem, w, optimizer, inner, outer, rho, newton
    )
    ok, res = polish_accepted(ev_n, z, active, J_al, g_al)
    u = jnp.where(ok, z[:n], u_al)
    J = jnp.where(ok, ev_n[0], J_al)
    # rejected: the AL point with the polish's multiplier estimate there
    lam = jnp.where(ok, jnp.where(active, z[n:], 0.0), jnp.where(active, lam0, 0.0))
    aux = jax.tree.map(lambda a, b: jnp.where(ok, a, b), aux_n, aux_al)
    return _tuning_result(problem, w, u, J, lam, active, res, ok, aux)


_DEFAULT_OPTIMIZER = None


def default_optimizer() -> optax.GradientTransformation:
    """Adam with learning rate 0.05 (on log-parameters); one shared instance, so
    repeated calls reuse the compiled solver."""
    global _DEFAULT_OPTIMIZER
    if _DEFAULT_OPTIMIZER is None:
        _DEFAULT_OPTIMIZER = name_static(optax.adam(0.05), "qcar_jax.ride.default_optimizer")
    return _DEFAULT_OPTIMIZER


def _tuned_names(tune: Sequence[str]) -> tuple[str, ...]:
    """The tuned parameter names, checked (`QcarInputError`): non-empty, each in
    `TUNABLE`, none repeated."""
    names = tuple(tune)
    if not names:
        raise QcarInputError("nothing to tune: give at least one of " + ", ".join(TUNABLE))
    bad = [n for n in names if n not in TUNABLE]
    if bad:
        raise QcarInputError(
            f"cannot tune {', '.join(map(repr, bad))}; tunable parameters: {', '.join(TUNABLE)}"
        )
    if len(set(names)) != len(names):
        raise QcarInputError(f"tuned parameters repeated in {','.join(names)}")
    return names


def _parameter_bounds(name: str, start: float, given, mu_scale: float) -> tuple[float, float]:
    """Checked bounds (lo, hi) [SI] of tuned parameter ``name`` starting at ``start``:
    ``given`` or the default ([p/5, 5 p] for k1, k2, c2; [-mu_s, 0.9 mu_s] for mu1 with
    ``mu_scale`` mu_s = k1^2/(4 W)); `QcarInputError` unless finite, lo < hi, lo > 0
    for the log-parameters, hi < mu_s for mu1, and the start inside."""
    log = name in LOG_PARAMS
    if given is None:
        f = DEFAULT_BOUND_FACTOR
        given = (start / f, start * f) if log else (-mu_scale, 0.9 * mu_scale)
    lo, hi = float(given[0]), float(given[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise QcarInputError(f"bounds for {name}: need finite lo < hi, got [{lo:g}, {hi:g}]")
    if log and lo <= 0:
        raise QcarInputError(f"bounds for {name}: lower bound {lo:g} must be positive")
    if name == "mu1" and hi >= mu_scale:
        raise QcarInputError(
            f"bounds for mu1: upper bound {hi:g} must be below k1^2/(4 (m1+m2) g) = "
            f"{mu_scale:.6g} (no static equilibrium beyond)"
        )
    if not (lo <= start <= hi):
        raise QcarInputError(
            f"the start {name} = {start:g} is outside its bounds [{lo:g}, {hi:g}]; move the "
            f"start (--{name}) or the bounds"
        )
    return lo, hi


def _metric_constraints(
    max_travel, max_tension, max_static_sag, names, max_liftoff=None
) -> tuple[tuple[str, ...], list[float]]:
    """(names, limits) of the constraints given (None: no constraint), checked:
    positive and finite limits, the probabilities' below 1. The static sag is a
    constraint only where k2 is among the tuned ``names`` (else it is fixed)."""
    cnames, limits = [], []
    given = (
        ("rms_travel", max_travel),
        ("tension_fraction", max_tension),
        ("liftoff_probability", max_liftoff),
        ("static_sag", max_static_sag),
    )
    for cname, lim in given:
        if lim is None:
            continue
        lim = float(lim)
        if not (math.isfinite(lim) and lim > 0):
            raise QcarInputError(f"limit on {cname} = {lim:g} must be positive and finite")
        if cname in ("tension_fraction", "liftoff_probability") and lim >= 1:
            raise QcarInputError(f"limit on {cname} = {lim:g} must be below 1")
        if cname == "static_sag" and "k2" not in names:
            continue  # fixed by the untuned k2: see `bound_warnings`
        cnames.append(cname)
        limits.append(lim)
    if "k1" in names and "mu1" in names:
        cnames.append("equilibrium_margin")
        limits.append(EQUILIBRIUM_MARGIN)
    return tuple(cnames), limits


def make_problem(
    car: QuarterCar,
    spectrum: RoadSpectrum,
    *,
    weighting: str = "wk",
    tune: Sequence[str] = ("k2", "c2"),
    max_travel: float | None = None,
    max_tension: float | None = None,
    max_liftoff_probability: float | None = None,
    max_static_sag: float | None = DEFAULT_MAX_STATIC_SAG,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    method: str = "band",
    nonlinear: bool = True,
    scales: tuple[float, float] | None = None,
    nodes: int = 256,
    skew_nodes: int = 96,
) -> _Problem:
    """Check the inputs (host side, `QcarInputError`) and build the problem."""
    validate(car)
    if weighting not in ("wk", "none"):
        raise QcarInputError(f"unknown weighting {weighting!r}; use wk or none")
    if method not in METHODS:
        raise QcarInputError(f"unknown method {method!r}; use {' or '.join(METHODS)}")
    names = _tuned_names(tune)
    bounds = dict(bounds or {})
    unknown = sorted(set(bounds) - set(names))
    if unknown:
        raise QcarInputError(
            f"bounds given for {', '.join(unknown)}, which is not tuned (--tune {','.join(names)})"
        )
    transform = ParameterTransform.at(car, names)
    mu_scale = float(transform.mu_scale)
    start = car.to_dict()
    box = [_parameter_bounds(n, start[n], bounds.get(n), mu_scale) for n in names]
    lo, hi = [pair[0] for pair in box], [pair[1] for pair in box]
    cnames, limits = _metric_constraints(
        max_travel, max_tension, max_static_sag, names, max_liftoff_probability
    )
    comfort = "rms_a2_wk" if weighting == "wk" else "rms_a2"
    if scales is None:
        wk = comfort == "rms_a2_wk"
        m0 = road_metrics(car, spectrum, method=method, nonlinear=False, wk=wk, nodes=nodes)
        scales = (float(m0[comfort]), float(m0.rms_tire_load))
    return _Problem(
        names=names,
        constraint_names=cnames,
        comfort=comfort,
        method=method,
        nonlinear=bool(nonlinear),
        nodes=int(nodes),
        skew_nodes=int(skew_nodes),
        car0=car,
        spectrum=spectrum,
        transform=transform,
        lo=jnp.asarray(lo, dtype=float),
        hi=jnp.asarray(hi, dtype=float),
        u_lo=transform.to_unknowns(lo),
        u_hi=transform.to_unknowns(hi),
        limits=jnp.asarray(limits, dtype=float),
        scales=jnp.asarray(scales, dtype=float),
        sag_limit=jnp.asarray(np.nan if max_static_sag is None else float(max_static_sag)),
        given_bounds=tuple(n for n in names if n in bounds),
    )


def tune(
    car: QuarterCar,
    spectrum: RoadSpectrum,
    *,
    objective="comfort",
    weighting: str = "wk",
    tune: Sequence[str] = ("k2", "c2"),
    max_travel: float | None = None,
    max_tension: float | None = None,
    max_liftoff_probability: float | None = None,
    max_static_sag: float | None = DEFAULT_MAX_STATIC_SAG,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    optimizer: optax.GradientTransformation | None = None,
    method: str = "band",
    nonlinear: bool = True,
    inner: int = 60,
    outer: int = 20,
    rho: float = 20.0,
    newton: int = 8,
    scales: tuple[float, float] | None = None,
    nodes: int = 256,
    skew_nodes: int = 96,
    throw: bool = True,
) -> TuningResult:
    """Tune ``car`` for ``spectrum`` (see the module docstring).

    Args:
        car: initial design (the start of the search; also fixes the
            normalisation C0, R0 unless ``scales`` is given).
        spectrum: road spectrum (`RoadSpectrum.iso8608`).
        objective: ``"comfort"``, ``"road-holding"``, ``"weighted:W"`` or a number W.
        weighting: ``"wk"`` (ISO 2631-1 Wk comfort) or ``"none"`` (raw rms_a2).
        tune: tuned parameter names among k1, k2, c2, mu1.
        max_travel: limit on rms_travel [m]; max_tension: limit on tension_fraction.
        max_liftoff_probability: limit on the probability that the tire loses contact,
            the predicted airborne fraction of a unilateral tire (road holding;
            `_liftoff.airborne_fraction`, docs/tuning.md).
        max_static_sag: limit on the static sag m2 g / k2 [m] where k2 is tuned
            (default `DEFAULT_MAX_STATIC_SAG` = 0.25 m, body bounce >= 1 Hz; None: off).
        bounds: {name: (lo, hi)} in SI units (default: [p/5, 5 p] for stiffness
            and damping, [-k1^2/(4W), 0.9 k1^2/(4W)] for mu1).
        optimizer: any `optax.GradientTransformation` (default Adam(0.05)).
        method: ``"band"`` (ISO band) or ``"white"`` (white road velocity, exact).
        nonlinear: second-order (mu1) corrections in the tension fraction.
        inner, outer, rho, newton: augmented-Lagrangian and polish settings.
        throw: raise `QcarInputError` naming any constraint that cannot be met.
    """
    problem = make_problem(
        car,
        spectrum,
        weighting=weighting,
        tune=tune,
        max_travel=max_travel,
        max_tension=max_tension,
        max_liftoff_probability=max_liftoff_probability,
        max_static_sag=max_static_sag,
        bounds=bounds,
        method=method,
        nonlinear=nonlinear,
        scales=scales,
        nodes=nodes,
        skew_nodes=skew_nodes,
    )
    w = jnp.asarray(parse_objective(objective), dtype=float)
    check_solver_settings(inner, outer, newton)
    res = _solve(
        problem,
        w,
        optimizer or default_optimizer(),
        int(inner),
        int(outer),
        float(rho),
        int(newton),
    )
    if throw:
        raise_if_infeasible(res, problem)
    return res


def check_solver_settings(inner, outer, newton) -> None:
    """`QcarInputError` unless ``inner`` >= 1 and ``outer``, ``newton`` >= 0 (integers)."""
    for name, v, least in (("inner", inner, 1), ("outer", outer, 0), ("newton", newton, 0)):
        if int(v) != v or int(v) < least:
            raise QcarInputError(f"{name} = {v!r} must be an integer >= {least}")


def raise_if_infeasible(res: TuningResult, problem: _Problem) -> None:
    """Raise `QcarInputError` naming each metric constraint the optimum violates."""
    sat = np.asarray(res.satisfied)
    if sat.size and not np.all(sat):
        vals = np.asarray(res.constraint_values)
        lims = np.asarray(res.constraint_limits)
        bd = ", ".join(
            f"{n} in [{bound_value(problem, i, 'lo'):.4g}, {bound_value(problem, i, 'hi'):.4g}]"
            for i, n in enumerate(problem.names)
        )
        what = "; ".join(
            f"{c} <= {lims[i]:.4g} (best reached {vals[i]:.4g})"
            for i, c in enumerate(res.constraint_names)
            if not sat[i]
        )
        if not np.all(np.isfinite(vals)):  # the models are undefined there, not infeasible
            raise QcarInputError(
                f"the tuning's metrics are not defined at the optimum reached ({what}), tuning "
                f"{','.join(problem.names)} within {bd} (e.g. the lift-off model on a nearly "
                "undamped suspension, c2 -> 0); narrow the bounds"
            )
        raise QcarInputError(
            f"infeasible constraint(s): {what}, tuning {','.join(problem.names)} within {bd}; "
            "relax the limit or widen the bounds"
        )


def bound_value(problem: _Problem, i: int, which: str) -> float:
    """Bound ``which`` ("lo" or "hi") of tuned parameter ``i`` of ``problem``, in the
    parameter's SI unit (as given, or the default)."""
    return float((problem.lo if which == "lo" else problem.hi)[i])


def pareto_front(
    car: QuarterCar,
    spectrum: RoadSpectrum,
    weights,
    *,
    weighting: str = "wk",
    tune: Sequence[str] = ("k2", "c2"),
    max_travel: float | None = None,
    max_tension: float | None = None,
    max_liftoff_probability: float | None = None,
    max_static_sag: float | None = DEFAULT_MAX_STATIC_SAG,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    optimizer: optax.GradientTransformation | None = None,
    method: str = "band",
    nonlinear: bool = True,
    inner: int = 60,
    outer: int = 20,
    rho: float = 20.0,
    newton: int = 8,
    scales: tuple[float, float] | None = None,
    nodes: int = 256,
    skew_nodes: int = 96,
) -> TuningResult:
    """Comfort/road-holding Pareto front: `tune` for each comfort weight in
    ``weights`` (in [0, 1]) in one vmapped, jitted call. Returns a batched
    `TuningResult` (check ``satisfied`` and ``converged`` per point; `pareto_collapse`
    finds the weight ranges over which the front is one design)."""
    problem = make_problem(
        car,
        spectrum,
        weighting=weighting,
        tune=tune,
        max_travel=max_travel,
        max_tension=max_tension,
        max_liftoff_probability=max_liftoff_probability,
        max_static_sag=max_static_sag,
        bounds=bounds,
        method=method,
        nonlinear=nonlinear,
        scales=scales,
        nodes=nodes,
        skew_nodes=skew_nodes,
    )
    w = np.asarray(weights, dtype=float)
    check_solver_settings(inner, outer, newton)
    if w.ndim != 1 or not np.all((w >= 0) & (w <= 1)):
        raise QcarInputError("Pareto weights must be a 1-D list of numbers in [0, 1]")
    return _pareto(
        problem,
        jnp.asarray(w),
        optimizer or default_optimizer(),
        int(inner),
        int(outer),
        float(rho),
        int(newton),
    )


@filter_jit
def _pareto(problem, w, optimizer, inner, outer, rho, newton):
    return jax.vmap(lambda wi: _solve(problem, wi, optimizer, inner, outer, rho, newton))(w)


def sensitivities(
    res: TuningResult, problem: _Problem, *, wrt: Sequence[str] | None = None
) -> dict[str, dict[str, float]]:
    """d(optimal tuned value)/d(vehicle parameter) by the implicit function theorem.

    Differentiates the KKT conditions on the active set at the optimum (the
    normalisation C0, R0, bounds and the start are held fixed). ``wrt``:
    vehicle parameters (default: every one of m1 m2 k1 k2 c2 mu1 g not tuned).
    Returns {tuned name: {vehicle parameter: derivative (SI units)}}.
    """
    wrt = [n for n in (wrt or PARAM_NAMES) if n not in problem.names]
    return _sens(res, problem, tuple(wrt))


@filter_jit
def _sens_jit(problem, u, lam, w, active, wrt):
    n = len(problem.names)
    z = jnp.concatenate([u, lam])
    theta0 = jnp.stack([getattr(problem.car0, k) for k in wrt])

    def F(z, th):
        car = problem.car0.replace(**{k: th[i] for i, k in enumerate(wrt)})
        return _kkt(problem, z, w, active, theta=car)

    Jz = jax.jacfwd(F, argnums=0)(z, theta0)
    Jt = jax.jacfwd(F, argnums=1)(z, theta0)
    dz = -jnp.linalg.solve(Jz, Jt)
    du = dz[:n]
    # chain rule to the physical parameters
    dp_du = jax.jacfwd(problem.params_of)(u)
    return dp_du @ du


def _sens(res, problem, wrt):
    if not wrt:
        return {n: {} for n in problem.names}
    dp = np.asarray(_sens_jit(problem, res.u, res.multipliers, res.weight, res.active, wrt))
    return {n: {k: float(dp[i, j]) for j, k in enumerate(wrt)} for i, n in enumerate(problem.names)}


# ---------------------------------------------------------------------------
# diagnostics (host side)
# ---------------------------------------------------------------------------


def active_names(active, problem: _Problem) -> list[str]:
    """Names of the active constraints in an ``active`` mask (`TuningResult.active`,
    unbatched): the constraint names, then ``"k2 upper bound"``, ``"c2 lower bound"``..."""
    act = np.asarray(active, dtype=bool)
    labels = (
        list(problem.constraint_names)
        + [f"{n} upper bound" for n in problem.names]
        + [f"{n} lower bound" for n in problem.names]
    )
    return [lab for lab, a in zip(labels, act, strict=True) if a]


def _on_bound(res: TuningResult, problem: _Problem, i: int, which: str) -> bool:
    """Tuned parameter ``i`` of the (unbatched) ``res`` sits on its bound ``which``:
    flagged active, or within 1e-9 of the box's span of it in the unknowns."""
    nc, n = len(problem.constraint_names), len(problem.names)
    k = nc + i if which == "hi" else nc + n + i
    u, u_b = float(res.u[i]), float((problem.u_hi if which == "hi" else problem.u_lo)[i])
    span = float(problem.u_hi[i] - problem.u_lo[i])
    return bool(np.asarray(res.active)[k]) or abs(u - u_b) <= 1e-9 * span


def _bound_meaning(name: str, which: str, default: bool) -> str:
    """What sitting on bound ``which`` of ``name`` means, for `bound_warnings`."""
    side = "lower" if which == "lo" else "upper"
    if name == "mu1" and which == "hi" and default:
        return (
            "the default upper bound 0.9 k1^2/(4 (m1+m2) g), near the end of the static "
            "equilibrium (the tire would collapse beyond k1^2/(4 (m1+m2) g))"
        )
    if not default:
        return f"the {side} bound given"
    op = "/" if which == "lo" else "*"
    return (
        f"the default {side} bound (the start {op} {DEFAULT_BOUND_FACTOR:g}: a search box, "
        "not a design limit)"
    )


def bound_warnings(res: TuningResult, problem: _Problem) -> list[str]:
    """One warning (text) for each tuned parameter whose optimum (unbatched ``res``)
    sits on a bound: the parameter, the bound and its meaning (the objective would
    improve beyond it, so the bound, not the road, sets the value), and, where k2 is
    not tuned, a static sag m2 g / k2 above the limit asked for."""
    out = []
    for i, n in enumerate(problem.names):
        for which in ("lo", "hi"):
            if not _on_bound(res, problem, i, which):
                continue
            b = bound_value(problem, i, which)
            meaning = _bound_meaning(n, which, n not in problem.given_bounds)
            out.append(
                f"the optimum {n} = {float(res.values[i]):.6g} {UNITS[n]} sits on "
                f"{meaning}, {b:.6g} {UNITS[n]}: the objective would still improve beyond "
                f"it, so the bound sets {n}, not the road; widen the bound (--bounds "
                f"{n}=LO:HI) or limit the design by a constraint instead"
            )
    sag_lim = float(problem.sag_limit)
    sag = float(static_sag(res.car))
    if "k2" not in problem.names and math.isfinite(sag_lim) and sag > sag_lim * (1 + 1e-9):
        out.append(
            f"the static sag m2 g / k2 = {sag:.4g} m exceeds its limit {sag_lim:g} m, and k2 "
            "is not tuned: the car sits deep on its spring (stiffen k2 or tune it)"
        )
    return out


def pareto_collapse(front: TuningResult, problem: _Problem, rtol=COLLAPSE_RTOL) -> list[dict]:
    """Runs of consecutive Pareto points (a batched `pareto_front` result, weights
    ascending) that are one design: unknowns u within ``rtol`` (relative in k1, k2, c2).
    Each run: {``first``, ``last`` (point indices), ``weights`` [w_first, w_last],
    ``params`` {tuned name: value}, ``active`` (`active_names` at the first point),
    ``vertex``: as many constraints and bounds active as parameters tuned, so the
    design is pinned to that corner and the weight cannot move it}. Empty if all
    points differ."""
    u = np.asarray(front.u)
    same = np.all(np.abs(np.diff(u, axis=0)) <= rtol, axis=1) if len(u) > 1 else []
    runs, i = [], 0
    while i < len(same):
        if not same[i]:
            i += 1
            continue
        j = i
        while j < len(same) and same[j]:
            j += 1
        act = active_names(np.asarray(front.active)[i], problem)
        runs.append(
            {
                "first": i,
                "last": j,
                "weights": [float(front.weight[i]), float(front.weight[j])],
                "params": {n: float(front.values[i, k]) for k, n in enumerate(problem.names)},
                "active": act,
                "vertex": len(act) >= len(problem.names),
            }
        )
        i = j
    return runs
