"""Standard errors and correlations of fitted parameters (see docs/fitting.md).

At the optimum u* of the weighted least-squares problem with residuals
r = (model - measured) / sigma and Jacobian J = dr/du:

* **Cramér-Rao bound** (measurement noise only): Cov_u = H^-1, H = J^T J (the
  Gauss-Newton Hessian of 0.5 |r|^2, i.e. the Fisher information under white
  Gaussian noise of the stated levels).
* **Noisy input** (the default): the measured ground height z drives the
  model, so its noise e_z (white, sigma_z) enters the residuals as J_z e_z
  with J_z = dr/dz. Linearising the estimator, u* - u_true = -H^-1 J^T (e_y +
  J_z e_z), hence the sandwich

      Cov_u = H^-1 J^T (I + sigma_z^2 J_z J_z^T) J H^-1
            = H^-1 (H + sigma_z^2 A A^T) H^-1,   A = J^T J_z  (P x N),

  where each row of A is one reverse-mode product (a VJP through the
  simulation with respect to the z samples). Cost: P VJPs per log.

Physical covariances follow by the chain rule (k = k_ref exp(u), mu1 =
mu1_ref + s u). Parameters that the channels do not identify are named in a
warning: relative standard error above 50 % (mu1: relative to max(|mu1|,
0.1 k1^2 / 4W) with the start's k1), or a near-singular Fisher information (normalised condition
number above 1e12).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._arrays import to_device
from .._executables import filter_jit
from ..model._unknowns import ParameterTransform
from ._problem import Problem, evaluate, log_residuals, replace, residuals_jit

UNIDENTIFIED_REL = 0.5
SINGULAR_COND = 1e12


@filter_jit
def z_products(u, prob: Problem, k: int, Jk):
    """A_k = J_k^T dr_k/dz_k (P x N_k): one VJP per parameter."""
    lg = prob.logs[k]
    f = lambda z: log_residuals(prob, u, k, z=z).ravel()
    _, vjp = jax.vjp(f, lg.z)
    A = jax.vmap(lambda ct: vjp(ct)[0])(Jk.T)
    return A * lg.weight[None, :]


def _pinv_sym(H):
    w, V = np.linalg.eigh(H)
    tol = max(w.max(), 0) * 1e-15 * len(w)
    winv = np.where(w > tol, 1.0 / np.where(w > tol, w, 1.0), 0.0)
    return (V * winv) @ V.T


def model_error_shift(u, prob: Problem, r, J):
    """The fit model's own error at ``u``, propagated into the unknowns.

    The reference model: RK4 with twice the substeps, driven (logs read from
    their z) by local degree-5 polynomials through 6 neighbouring samples
    instead of the natural cubic spline (`qcar_jax.identify._grid_model.GROUNDS`:
    O(h^6) inside the log and at its ends, where the natural end conditions
    make the spline O(h^2); the ground velocity of ``v1`` likewise). The
    difference delta = r - r_ref of the weighted residuals estimates the model
    error to leading order (RK4 discretisation and ground interpolation), and
    the least-squares estimate moves by delta_u = -(J^T J)^-1 J^T delta because
    of it. Returns delta_u (zeros when the reference is not finite)."""
    ref = replace(prob, substeps=2 * prob.substeps, ground="local6", integrator="rk4")
    r_ref = np.asarray(residuals_jit(to_device(u, float), ref))
    delta = np.asarray(r) - r_ref
    if not np.all(np.isfinite(delta)):
        return np.zeros(J.shape[1])
    return -np.linalg.lstsq(J, delta, rcond=None)[0]


def _z_noise_terms(u, prob: Problem, J, z_noise: bool):
    """(B = sum sigma_z^2 A A^T, expected sum of squared residuals due to the
    noise of z, residuals used) over the logs driven by their z."""
    B = np.zeros((J.shape[1], J.shape[1]))
    n_used = 0
    extra = 0.0  # expected sum of squared residuals due to the noise of z
    rng = np.random.default_rng(0)
    row = 0
    for k, lg in enumerate(prob.logs):
        m = lg.t.shape[0] * len(lg.channels)
        n_used += int(np.sum(np.asarray(lg.weight) > 0)) * len(lg.channels)
        sz = float(lg.sigma_z)
        if z_noise and prob.roads[k] is None and sz > 0:
            A = np.asarray(z_products(u, prob, k, to_device(J[row : row + m], float)))
            B += sz**2 * (A @ A.T)
            # Hutchinson estimate of trace(J_z J_z^T) from random-sign probes
            # (same shapes as J: no new compilation)
            probe = rng.choice([-1.0, 1.0], size=J[row : row + m].shape)
            Ap = np.asarray(z_products(u, prob, k, to_device(probe, float)))
            extra += sz**2 * float(np.mean(np.sum(Ap**2, axis=1)))
        row += m
    return B, extra, n_used


def fit_uncertainty(
    u, prob: Problem, *, z_noise: bool = True, rj=None, extra_cov_u=None, model_error=None
) -> dict:
    """Covariances of the fitted physical parameters at ``u``.

    Returns {``cov``: sandwich covariance (or the Cramér-Rao one when
    ``z_noise`` is False or no log is driven by its z) plus, when
    ``model_error`` (default: as ``z_noise``; both off means measurement noise
    only), that of the fit model's own error (`model_error_shift`, as a bias
    bound in quadrature: outer(delta, delta)), ``cov_cramer_rao``,
    ``cov_model`` (that outer product, zeros without ``model_error``),
    ``cov_u``, ``hessian`` (J^T J in u), ``expected_loss`` (the loss expected
    at the truth under the noise model, z-noise included: 1 + sigma_z^2
    trace(J_z J_z^T) / n, trace by a Hutchinson estimate), ``warnings``}.
    Covariances are in SI units squared, in ``prob.fit`` order. ``rj``:
    (residuals, Jacobian) at u if already known; ``extra_cov_u``: a
    covariance (in u) added to the sandwich one (e.g. that of a bias
    correction).
    """
    u = jnp.asarray(u, dtype=float)
    r, J = evaluate(u, prob) if rj is None else rj
    H = J.T @ J
    # normalise for the inverse (parameters of very different scales)
    d = np.sqrt(np.maximum(np.diag(H), 1e-300))
    Hn = H / np.outer(d, d)
    H_inv = _pinv_sym(Hn) / np.outer(d, d)
    B, extra, n_used = _z_noise_terms(u, prob, J, z_noise)
    cov_u = H_inv @ (H + B) @ H_inv
    if extra_cov_u is not None:
        cov_u = cov_u + extra_cov_u
    model_error = z_noise if model_error is None else model_error
    du = model_error_shift(u, prob, r, J) if model_error else np.zeros(J.shape[1])
    cov_u = cov_u + np.outer(du, du)
    P = prob.n_params
    car, _ = prob.unpack(u)
    D = np.asarray(prob.transform.scales(car))
    cov = cov_u[:P, :P] * np.outer(D, D)
    warnings = identifiability_warnings(prob.transform, car, cov, Hn[:P, :P])
    return {
        "cov": cov,
        "cov_cramer_rao": H_inv[:P, :P] * np.outer(D, D),
        "cov_model": np.outer(du[:P] * D, du[:P] * D),
        "cov_u": cov_u,
        "hessian": H,
        "expected_loss": (n_used + extra) / max(n_used, 1),
        "warnings": warnings,
    }


def identifiability_warnings(transform: ParameterTransform, car, cov, Hn) -> list[str]:
    """Warnings naming the parameters of ``transform`` that the data do not identify,
    from the covariance ``cov`` [SI^2] at ``car`` and the normalised Fisher
    information ``Hn`` (unit diagonal)."""
    out = []
    se = np.sqrt(np.maximum(np.diag(cov), 0))
    for j, n in enumerate(transform.names):
        v = float(getattr(car, n))
        ref = max(abs(v), 0.1 * float(transform.mu_scale)) if n == "mu1" else abs(v)
        rel = se[j] / ref if ref > 0 else np.inf
        if not np.isfinite(rel) or rel > UNIDENTIFIED_REL:
            out.append(
                f"{n} is not identified by the channels given: its relative standard error "
                f"is {100 * rel:.3g} %"
                + (
                    " (the log's amplitude may be too small to show the tire's nonlinearity)"
                    if n == "mu1"
                    else ""
                )
            )
    w, V = np.linalg.eigh(Hn)
    if w.max() > 0 and (w.min() <= 0 or w.max() / w.min() > SINGULAR_COND):
        v = np.abs(V[:, 0])
        names = [transform.names[i] for i in np.flatnonzero(v > 0.3)]
        msg = (
            f"the Fisher information is near-singular (condition number "
            f"{w.max() / max(w.min(), 1e-300):.3g}): the channels given do not separate "
            f"{', '.join(names)}"
        )
        if not any(msg[:40] in o for o in out):
            out.append(msg)
    return out


def input_noise_bias(u, prob: Problem, r, J, *, probes: int = 16, seed: int = 0):
    """First-order errors-in-variables bias of the fit caused by the noise of
    the measured z, and the correction that removes it.

    Least squares with a noisy input is biased: at the true parameters the
    gradient J^T r has the non-zero mean g = sigma_z^2/2 E_v[d^2(J^T r)/ds^2]
    along random directions v of z (a second-order effect of the noise, e.g.
    the attenuation of the tire stiffness seen through x1 = xb1 - z). It is
    estimated by central differences of the gradient at z +- sigma_z v with
    random-sign probes v (Hutchinson), which needs only the compiled
    residual-and-Jacobian evaluation; the estimate then moves to u + H^-1 g.
    Returns (delta_u, cov_delta): the correction and the sampling covariance
    of its probe average (to be added to the estimate's covariance).
    """
    rng = np.random.default_rng(seed)
    H_inv = np.linalg.pinv(J.T @ J, hermitian=True)
    g0 = J.T @ r
    P = J.shape[1]
    ks = [k for k, lg in enumerate(prob.logs) if prob.roads[k] is None and float(lg.sigma_z) > 0]
    if not ks or probes < 2:
        return np.zeros(P), np.zeros((P, P))
    samples = []
    for _ in range(probes):
        g = np.zeros(P)
        for k in ks:
            lg = prob.logs[k]
            # probes on the real samples only: padding (fleets) changes nothing
            nv = int(prob.n_valid[k])
            v = np.zeros(lg.n_samples)
            v[:nv] = rng.choice([-1.0, 1.0], size=nv)
            dz = to_device(float(lg.sigma_z) * np.asarray(v, dtype=float))
            gs = []
            for sign in (1.0, -1.0):
                lk = dataclasses.replace(lg, z=lg.z + sign * dz)
                pk = dataclasses.replace(prob, logs=prob.logs[:k] + (lk,) + prob.logs[k + 1 :])
                rp, Jp = evaluate(u, pk)
                gs.append(Jp.T @ rp)
            g += 0.5 * (gs[0] + gs[1]) - g0
        samples.append(H_inv @ g)
    s = np.asarray(samples)
    return s.mean(axis=0), np.atleast_2d(np.cov(s.T, ddof=1)) / probes


def apply_bias_correction(u, prob: Problem, r, J, unc, enabled, warnings, probes=16):
    """Correct the errors-in-variables bias due to the noise of z (`input_noise_bias`)
    when ``enabled`` and the residuals ``r`` are finite; appends to ``warnings``;
    returns the new (u, r, J, unc, {name: applied correction [SI]})."""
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
    car0, _ = prob.unpack(to_device(u, float))
    car1, _ = prob.unpack(to_device(u_new, float))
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
