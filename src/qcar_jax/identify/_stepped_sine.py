"""Fit k1, k2, c2, mu1 to stepped-sine data: measured steady-state harmonics.

Shaker rigs record, at a list of frequencies omega_i and amplitudes z0_i
(ground input z = z0 cos(omega t)), the steady-state harmonics of the tire
elongation and sprung-mass position measured from static equilibrium: the
sweep CSV of docs/formats.md (``omega``, then any of ``x1_mean, x1_c1, x1_s1, ...,
x2_mean, x2_c1, ...``) with one extra column ``z0`` [m]. Flag columns of the
sweep CSV (``valid``, ``converged``, ``stable``, ``max_floquet``,
``tire_tension``) are accepted and ignored.

The model is the closed form (`qcar_jax.steady._asymptotic.asymptotic_steady_state`,
order max(3, H)) where its validity diagnostic allows, or the exact periodic
orbit (`qcar_jax.steady._periodic.periodic_steady_state`); ``method="auto"`` takes the
closed form when it is valid at every point at the start and at the optimum,
and the exact orbit otherwise. Residuals (model - measured)/sigma per
coefficient; sigma per channel (x1, x2) given, or estimated from the fit's
residuals (sigma^2 = RSS/(n - p) per channel). The same built-in
Levenberg-Marquardt and Gauss-Newton covariance as `qcar_jax.fit`.
"""

from __future__ import annotations

import dataclasses
import re
import time
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import QcarInputError
from .._io import read_table
from ..model._car import QuarterCar
from ..model._unknowns import ParameterTransform
from ..steady._asymptotic import asymptotic_steady_state
from ..steady._periodic import periodic_steady_state
from ._lm import lm_host
from ._problem import FIT_NAMES, parse_fit_names, start_car
from ._result import FitResult, assemble_result
from ._uncertainty import identifiability_warnings

FLAG_COLUMNS = ("valid", "converged", "stable", "max_floquet", "tire_tension")
_COEF = re.compile(r"^(x1|x2)_(mean|c(\d+)|s(\d+))$")


@dataclasses.dataclass(frozen=True)
class SteppedSine:
    """Measured stepped-sine harmonics: ``omega`` (M,) [rad/s], ``z0`` (M,) [m],
    ``values`` (M, K) the measured coefficients [m] named by ``columns`` (K),
    each ``(channel, harmonic, kind)`` with kind "mean", "cos" or "sin";
    ``sigma`` {channel: noise std [m]} (None: estimate); ``name``."""

    omega: np.ndarray
    z0: np.ndarray
    values: np.ndarray
    columns: tuple
    sigma: dict | None = None
    name: str = ""

    @property
    def n_harmonics(self) -> int:
        return max([h for _, h, _ in self.columns] + [1])


def read_stepped_sine(path, *, sigma: Mapping[str, float] | None = None) -> SteppedSine:
    """Read a stepped-sine CSV (sweep CSV of docs/formats.md plus a ``z0`` column)."""
    cols = read_table(path, required=("omega", "z0"), allow_other=True, what="stepped-sine file")
    coef, other = [], []
    for c in cols:
        if c in ("omega", "z0") or c in FLAG_COLUMNS:
            continue
        m = _COEF.match(c)
        if not m:
            other.append(c)
            continue
        ch = m.group(1)
        if m.group(2) == "mean":
            coef.append((c, (ch, 0, "mean")))
        elif m.group(3) is not None:
            coef.append((c, (ch, int(m.group(3)), "cos")))
        else:
            coef.append((c, (ch, int(m.group(4)), "sin")))
    if other:
        raise QcarInputError(
            f"stepped-sine file {str(path)!r}: unknown column(s) {', '.join(sorted(other))} "
            "(expected omega, z0, x1_mean, x1_c1, x1_s1, ..., x2_..., and sweep flags)"
        )
    if not coef:
        raise QcarInputError(f"stepped-sine file {str(path)!r}: no harmonic columns")
    om, z0 = cols["omega"], cols["z0"]
    for name, v in (("omega", om), ("z0", z0)):
        bad = np.flatnonzero(v <= 0)
        if bad.size:
            raise QcarInputError(
                f"stepped-sine file {str(path)!r}: row {bad[0] + 1}, column {name!r} = "
                f"{float(v[bad[0]])} must be positive"
            )
    sig = None
    if sigma:
        bad = sorted(set(sigma) - {"x1", "x2"})
        if bad:
            raise QcarInputError(f"stepped-sine noise levels are per channel x1, x2, not {bad}")
        sig = {k: float(v) for k, v in sigma.items()}
    return SteppedSine(
        omega=np.asarray(om),
        z0=np.asarray(z0),
        values=np.column_stack([cols[c] for c, _ in coef]),
        columns=tuple(k for _, k in coef),
        sigma=sig,
        name=str(path),
    )


