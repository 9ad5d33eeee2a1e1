"""`FitResult`: the result of every fit (logs, fleets, stepped sine), built in one place."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..model._car import QuarterCar
from ._problem import Problem, log_model_jit, n_used, split_residuals


@dataclasses.dataclass(frozen=True)
class FitResult:
    """Result of `fit` (host values; `to_json` gives the docs/formats.md document).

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
    ``rms_residual`` are at the corrected parameters); ``stderr_model``: the
    part of ``stderr`` due to the fit model's own error (RK4 discretisation and
    the spline of the sampled z, `qcar_jax.identify._uncertainty.model_error_shift`:
    an estimate of the shift it causes, added to the covariance in quadrature);
    ``stderr_cramer_rao_joint``: the Cramér-Rao bound of the joint model in which the
    measured z is noisy too (the profile marginalised, `qcar_jax.identify._eiv`; empty when
    no log is driven by a noisy z); ``estimator``: ``"eiv"`` or ``"plain"``; ``profile``:
    {log index: estimated true ground height at the samples [m]} (EIV fits; the model of
    ``problem`` is driven by it).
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
    stderr_model: dict = dataclasses.field(default_factory=dict)
    stderr_cramer_rao_joint: dict = dataclasses.field(default_factory=dict)
    estimator: str = "plain"
    profile: dict = dataclasses.field(repr=False, default_factory=dict)

    def to_json(self) -> dict:
        """The docs/formats.md JSON keys (plus ``stderr_cramer_rao``, ``nuisance``,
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
            "stderr_model": self.stderr_model,
            "stderr_cramer_rao_joint": self.stderr_cramer_rao_joint,
            "estimator": self.estimator,
        }


def assemble_result(
    car: QuarterCar,
    fit: tuple,
    cov,
    cov_cramer_rao,
    *,
    loss: float,
    rms_residual: dict,
    converged,
    iterations,
    seconds,
    warnings,
    noise: dict,
    optimizer: str,
    u,
    nuisance: dict | None = None,
    substeps: int = 0,
    problem=None,
    bias=None,
    cov_model=None,
    cov_joint=None,
    estimator: str = "plain",
    profile=None,
) -> FitResult:
    """The `FitResult` of a fit: standard errors and correlations from the
    covariances [SI^2] (``fit`` order; ``cov_model``: the model-error part of
    ``cov``, None: not estimated; ``cov_joint``: the joint Cramér-Rao bound, None: none);
    the other fields as given."""
    cov = np.asarray(cov)
    cov_cr = np.asarray(cov_cramer_rao)
    se = np.sqrt(np.maximum(np.diag(cov), 0))
    se_cr = np.sqrt(np.maximum(np.diag(cov_cr), 0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    return FitResult(
        car=car,
        params=car.to_dict(),
        fit=fit,
        stderr={n: float(v) for n, v in zip(fit, se, strict=True)},
        stderr_cramer_rao={n: float(v) for n, v in zip(fit, se_cr, strict=True)},
        correlation=np.where(np.isfinite(corr), corr, np.nan).tolist(),
        cov=cov,
        loss=float(loss),
        rms_residual=rms_residual,
        converged=bool(converged),
        iterations=int(iterations),
        seconds=float(seconds),
        warnings=list(warnings),
        nuisance=dict(nuisance or {}),
        noise=noise,
        substeps=substeps,
        optimizer=optimizer,
        u=np.asarray(u),
        problem=problem,
        bias_correction=dict(bias or {}),
        stderr_model={}
        if cov_model is None
        else {n: float(np.sqrt(max(v, 0.0))) for n, v in zip(fit, np.diag(cov_model), strict=True)},
        stderr_cramer_rao_joint={}
        if cov_joint is None
        else {n: float(np.sqrt(max(v, 0.0))) for n, v in zip(fit, np.diag(cov_joint), strict=True)},
        estimator=estimator,
        profile={k: np.asarray(v) for k, v in (profile or {}).items()},
    )


def _rms_residuals(prob: Problem, r) -> dict:
    rms: dict[str, list] = {}
    for lg, rk in zip(prob.logs, split_residuals(prob, r), strict=True):
        w = np.asarray(lg.weight)
        d = (rk * np.asarray(lg.sigma))[w > 0] / w[w > 0, None]
        for i, c in enumerate(lg.channels):
            rms.setdefault(c, []).append(d[:, i])
    return {c: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for c, v in rms.items()}


def _nuisance(prob: Problem, per, log_names) -> dict:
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
    return nuisance


def make_result(
    u,
    prob: Problem,
    r,
    unc,
    converged,
    iterations,
    seconds,
    warnings,
    name,
    log_names=None,
    bias=None,
    estimator: str = "plain",
    profile=None,
) -> FitResult:
    """The `FitResult` of a log fit at ``u`` with residuals ``r`` and the
    covariances ``unc`` of `qcar_jax.identify._uncertainty.fit_uncertainty` (or of
    `qcar_jax.identify._eiv.eiv_uncertainty`; ``unc["loss"]``, if there, is the loss)."""
    log_names = log_names or [f"log{k}" for k in range(len(prob.logs))]
    car, per = prob.unpack(jnp.asarray(u))
    noise = {
        (log_names[k] or f"log{k}"): {"z": float(lg.sigma_z)}
        | dict(zip(lg.channels, np.asarray(lg.sigma).tolist(), strict=True))
        for k, lg in enumerate(prob.logs)
    }
    return assemble_result(
        car,
        prob.fit,
        unc["cov"],
        unc["cov_cramer_rao"],
        loss=unc.get("loss", float(r @ r) / n_used(prob)),
        rms_residual=_rms_residuals(prob, r),
        converged=converged,
        iterations=iterations,
        seconds=seconds,
        warnings=warnings,
        noise=noise,
        optimizer=name,
        u=u,
        nuisance=_nuisance(prob, per, log_names),
        substeps=prob.substeps,
        problem=prob,
        bias=bias,
        cov_model=unc.get("cov_model"),
        cov_joint=unc.get("cov_joint"),
        estimator=estimator,
        profile=profile,
    )


def fitted_channels(result: FitResult, k: int = 0) -> np.ndarray:
    """Fitted model channels (N, C) of the fit's log ``k`` (with its fitted
    offsets and initial state), in the order of that log's ``channels``."""
    model, _ = log_model_jit(result.problem, jnp.asarray(result.u), k)
    return np.asarray(model)
