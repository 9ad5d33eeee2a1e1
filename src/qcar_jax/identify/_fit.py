"""Identify k1, k2, c2, mu1 from measured logs: `fit`, the orchestration (see docs/fitting.md).

The pieces: the model on the log's sample grid (`qcar_jax.identify._grid_model`:
the exact equations of motion driven by the spline of the measured z or a known
`Road`, RK4 on the sample grid, or Diffrax); the least-squares problem, its
residuals and forward-mode Jacobian (`qcar_jax.identify._problem`; parameters in
the unconstrained form of `qcar_jax.model._unknowns`); the optimizers
(`qcar_jax.identify._optimizers`: the built-in Levenberg-Marquardt of
`qcar_jax.identify._lm`, optimistix least-squares solvers, optax
transformations); standard errors and the errors-in-variables bias correction
(`qcar_jax.identify._uncertainty`); checkpoints (`qcar_jax.identify._checkpoint`);
the result (`qcar_jax.identify._result`). `fit` checks its input, finds a start
whose simulation stays in the tire's potential well, runs the optimizer
(optionally with continuation on log length), and assembles the result.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from .._arrays import to_device
from .._checks import warn_if_float32
from .._errors import QcarInputError
from .._executables import filter_jit
from ..model._car import QuarterCar
from ..model._equations import LIFT_OFF_HINT, is_unilateral
from ._checkpoint import load_checkpoint, save_checkpoint
from ._eiv import (
    eiv_solve,
    eiv_uncertainty,
    inverse_information,
    joint_information,
    profile_logs,
    stage_uncertainty,
)
from ._logs import Log, check_same_vehicle
from ._optimizers import default_adam, is_optax, optimizer_name, run_least_squares, run_optax
from ._problem import (
    FIT_NAMES,
    Problem,
    build_problem,
    evaluate,
    first_bad_time,
    n_used,
    parse_fit_names,
    replace,
    simulate_log,
    start_car,
)
from ._result import FitResult, make_result
from ._uncertainty import apply_bias_correction, fit_uncertainty, identifiability_warnings

CONTINUATION = (1 / 8, 1 / 4, 1 / 2)
"""Fractions of each log fitted in turn before the whole (``continuation``)."""


@dataclasses.dataclass(frozen=True)
class _Solver:
    """How to run the optimizer on a problem (with continuation and checkpoints)."""

    optimizer: object
    steps: int
    correct: bool
    xtol: float
    ftol: float
    callback: Callable[[int, float], None] | None
    checkpoint: str | None
    fit: tuple
    logs: list
    memo: dict | None = dataclasses.field(default=None, compare=False)
    """Shared by fits of one problem with several estimators (`fit_estimators`): the
    optimizer runs and stage uncertainties computed once (None: not shared)."""

    @property
    def is_optax(self) -> bool:
        return is_optax(self.optimizer)

    def shared(self, uncertainty):
        """``uncertainty`` (a stage uncertainty function), memoised in `memo`."""
        if self.memo is None:
            return uncertainty

        def once(u, prob, *, z_noise=True, rj=None):
            key = ("unc", uncertainty, id(prob), np.asarray(u).tobytes(), z_noise)
            if key not in self.memo:  # prob kept in the value: its id is not reused
                self.memo[key] = (prob, uncertainty(u, prob, z_noise=z_noise, rj=rj))
            return dict(self.memo[key][1])

        return once

    def saver(self, prob: Problem, stage: int):
        if self.checkpoint is None:
            return None
        return lambda v, it: save_checkpoint(
            self.checkpoint, prob, v, self.fit, self.logs, stage, it
        )

    def run(self, prob: Problem, u_start, it0: int, stage0: int):
        """Optimize from ``u_start``: the continuation stages from ``stage0`` (none
        when ``stage0 == len(CONTINUATION)``), then the whole logs. Returns
        (u, iterations, converged)."""
        if self.memo is None:
            return self.run_once(prob, u_start, it0, stage0)
        key = ("run", id(prob), np.asarray(u_start).tobytes(), it0, stage0)
        if key not in self.memo:  # prob kept in the value: its id is not reused
            self.memo[key] = (prob, self.run_once(prob, u_start, it0, stage0))
        return self.memo[key][1]

    def run_once(self, prob: Problem, u_start, it0: int, stage0: int):
        """`run` without the memo."""
        final = len(CONTINUATION)
        if self.is_optax:
            tx = default_adam(self.steps) if self.optimizer == "adam" else self.optimizer
            return run_optax(
                tx, u_start, prob, self.steps, self.callback, it0, self.saver(prob, final)
            )
        u_c, it_c = u_start, 0
        for stage, frac in enumerate(CONTINUATION):
            if stage < stage0:
                continue
            cut = tuple(to_device(max(int(lg.n_samples * frac), 8)) for lg in self.logs)
            u_c, it, _ = run_least_squares(
                self.optimizer,
                u_c,
                replace(prob, cutoff=cut),
                self.steps,
                1e-6,
                1e-8,
                self.callback,
                it0 + it_c,
                self.saver(prob, stage),
            )
            it_c += it
        u_c, it, conv = run_least_squares(
            self.optimizer,
            u_c,
            prob,
            self.steps,
            self.xtol,
            self.ftol,
            self.callback,
            it0 + it_c,
            self.saver(prob, final),
        )
        return u_c, it_c + it, conv


def _fmt_params(car, names):
    return ", ".join(f"{n} = {float(getattr(car, n)):.6g}" for n in names)


def _safe_start(prob: Problem, u0, start: QuarterCar, warnings: list):
    """``u0``, or, if its simulation escapes the tire's well, a start with a
    smaller mu1 that does not (with a warning); QcarInputError if none does."""
    bad_t = first_bad_time(prob, evaluate(u0, prob)[0])
    if bad_t is None:
        return u0
    fit, tried = prob.fit, []
    if "mu1" in fit:
        j = fit.index("mu1")
        mu_start = float(prob.ref[j])
        for factor in (0.5, 0.25, 0.0):
            u_try = u0.at[j].set(mu_start * (factor - 1.0) / float(prob.mu_scale))
            tried.append(f"{mu_start * factor:.4g}")
            if first_bad_time(prob, evaluate(u_try, prob)[0]) is None:
                warnings.append(
                    f"the start's simulation escaped the tire's potential well at t = "
                    f"{bad_t:.6g} s; retried from the safer start mu1 = "
                    f"{mu_start * factor:.6g} N/m^2"
                )
                return u_try
    raise QcarInputError(
        f"the simulation from the start ({_fmt_params(start, fit)}) escapes the tire's "
        f"potential well (or has no static equilibrium) at t = {bad_t:.6g} s"
        + (f", also from mu1 = {', '.join(tried)}" if tried else "")
        + "; give a start closer to the truth with --init"
    )


def _check_steps(steps, optimizer) -> int:
    if steps is None:
        steps = 2000 if is_optax(optimizer) else 100
    steps = int(steps)
    if steps < 1:
        raise QcarInputError(f"steps = {steps} must be >= 1")
    return steps


def _resume(checkpoint, resume: bool, fit, logs, start: QuarterCar):
    """(checkpoint contents or None, the start with its parameters applied)."""
    if not resume:
        return None, start
    if checkpoint is None:
        raise QcarInputError("resume needs a checkpoint file")
    ckpt = load_checkpoint(checkpoint, fit, logs)
    if ckpt is not None:
        start = start.replace(**{n: float(v) for n, v in zip(fit, ckpt["params"], strict=True)})
    return ckpt, start


def _start_unknowns(prob: Problem, ckpt, logs, start, warnings):
    n_res = sum(lg.n_samples * len(lg.channels) for lg in logs)
    if n_res <= prob.n_unknowns:
        raise QcarInputError(
            f"too few samples: {n_res} measured values for {prob.n_unknowns} unknowns"
        )
    u0 = np.zeros(prob.n_unknowns)
    if ckpt is not None and ckpt["u"].shape == u0.shape:
        u0[prob.n_params :] = np.asarray(ckpt["u"][prob.n_params :])
    u0 = to_device(u0)
    # a start that escapes the well: retry from a safer (less nonlinear) start
    return _safe_start(prob, u0, start, warnings)


def _optimize(
    solver: _Solver, prob, u0, ckpt, continuation, z_noise, warnings, uncertainty=fit_uncertainty
):
    """Run the optimizer (continuation as asked; with ``"auto"``, repeated with
    continuation after a poor direct fit, keeping the better). Returns
    (u, r, J, unc, converged, iterations)."""
    if ckpt is not None:  # resume at the checkpoint's stage
        stage0, it0 = int(ckpt["stage"]), int(ckpt["iteration"])
    else:
        stage0, it0 = (0 if continuation is True else len(CONTINUATION)), 0
    u, total_it, converged = solver.run(prob, np.asarray(u0), it0, stage0)
    r, J = evaluate(u, prob)
    unc = uncertainty(u, prob, z_noise=z_noise, rj=(r, J))
    nu = n_used(prob)
    loss = float(r @ r) / nu
    misfit = not np.isfinite(loss) or loss > 2.0 * unc["expected_loss"] + 1.0
    if continuation == "auto" and not solver.is_optax and (misfit or not converged):
        # a poor start on a long log: fit growing prefixes, keep the better fit
        u2, total_it, conv2 = solver.run(prob, np.asarray(u0), total_it, 0)
        r2, J2 = evaluate(u2, prob)
        loss2 = float(r2 @ r2) / nu
        if np.isfinite(loss2) and not loss2 >= loss:
            u, r, J, converged = u2, r2, J2, conv2
            unc = uncertainty(u, prob, z_noise=z_noise, rj=(r, J))
            warnings.append(
                "the direct fit from the start did not converge to a good fit; "
                "the fit was repeated with continuation on log length"
            )
    return u, r, J, unc, converged, total_it


INITIAL_STATE_CHOICES = (True, False, "auto")


def _check_initial_state(v):
    """``fit_initial_state`` as True, False or "auto" (also "yes"/"no")."""
    v = {"yes": True, "no": False}.get(v, v) if isinstance(v, str) else v
    if v not in INITIAL_STATE_CHOICES:
        raise QcarInputError(f"fit_initial_state = {v!r}: use True, False or 'auto'")
    return v


def with_initial_state(prob: Problem, u):
    """The problem with each log's initial state fitted too, and ``u`` extended
    with zero initial-state offsets (the same model point)."""
    if prob.fit_initial_state:
        return prob, np.asarray(u)
    big = replace(prob, fit_initial_state=True)
    parts, i = [np.asarray(u)[: prob.n_params]], prob.n_params
    for lg in prob.logs:
        parts.append(np.zeros(4))
        c = len(lg.channels) * prob.fit_offsets
        parts.append(np.asarray(u)[i : i + c])
        i += c
    return big, np.concatenate(parts)


INITIAL_STATE_SHIFT = 0.5
"""``fit_initial_state="auto"`` fits the initial states when freeing them moves
some parameter by more than this many standard errors."""


def initial_state_shift(prob: Problem, u, cov_u):
    """How far freeing the initial states would move the fitted parameters, at the
    fit ``u`` of ``prob`` (initial states not fitted, covariance ``cov_u`` of u).

    With r, J the residuals and Jacobian of the problem that also fits the
    initial states, at the same point (zero offsets), the Gauss-Newton step
    -(J^T J)^-1 J^T r is the first-order move; returned: the largest
    |move of a parameter| / its standard error (0 if not finite), the problem
    with initial states and u there. (A significance test would also flag the
    start's small offset due to the noise of z(t0), which moves nothing.)"""
    big, ub = with_initial_state(prob, u)
    r, J = evaluate(ub, big)
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
        return 0.0, big, ub
    d = np.sqrt(np.maximum(np.sum(J**2, axis=0), 1e-300))  # unit columns
    step = -np.linalg.lstsq(J / d, r, rcond=None)[0] / d
    P = prob.n_params
    se = np.sqrt(np.maximum(np.diag(cov_u)[:P], 1e-300))
    return float(np.max(np.abs(step[:P]) / se)), big, ub


def _auto_initial_state(solver, prob, fitted, z_noise, warnings, uncertainty=fit_uncertainty):
    """``fitted`` = (u, r, J, unc, converged, iterations) of ``prob`` (initial
    state not fitted); if it converged and freeing the initial states would move a parameter by
    more than `INITIAL_STATE_SHIFT` standard errors (`initial_state_shift`), the
    fit again from there with them fitted, and a warning. Returns (problem, fitted)."""
    u, *_, unc, converged, its = fitted
    if not converged:  # the move from an unconverged point means nothing
        return prob, fitted
    shift, big, ub = initial_state_shift(prob, u, unc["cov_u"])
    if not shift > INITIAL_STATE_SHIFT:
        return prob, fitted
    u2, it2, conv2 = solver.run(big, ub, its, len(CONTINUATION))
    r2, J2 = evaluate(u2, big)
    unc2 = uncertainty(u2, big, z_noise=z_noise, rj=(r2, J2))
    warnings.append(
        "the log does not start at rest in static equilibrium (fitting its initial state "
        f"moves the parameters by up to {shift:.3g} standard errors): its initial state was "
        "fitted as well (fit_initial_state='auto'; True always fits it, False never)"
    )
    return big, (u2, r2, J2, unc2, conv2, its + it2)


def _final_warnings(r, loss, unc, converged, steps, warnings) -> None:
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


ESTIMATORS = ("eiv", "plain")
"""``"eiv"``: errors in variables, the profile estimated jointly (`qcar_jax.identify._eiv`);
``"plain"``: least squares driven by the measured z, bias-corrected to first order."""


def _check_estimator(estimator) -> str:
    if estimator not in ESTIMATORS:
        raise QcarInputError(f"estimator {estimator!r}: use 'eiv' or 'plain'")
    return estimator


@filter_jit
def _tire_elongation(prob: Problem, u, k: int):
    """x1 = xb1 - z (N,) [m] of the model of log ``k`` at ``u``."""
    car, per = prob.unpack(u)
    ys, zs = simulate_log(prob, car, per[k][0], k)
    return ys[:, 0] - zs


def tension_warning(prob: Problem, u) -> str | None:
    """A warning when the fitted bilateral model's tire is in tension (x1 > 0) on some
    sample of a log: the data show contact loss (`LIFT_OFF_HINT`); None otherwise (and
    always for the unilateral model)."""
    if is_unilateral(prob.car):
        return None
    worst, t_at = 0.0, None
    for k, lg in enumerate(prob.logs):
        x1 = np.asarray(_tire_elongation(prob, to_device(u, float), k))
        x1 = x1[np.asarray(lg.weight) > 0]
        if x1.size and np.nanmax(x1) > worst:
            worst, t_at = float(np.nanmax(x1)), float(np.asarray(lg.t)[int(np.nanargmax(x1))])
    if t_at is None:
        return None
    return (
        f"the fitted model's tire is in tension (x1 up to {worst:.3g} m, first peak at "
        f"t = {t_at:.6g} s): the data show contact loss; {LIFT_OFF_HINT}"
    )


def _eiv_stage(prob, u, unc0, conv, its, steps, callback, warnings):
    """The errors-in-variables fit from the plain optimum ``u`` (``unc0``: its
    `stage_uncertainty`): (u, r, J, unc, converged, iterations, problem driven by the
    estimated profile, profile {log index: zeta})."""
    same = "u" in unc0 and np.array_equal(unc0["u"], np.asarray(u, dtype=float))
    first = unc0.get("terms") if same else None
    sol = eiv_solve(prob, u, steps=steps, callback=callback, it0=its, first=first)
    if not sol["converged"]:
        warnings.append(
            f"the errors-in-variables fit did not converge in {sol['iterations']} steps"
        )
    unc = eiv_uncertainty(sol, identifiability_warnings)
    r = sol["r"]
    pz = sol["problem"]
    loss_joint = (float(r @ r) + sum(float(v @ v) for v in sol["s"].values())) / n_used(pz)
    unc["loss"] = loss_joint
    its2 = its + sol["iterations"]
    return sol["u"], r, sol["J"], unc, conv and sol["converged"], its2, pz, sol["zeta"]


def _plain_joint_bound(prob, u, r, J, unc) -> None:
    """Add the joint Cramér-Rao bound at the plain optimum to ``unc`` (``cov_joint``)."""
    if not profile_logs(prob) or not np.all(np.isfinite(r)):
        return
    S = joint_information(prob, u, r, J).S
    P = prob.n_params
    car, _ = prob.unpack(to_device(u, float))
    D = np.asarray(prob.transform.scales(car))
    unc["cov_joint"] = inverse_information(S)[:P, :P] * np.outer(D, D)


def _setup(car, logs, fit, init, same_vehicle, checkpoint, resume, options):
    """Checked input: (logs as a list, the `Problem`, its safe start u0, the
    checkpoint's contents or None, the warnings so far)."""
    logs = [logs] if isinstance(logs, Log) else list(logs)
    if not logs:
        raise QcarInputError("no logs to fit")
    if not same_vehicle:
        check_same_vehicle(logs)
    fit = parse_fit_names(fit)
    start = start_car(car, init)
    warnings: list[str] = []
    warn_if_float32(start.k1, logs[0].t)
    ckpt, start = _resume(checkpoint, resume, fit, logs, start)
    prob = build_problem(start, logs, fit=fit, **options)
    u0 = _start_unknowns(prob, ckpt, logs, start, warnings)
    return logs, prob, u0, ckpt, warnings


def fit(
    car: QuarterCar,
    logs: Log | Sequence[Log],
    *,
    fit: Sequence[str] | str = FIT_NAMES,
    init: Mapping[str, float] | QuarterCar | None = None,
    optimizer="lm",
    steps: int | None = None,
    roads=None,
    fit_initial_state: bool | str = "auto",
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
    estimator: str = "eiv",
) -> FitResult:
    """Fit parameters of ``car`` to one or more logs of one vehicle.

    Args:
        car: the vehicle: known masses and g, values of the parameters not fitted,
            and (unless ``init``) the start of the fitted ones.
        logs: one `Log` or several of the same vehicle (they share the parameters;
            each keeps its own initial state and offsets).
        fit: names among k1, k2, c2, mu1 (default all four), or "k1,mu1"; init: start
            values {name: value} (or a QuarterCar) overriding ``car``.
        optimizer: ``"lm"`` (built-in Levenberg-Marquardt, default), ``"adam"``
            (`default_adam`), any ``optax.GradientTransformation``, or any optimistix
            least-squares solver (e.g. ``optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10)``).
        steps: iteration limit (default 100 for LM/optimistix, 2000 for optax).
        roads: per log, a known analytic `Road` instead of the spline of z (None: z).
        fit_initial_state: also fit each log's initial state (4 values) as an offset
            from rest in static equilibrium: True, False, or ``"auto"`` (default:
            fitted when freeing it would move a parameter by more than 0.5 standard
            errors, `initial_state_shift`, with a warning); fit_offsets: also a constant
            offset per log and channel.
        substeps: RK4 steps per sample interval (default `auto_substeps`); integrator:
            ``"rk4"`` (default) or ``"diffrax"`` (plain estimator only).
        continuation: fit growing prefixes of the logs (1/8, 1/4, 1/2) before the
            whole (robust to a poor start on long logs). ``"auto"`` (default): fit
            directly, and repeat with continuation if that does not converge to a
            loss near the one the noise levels predict; True: always; False: never.
            same_vehicle: fit logs that name different vehicles as one anyway.
        z_noise: account for the noise of the measured z (logs driven by z) and for the
            fit model's own error (`stderr_model`); False: measurement noise only.
        bias_correction: (plain) remove the first-order bias due to the noise of z
            (`qcar_jax.identify._uncertainty.input_noise_bias`).
        estimator: ``"eiv"`` (default; errors in variables: the true profile estimated
            jointly, `qcar_jax.identify._eiv`; as plain where no log is driven by a noisy
            z) or ``"plain"`` (driven by the measured z, ``bias_correction``).
        callback: ``callback(iteration, loss)``; checkpoint: file (.npz) to save the
            iterate to as it goes (``resume=True`` starts from it); xtol, ftol: LM tolerances.

    Raises `QcarInputError` for bad input, including a start whose simulation escapes
    the tire's potential well even after retrying from a smaller mu1.
    """
    t_start = time.perf_counter()
    fis, _ = _check_initial_state(fit_initial_state), _check_estimator(estimator)
    options = dict(roads=roads, fit_initial_state=fis is True, fit_offsets=fit_offsets)
    options |= dict(substeps=substeps, integrator=integrator)
    logs, prob, u0, ckpt, warnings = _setup(
        car, logs, fit, init, same_vehicle, checkpoint, resume, options
    )
    name, steps = optimizer_name(optimizer), _check_steps(steps, optimizer)
    correct = bias_correction and z_noise
    solver = _Solver(optimizer, steps, correct, xtol, ftol, callback, checkpoint, prob.fit, logs)
    job = (continuation, z_noise, fis, estimator == "eiv" and integrator == "rk4", callback)
    u, prob, r, unc, conv, its, warnings, bias, prof, est = _run(
        solver, prob, u0, ckpt, job, warnings
    )
    seconds, names = time.perf_counter() - t_start, [lg.name for lg in logs]
    return make_result(u, prob, r, unc, conv, its, seconds, warnings, name, names, bias, est, prof)


def _run(solver: _Solver, prob, u0, ckpt, job, warnings):
    """The optimisation and the uncertainty of `fit` (``job`` = (continuation, z_noise,
    fit_initial_state, eiv, bias correction, callback)): the plain fit, then the EIV fit
    from its optimum or the bias correction; the final warnings."""
    continuation, z_noise, fis, eiv, callback = job
    eiv = eiv and z_noise and bool(profile_logs(prob))
    unc_fn = solver.shared(stage_uncertainty if eiv else fit_uncertainty)
    fitted = _optimize(solver, prob, u0, ckpt, continuation, z_noise, warnings, unc_fn)
    if fis == "auto":
        prob, fitted = _auto_initial_state(solver, prob, fitted, z_noise, warnings, unc_fn)
    u, r, J, unc, conv, its = fitted
    bias, profile = None, None
    if eiv:
        u, r, J, unc, conv, its, prob, profile = _eiv_stage(
            prob, u, unc, conv, its, solver.steps, callback, warnings
        )
    else:
        u, r, J, unc, bias = apply_bias_correction(u, prob, r, J, unc, solver.correct, warnings)
        _plain_joint_bound(prob, u, r, J, unc)
    loss = unc.get("loss", float(r @ r) / n_used(prob))
    _final_warnings(r, loss, unc, conv, solver.steps, warnings)
    lift = tension_warning(prob, u) if np.all(np.isfinite(r)) else None
    if lift:
        warnings.append(lift)
    return u, prob, r, unc, conv, its, warnings, bias, profile, ESTIMATORS[0 if eiv else 1]


ESTIMATOR_OPTIONS = {
    "plain": dict(estimator="plain", bias_correction=False),
    "corrected": dict(estimator="plain", bias_correction=True),
    "eiv": dict(estimator="eiv"),
}
"""The estimators of `fit_estimators`, as `fit` options."""


def fit_estimators(
    car: QuarterCar,
    logs: Log | Sequence[Log],
    estimators: Sequence[str] = tuple(ESTIMATOR_OPTIONS),
    *,
    fit: Sequence[str] | str = FIT_NAMES,
    init: Mapping[str, float] | QuarterCar | None = None,
    steps: int | None = None,
    substeps: int | None = None,
    continuation: bool | str = "auto",
    fit_initial_state: bool | str = "auto",
) -> dict[str, FitResult]:
    """The LM fits of ``logs`` by several estimators of `ESTIMATOR_OPTIONS` (``plain``:
    no bias correction; ``corrected``; ``eiv``), sharing their common work: every
    estimator starts with the same least-squares fit driven by the measured z, so its
    optimizer runs once, and each stage uncertainty is computed once. Each result equals
    that of `fit` with the estimator's options (same computations, in the same order);
    its ``seconds`` count its own work plus the shared work it was first to do."""
    bad = [e for e in estimators if e not in ESTIMATOR_OPTIONS]
    if bad:
        raise QcarInputError(f"estimators {bad}: use {', '.join(ESTIMATOR_OPTIONS)}")
    fis = _check_initial_state(fit_initial_state)
    options = dict(roads=None, fit_initial_state=fis is True, fit_offsets=False)
    options |= dict(substeps=substeps, integrator="rk4")
    logs, prob, u0, _, warnings0 = _setup(car, logs, fit, init, False, None, False, options)
    steps, memo, out = _check_steps(steps, "lm"), {}, {}
    for name in estimators:
        t_start = time.perf_counter()
        opts = ESTIMATOR_OPTIONS[name]
        correct = opts.get("bias_correction", True)
        solver = _Solver("lm", steps, correct, 1e-10, 1e-13, None, None, prob.fit, logs, memo)
        job = (continuation, True, fis, opts["estimator"] == "eiv", None)
        u, pr, r, unc, conv, its, warnings, bias, prof, est = _run(
            solver, prob, u0, None, job, list(warnings0)
        )
        seconds, names = time.perf_counter() - t_start, [lg.name for lg in logs]
        out[name] = make_result(
            u, pr, r, unc, conv, its, seconds, warnings, "lm", names, bias, est, prof
        )
    return out


__all__ = ["fit", "fit_estimators"]