def model_coefficients(
    car: QuarterCar, omega, z0, columns, *, method: str, order: int, harmonics: int
):
    """Model harmonics at one point, as the vector of ``columns``; and validity."""
    if method == "exact":
        ss = periodic_steady_state(car, omega, z0, harmonics=harmonics)
        h, ok = ss.harmonics, ss.converged & ~ss.escaped
    else:
        ss = asymptotic_steady_state(car, omega, z0, order=order)
        h, ok = ss.harmonics, ss.valid
    out = []
    H = h.cos.shape[-1]
    for ch, k, kind in columns:
        i = 0 if ch == "x1" else 1
        if kind == "mean":
            out.append(h.mean[i])
        elif k > H:
            out.append(jnp.zeros_like(h.mean[i]))
        else:
            out.append((h.cos if kind == "cos" else h.sin)[i, k - 1])
    return jnp.stack(out), ok


class _SSProblem(eqx.Module):
    car: QuarterCar
    transform: ParameterTransform
    omega: jnp.ndarray
    z0: jnp.ndarray
    values: jnp.ndarray
    sigma: jnp.ndarray  # (K,) per column
    mask: jnp.ndarray  # (M,) points used
    columns: tuple = eqx.field(static=True)
    method: str = eqx.field(static=True)
    order: int = eqx.field(static=True)
    harmonics: int = eqx.field(static=True)

    @property
    def fit(self) -> tuple[str, ...]:
        return self.transform.names

    def unpack(self, u):
        return self.transform.car(self.car, u)


def _ss_residuals(u, p: _SSProblem):
    car = p.unpack(u)
    f = lambda om, z0: model_coefficients(
        car, om, z0, p.columns, method=p.method, order=p.order, harmonics=p.harmonics
    )
    model, ok = jax.vmap(f)(p.omega, p.z0)
    r = (model - p.values) / p.sigma
    r = jnp.where(ok[:, None], r, jnp.nan)
    return jnp.where(p.mask[:, None], r, 0.0).ravel(), ok


@eqx.filter_jit
def _ss_res_jac(u, p):
    J, (r, ok) = jax.jacfwd(lambda v: (_ss_residuals(v, p)[0], _ss_residuals(v, p)), has_aux=True)(
        u
    )
    return r, J, ok


def _problem(start, data, fit, method):
    """The `_SSProblem` at ``start`` (sigma 1e-3 of each channel's spread where
    not given) and the per-channel sigma used."""
    cols = data[0].columns
    omega = np.concatenate([d.omega for d in data])
    z0 = np.concatenate([d.z0 for d in data])
    values = np.concatenate([d.values for d in data])
    H = max(d.n_harmonics for d in data)
    given = data[0].sigma or {}
    scale = {
        ch: max(float(np.std(values[:, [c[0] == ch for c in cols]])), 1e-12)
        if any(c[0] == ch for c in cols)
        else 1.0
        for ch in ("x1", "x2")
    }
    sig0 = {ch: given.get(ch, 1e-3 * scale[ch]) for ch in ("x1", "x2")}
    prob = _SSProblem(
        car=start,
        transform=ParameterTransform.at(start, fit),
        omega=jnp.asarray(omega),
        z0=jnp.asarray(z0),
        values=jnp.asarray(values),
        sigma=_sigma_columns(sig0, cols),
        mask=jnp.ones(len(omega), bool),
        columns=cols,
        method="asymptotic" if method != "exact" else "exact",
        order=max(3, H),
        harmonics=H,
    )
    if values.size <= len(fit):
        raise QcarInputError(
            f"too few stepped-sine values ({values.size}) for {len(fit)} parameters"
        )
    return prob, sig0


def _sigma_columns(sig, cols):
    return jnp.asarray([sig[c[0]] for c in cols])


def _check_start(prob: _SSProblem, u0, method, warnings) -> _SSProblem:
    """Where the closed form is not valid at the start: the exact orbits
    (``auto``), or those points left out (``asymptotic``); QcarInputError where
    the exact orbit escapes."""
    _, _, ok = _ss_res_jac(jnp.asarray(u0), prob)
    ok = np.asarray(ok)
    if ok.all():
        return prob
    bad = ", ".join(f"{w:.4g}" for w in np.asarray(prob.omega)[~ok][:6])
    if method == "auto":
        warnings.append(
            f"the closed form is not valid at omega = {bad} rad/s at the "
            "start; fitted with the exact periodic orbits"
        )
        return dataclasses.replace(prob, method="exact")
    if method == "asymptotic":
        warnings.append(
            f"the closed form is not valid at omega = {bad} rad/s at the "
            "start; those points are left out (use method exact)"
        )
        return dataclasses.replace(prob, mask=jnp.asarray(ok))
    raise QcarInputError(
        f"no periodic orbit inside the tire's potential well at "
        f"omega = {bad} rad/s from the start; give --init closer"
    )


def _lm(u, prob: _SSProblem, steps):
    def rj(v):
        r, J, _ = _ss_res_jac(jnp.asarray(v), prob)
        return np.asarray(r), np.asarray(J)

    n = max(int(np.prod(prob.values.shape)), 1)
    return lm_host(u, rj, steps, n_used=n)


def _solve(prob: _SSProblem, u0, steps, given, sig0):
    """LM from ``u0``; then, where sigma is not given, sigma from the residuals
    (RSS/(n - p) per channel) and LM once more. Returns (prob, u, r, J,
    iterations, converged, sigma)."""
    u, r, J, it, conv = _lm(u0, prob, steps)
    if all(ch in given for ch in ("x1", "x2")):
        return prob, u, r, J, it, conv, sig0
    cols, m = prob.columns, np.asarray(prob.mask)
    R = r.reshape(len(prob.omega), len(cols))[m] * np.asarray(prob.sigma)
    sig = dict(sig0)
    dof = max(R.size - len(prob.fit), 1) / R.size
    for ch in ("x1", "x2"):
        sel = [c[0] == ch for c in cols]
        if ch not in given and any(sel):
            sig[ch] = max(float(np.sqrt(np.mean(R[:, sel] ** 2) / dof)), 1e-300)
    prob = dataclasses.replace(prob, sigma=_sigma_columns(sig, cols))
    u, r, J, it2, conv = _lm(u, prob, steps)
    return prob, u, r, J, it + it2, conv, sig


def _covariance(prob: _SSProblem, u, J, warnings):
    """(fitted car, covariance [SI^2]) by Gauss-Newton; identifiability warnings."""
    H_ = J.T @ J
    cov_u = np.linalg.pinv(H_, hermitian=True)
    fitted = prob.unpack(jnp.asarray(u))
    D = np.asarray(prob.transform.scales(fitted))
    cov = cov_u * np.outer(D, D)
    d = np.sqrt(np.maximum(np.diag(H_), 1e-300))
    warnings += identifiability_warnings(prob.transform, fitted, cov, H_ / np.outer(d, d))
    return fitted, cov


def fit_stepped_sine(
    car: QuarterCar,
    data: SteppedSine | Sequence[SteppedSine],
    *,
    fit: Sequence[str] | str = FIT_NAMES,
    init=None,
    method: str = "auto",
    steps: int = 100,
) -> FitResult:
    """Fit ``car``'s parameters to stepped-sine harmonics (see module docstring).

    ``method``: ``"auto"`` (closed form where valid everywhere, else exact),
    ``"asymptotic"`` (closed form; points where it is not valid at the start
    are left out, with a warning) or ``"exact"`` (periodic orbits).
    Returns a `FitResult` (``rms_residual`` per channel x1, x2; ``noise`` the
    per-channel sigma used).
    """
    t0 = time.perf_counter()
    data = [data] if isinstance(data, SteppedSine) else list(data)
    if not data:
        raise QcarInputError("no stepped-sine data")
    cols = data[0].columns
    if any(d.columns != cols for d in data):
        raise QcarInputError("stepped-sine files must have the same harmonic columns")
    fit = parse_fit_names(fit)
    if method not in ("auto", "asymptotic", "exact"):
        raise QcarInputError(f"method {method!r}: use auto, asymptotic or exact")
    start = start_car(car, init)
    prob, sig0 = _problem(start, data, fit, method)
    warnings: list[str] = []
    u0 = np.zeros(len(fit))
    prob = _check_start(prob, u0, method, warnings)
    prob, u, r, J, it, conv, sig = _solve(prob, u0, steps, data[0].sigma or {}, sig0)
    m = np.asarray(prob.mask)
    _, _, ok = _ss_res_jac(jnp.asarray(u), prob)
    if prob.method == "asymptotic" and not np.asarray(ok)[m].all():
        warnings.append(
            "the closed form is not valid at some points at the optimum; refit with method exact"
        )
    fitted, cov = _covariance(prob, u, J, warnings)
    if not conv:
        warnings.append(f"the optimizer did not converge in {steps} steps")
    R = r.reshape(len(prob.omega), len(cols))[m] * np.asarray(prob.sigma)
    rms = {
        ch: float(np.sqrt(np.mean(R[:, [c[0] == ch for c in cols]] ** 2)))
        for ch in ("x1", "x2")
        if any(c[0] == ch for c in cols)
    }
    return assemble_result(
        fitted,
        fit,
        cov,
        cov,
        loss=float(r @ r) / max(int(m.sum()) * len(cols), 1),
        rms_residual=rms,
        converged=conv,
        iterations=it,
        seconds=time.perf_counter() - t0,
        warnings=warnings,
        noise={(d.name or f"data{i}"): dict(sig) for i, d in enumerate(data)},
        optimizer=f"lm ({prob.method})",
        u=u,
    )
