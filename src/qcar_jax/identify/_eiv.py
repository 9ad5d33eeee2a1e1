"""Errors-in-variables fits: the true ground profile estimated jointly with the parameters.

The measured ground height z_m drives the model and is as noisy as every other channel
(white, sigma_z). The errors-in-variables (EIV) estimator takes the true profile at the
samples as unknowns too, scaled as zeta = z_m + sigma_z s, with their own residuals
r_z = (zeta - z_m) / sigma_z = s, and minimises |r_y(u, zeta)|^2 + |s|^2 jointly over the
parameters u (P unknowns, `qcar_jax.identify._problem`) and s (N per log).

**Structure.** With J = dr_y/du (N C x P, forward mode) and J_s = sigma_z dr_y/dzeta
(N C x N), the Gauss-Newton normal equations are

    [ A    B ] [du]     [g_u]      A = J^T J,  B = J^T J_s,  D = J_s^T J_s + I,
    [ B^T  D ] [ds] = - [g_s],     g_u = J^T r_y,  g_s = J_s^T r_y + s.

The model is causal, so J_s is lower triangular in time and dense below the diagonal (its
columns decay with the body mode's damping, seconds): D is never formed. The profile block
is eliminated (Schur complement), S = A - B D^-1 B^T (P x P), and D^-1 is applied to the
P + 1 right-hand sides [B^T, g_s] by preconditioned conjugate gradients. Products with J_s
and J_s^T use the tangent linear model of the fit's RK4 grid model (`tangent`): per sample
interval the 4 x 4 state transition and the 4 x (2 substeps + 1) input matrix of the RK4
step map (one vmapped ``jacfwd``), so a product is one linear recurrence (its transpose
the reverse recurrence with the transposed transitions), ~10x cheaper than a VJP through
the nonlinear scan. The recurrences run in blocks of ~sqrt(N) samples (`_recurrence`):
every block from a zero start at once (a scan of ~sqrt(N) steps over all blocks), the
block boundaries by a scan of ~sqrt(N) steps, then each block's start carried in by the
cumulative transition products that `tangent` forms once: a product with J_s took 4.3 ms
against 13.6 ms as one scan of N steps (J_s^T: 8.3 ms against 18.9 ms, of which 4.6 ms
was JAX's transpose of the spline's stage values, now written out:
`values_at_fractions_transpose`; N = 20000, 5 vectors, 2-core x86_64), the same values
to rounding. The
preconditioner is the circulant (FFT) approximation of D built from one column of J_s:
exact for a linear time-invariant model far from the log's ends, so CG converges in a few
iterations (the tire's nonlinearity and the log's ends are what remains).

S is also the Fisher information of the joint model with the profile marginalised, so
Cov_u = S^-1 is the **joint Cramér-Rao bound** (`joint_information`), reported as
``stderr_cramer_rao_joint`` by every fit (the plain estimator's at z = z_m); the reported
``stderr`` of an EIV fit is that bound plus the fit model's own error (as for plain fits).
Equivalently S = J^T (I + sigma_z^2 J_z J_z^T)^-1 J: the EIV estimator is, to first order,
generalised least squares with the residual covariance that the noise of z induces, which is
why it reaches the bound that the plain estimator's sandwich exceeds.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._arrays import to_device
from .._executables import filter_jit
from ..model._spline import natural_spline_second_derivatives, values_at_fractions_transpose
from ._grid_model import (
    ground_velocity,
    rk4_interval,
    simulate_on_grid,
    stage_fractions,
    stage_inputs,
)
from ._logs import model_channels
from ._problem import Problem, evaluate, n_used, residuals_jit

CG_TOL = 1e-4
"""Relative residual at which the conjugate-gradient solves D^-1 B^T stop. The Schur terms
use the estimate that is second order in the solves' error (`schur_terms`), so 1e-4 gives
them to ~1e-8."""
CG_TOL_STEP = 1e-2
"""Relative residual of the solve D^-1 g_s (the profile step): an inexact Newton step
(forcing term 1e-2); the reduced gradient stays second-order accurate."""
CG_MAXITER = 200
"""Most conjugate-gradient iterations per solve."""
STEP_TOL = 1e-3
"""The joint fit has converged when no parameter moves by more than this many bounds (the
iterate is then within a small fraction of that of the optimum: Gauss-Newton on a nearly
zero-residual problem converges fast)."""


class Tangent(eqx.Module):
    """The tangent linear model of one log's weighted residuals with respect to its ground
    height z at the samples, at a fixed parameter point and profile: r(z + v) - r(z) =
    J_z v + O(v^2).

    Per sample interval ``Phi`` (N-1, 4, 4) = d y_next / d y and ``Gam`` (N-1, 4, K+1) = d
    y_next / d (z at the K + 1 = 2 substeps + 1 stage times); per sample the output
    sensitivities ``Cy`` (N, C, 4), ``Cz`` (N, C) (the z in x1 = xb1 - z) and ``Cd`` (N, C)
    (the ground velocity in v1), already multiplied by ``scale`` = weight / sigma (N, C);
    ``t``, ``n_valid``: the grid; ``substeps``, ``has_v1`` static. ``fwd``, ``rev``: the
    within-block cumulative products of the transitions of the recurrence of J_z and of
    its transpose (`_block_products`).
    """

    Phi: jnp.ndarray
    Gam: jnp.ndarray
    Cy: jnp.ndarray
    Cz: jnp.ndarray
    Cd: jnp.ndarray
    t: jnp.ndarray
    n_valid: jnp.ndarray
    substeps: int = eqx.field(static=True)
    has_v1: bool = eqx.field(static=True)
    fwd: jnp.ndarray | None = None
    rev: jnp.ndarray | None = None


def _block_length(steps: int) -> int:
    return max(1, math.ceil(math.sqrt(steps)))


def _block_products(M):
    """C (nb, L, 4, 4), C[j, i] = M[jL + i] ... M[jL] (the within-block cumulative
    products of the steps' transitions ``M`` (S, 4, 4); L = `_block_length`, the last block
    padded with identities)."""
    S = M.shape[0]
    L = _block_length(S)
    nb = -(-S // L)
    eye = jnp.broadcast_to(jnp.eye(4, dtype=M.dtype), (nb * L - S, 4, 4))
    Mb = jnp.concatenate([M, eye]).reshape(nb, L, 4, 4)

    def step(C, m):
        C = _mv(m, C)
        return C, C

    _, Cs = jax.lax.scan(
        step, jnp.broadcast_to(jnp.eye(4, dtype=M.dtype), (nb, 4, 4)), jnp.swapaxes(Mb, 0, 1)
    )
    return jnp.swapaxes(Cs, 0, 1)


def _recurrence(M, C, b, x0):
    """x_1 .. x_S (S, 4, B) of x_{k+1} = M_k x_k + b_k from ``x0`` (4, B), ``M`` (S, 4, 4)
    with its block products ``C`` (`_block_products`), ``b`` (S, 4, B): each block from
    a zero start, all blocks at once; the blocks' starts s_j by the boundary recurrence
    s_{j+1} = C[j, -1] s_j + (block j's end from zero); then x = C s_j + the zero-start
    part."""
    S, B = M.shape[0], b.shape[-1]
    nb, L = C.shape[:2]
    pad = nb * L - S
    Mb = jnp.concatenate([M, jnp.broadcast_to(jnp.eye(4, dtype=M.dtype), (pad, 4, 4))])
    bb = jnp.concatenate([b, jnp.zeros((pad, 4, B), b.dtype)])
    Mb, bb = Mb.reshape(nb, L, 4, 4), bb.reshape(nb, L, 4, B)

    def local(e, xs):
        m, bi = xs
        e = _mv(m, e) + bi
        return e, e

    zero = jnp.zeros((nb, 4, B), b.dtype)
    _, E = jax.lax.scan(local, zero, (jnp.swapaxes(Mb, 0, 1), jnp.swapaxes(bb, 0, 1)))
    E = jnp.swapaxes(E, 0, 1)  # (nb, L, 4, B)

    def boundary(s, xs):
        T, e = xs
        return _mv(T, s) + e, s

    _, starts = jax.lax.scan(boundary, x0, (C[:, -1], E[:, -1]))
    X = _mv(C, starts[:, None]) + E
    # materialised once: fused into its consumers, each of them would recompute it
    return jax.lax.optimization_barrier(X.reshape(nb * L, 4, B)[:S])


def _reverse_transitions(Phi):
    """The transitions of J_z^T's recurrence in its own order: Phi_{N-2}^T .. Phi_0^T."""
    return jnp.swapaxes(Phi[::-1], -1, -2)


def _weight(prob: Problem, k: int):
    lg = prob.logs[k]
    return lg.weight * (jnp.arange(lg.t.shape[0]) < prob.cutoff[k])


@filter_jit
def tangent(prob: Problem, u, k: int) -> Tangent:
    """The `Tangent` of log ``k`` of ``prob`` (driven by its z, spline ground, RK4) at ``u``."""
    lg = prob.logs[k]
    car, per = prob.unpack(u)
    dy0, _ = per[k]
    nv = prob.n_valid[k]
    zst, zs = stage_inputs(lg.t, lg.z, nv, None, prob.substeps)
    ys, _ = simulate_on_grid(car, dy0, lg.t, lg.z, nv, None, prob.substeps, "rk4")
    step = lambda y, h, zrow: rk4_interval(car, y, h, zrow, prob.substeps)
    Phi, Gam = jax.vmap(jax.jacfwd(step, argnums=(0, 2)))(ys[:-1], jnp.diff(lg.t), zst)
    has_v1 = "v1" in lg.channels
    zd = ground_velocity(lg.t, lg.z, nv, None) if has_v1 else jnp.zeros_like(zs)

    def out(y, z, d):
        return model_channels(car, y[0], y[1], y[2], y[3], z, lg.channels, zdot=d)

    Cy, Cz, Cd = jax.vmap(jax.jacfwd(out, argnums=(0, 1, 2)))(ys, zs, zd)
    scale = _weight(prob, k)[:, None] / lg.sigma[None, :]
    return Tangent(
        fwd=_block_products(Phi),
        rev=_block_products(_reverse_transitions(Phi)),
        Phi=Phi,
        Gam=Gam,
        Cy=Cy * scale[..., None],
        Cz=Cz * scale,
        Cd=Cd * scale,
        t=lg.t,
        n_valid=nv,
        substeps=prob.substeps,
        has_v1=has_v1,
    )


def _fwd(tan: Tangent):
    return _block_products(tan.Phi) if tan.fwd is None else tan.fwd


def _rev(tan: Tangent):
    return _block_products(_reverse_transitions(tan.Phi)) if tan.rev is None else tan.rev


def _mv(M, X):
    """M @ X for stacks of tiny matrices M (..., I, K) and X (..., K, B), as K broadcast
    products added in turn: elementwise work that XLA fuses (its CPU dot is slow for
    4 x 4 blocks, and a product-and-reduce over K ran 3x slower inside the scans)."""
    out = M[..., :, 0, None] * X[..., None, 0, :]
    for k in range(1, M.shape[-1]):
        out = out + M[..., :, k, None] * X[..., None, k, :]
    return out


def _ground_maps(tan: Tangent, V):
    """The linear ground maps of ``V`` (B, N): values at the stage times (B, N-1, K+1) and
    the ground velocity at the samples (B, N) (zeros without a v1 channel)."""
    st = jax.vmap(lambda v: stage_inputs(tan.t, v, tan.n_valid, None, tan.substeps)[0])(V)
    if not tan.has_v1:
        return st, jnp.zeros_like(V)
    return st, jax.vmap(lambda v: ground_velocity(tan.t, v, tan.n_valid, None))(V)


def _ground_maps_transpose(tan: Tangent, vst_bar, vd_bar):
    """The transpose of `_ground_maps`: V_bar (B, N) for cotangents ``vst_bar`` (B, N-1,
    K+1) of the stage values and ``vd_bar`` (B, N) of the ground velocity. The stage
    values' part by hand (`values_at_fractions_transpose`), the spline's solve and the
    ground velocity by JAX's transposes."""
    zero = jnp.zeros(vd_bar.shape, vd_bar.dtype)
    z_bar, m_bar = values_at_fractions_transpose(tan.t, stage_fractions(tan.substeps), vst_bar)

    def second_derivatives(V):
        return jax.vmap(lambda v: natural_spline_second_derivatives(tan.t, v, tan.n_valid))(V)

    (Vb,) = jax.linear_transpose(second_derivatives, zero)(m_bar)
    Vb = Vb + z_bar
    if tan.has_v1:
        (vb,) = jax.linear_transpose(lambda V: _ground_maps(tan, V)[1], zero)(vd_bar)
        Vb = Vb + vb
    return Vb


def jz_batch(tan: Tangent, V):
    """J_z V (B, N, C) for changes ``V`` (B, N) [m] of the ground height at the samples:
    the change of the weighted residuals (the start at rest on z(t0) moves with V[:, 0])."""
    vst, vd = _ground_maps(tan, V)
    inp = _mv(tan.Gam, jnp.moveaxis(vst, 0, -1))  # (N-1, 4, B)
    z0 = jnp.zeros_like(V[:, 0])
    dy0 = jnp.stack([V[:, 0], V[:, 0], z0, z0])  # (4, B)

    dys = jnp.concatenate([dy0[None], _recurrence(tan.Phi, _fwd(tan), inp, dy0)])  # (N, 4, B)
    out = jnp.moveaxis(_mv(tan.Cy, dys), -1, 0)
    return out + tan.Cz[None] * V[:, :, None] + tan.Cd[None] * vd[:, :, None]


def jzt_batch(tan: Tangent, W):
    """J_z^T W (B, N) for weighted-residual cotangents ``W`` (B, N, C): the transpose of
    `jz_batch` (a reverse scan with the transposed transitions)."""
    lam = _mv(jnp.swapaxes(tan.Cy, -1, -2), jnp.moveaxis(W, 0, -1))  # states' cotangents (N,4,B)

    # a_n = lam_n + Phi_n^T a_{n+1}, a_{N-1} = lam_{N-1}: a recurrence from n = N-1 down
    A = _recurrence(_reverse_transitions(tan.Phi), _rev(tan), lam[-2::-1], lam[-1])[::-1]
    inp_bar = jnp.concatenate([A[1:], lam[-1:]])  # a_1 .. a_{N-1}: (N-1, 4, B)
    a0 = A[0]
    vst_bar = jnp.moveaxis(_mv(jnp.swapaxes(tan.Gam, -1, -2), inp_bar), -1, 0)
    Vb = _ground_maps_transpose(tan, vst_bar, jnp.sum(tan.Cd[None] * W, axis=2))
    Vb = Vb + jnp.sum(tan.Cz[None] * W, axis=2)
    return Vb.at[:, 0].add(a0[0] + a0[1])


def jz_product(tan: Tangent, v):
    """J_z v (N, C) for one change ``v`` (N,) of the ground height (`jz_batch`)."""
    return jz_batch(tan, v[None])[0]


def jzt_product(tan: Tangent, w):
    """J_z^T w (N,) for one cotangent ``w`` (N, C) (`jzt_batch`)."""
    return jzt_batch(tan, w[None])[0]


def _symbol(tan: Tangent, sigma_z, size: int):
    """The circulant approximation of D = sigma_z^2 J_z^T J_z + I on ``size`` points
    (rfft frequencies): 1 + sigma_z^2 sum_c |FFT of one column of J_z|^2, the column of a
    sample near the start (its response has the whole log to decay)."""
    n = tan.t.shape[0]
    k0 = min(32, n // 4)
    col = jz_product(tan, jnp.zeros(n).at[k0].set(1.0))
    spec = jnp.fft.rfft(col, n=size, axis=0)
    return 1.0 + sigma_z**2 * jnp.sum(jnp.abs(spec) ** 2, axis=1)


def _fft_size(n: int) -> int:
    return 1 << int(np.ceil(np.log2(2 * n)))


def _pcg(Dv, prec, R, X0, tol, maxiter, bnorm):
    """Batched preconditioned conjugate gradients for D X = R (rows independent), each row
    to a residual norm ``tol * bnorm``."""
    dot = lambda a, b: jnp.sum(a * b, axis=1)
    r = R - Dv(X0)
    zv = prec(r)
    state = (X0, r, zv, dot(r, zv), 0)

    def cond(st):
        _, r, _, _, it = st
        return (it < maxiter) & jnp.any(jnp.sqrt(dot(r, r)) > tol * bnorm)

    def body(st):
        x, r, p, rz, it = st
        Dp = Dv(p)
        pDp = dot(p, Dp)
        alpha = jnp.where(pDp > 0, rz / jnp.where(pDp > 0, pDp, 1.0), 0.0)
        x = x + alpha[:, None] * p
        r = r - alpha[:, None] * Dp
        zn = prec(r)
        rzn = dot(r, zn)
        beta = jnp.where(rz > 0, rzn / jnp.where(rz > 0, rz, 1.0), 0.0)
        return x, r, zn + beta[:, None] * p, rzn, it + 1

    x, r, _, _, it = jax.lax.while_loop(cond, body, state)
    return x, r, it


@filter_jit
def profile_solve(tan: Tangent, sigma_z, W, add, X0, tol=CG_TOL, maxiter=CG_MAXITER):
    """The profile block's solves of one log: the right-hand sides R = sigma_z J_z^T W +
    ``add`` for cotangents ``W`` (B, N, C) (e.g. the Jacobian's columns and the residuals),
    and X = D^-1 R, D = sigma_z^2 J_z^T J_z + I, by batched preconditioned conjugate
    gradients from ``X0`` (B, N), each row to a relative residual ``tol`` (a number or one
    per row); the
    preconditioner is D's circulant approximation (`_symbol`). Returns (R, X, iterations,
    diag, res), ``diag`` = sigma_z^2 |J_z e_k|^2 for a sample k near the start (the typical
    diagonal of D - I: sigma_z^2 trace(J_z^T J_z) ~ N diag), ``res`` = R - D X (the CG
    residual, for estimates second order in the solves' error)."""
    n = tan.t.shape[0]
    size = _fft_size(n)
    sym = _symbol(tan, sigma_z, size)
    p = sym - 1.0
    diag = (p[0] + 2.0 * jnp.sum(p[1:-1]) + p[-1]) / size  # Parseval
    R = sigma_z * jzt_batch(tan, W) + add
    bnorm = jnp.sqrt(jnp.sum(R**2, axis=1)) + 1e-300

    def Dv(X):
        return sigma_z**2 * jzt_batch(tan, jz_batch(tan, X)) + X

    def prec(r):
        return jnp.fft.irfft(jnp.fft.rfft(r, n=size) / sym, n=size)[:, :n]

    X, res, it = _pcg(Dv, prec, R, X0, tol, maxiter, bnorm)
    return R, X, it, diag, res


def profile_logs(prob: Problem) -> list[int]:
    """Indices of the logs whose profile is estimated: driven by their measured z
    (no known road) with sigma_z > 0."""
    return [
        k
        for k, lg in enumerate(prob.logs)
        if prob.roads[k] is None and float(lg.sigma_z) > 0 and prob.ground == "spline"
    ]


def with_profile(prob: Problem, zetas: dict) -> Problem:
    """``prob`` with the ground height of the logs in ``zetas`` ({log index: zeta (N,)})
    replaced (the model is then driven by the estimated profile)."""
    logs = list(prob.logs)
    for k, z in zetas.items():
        logs[k] = dataclasses.replace(logs[k], z=to_device(z, float))
    return dataclasses.replace(prob, logs=tuple(logs))


def _log_rows(prob: Problem) -> list[slice]:
    rows, i = [], 0
    for lg in prob.logs:
        m = lg.n_samples * len(lg.channels)
        rows.append(slice(i, i + m))
        i += m
    return rows


@dataclasses.dataclass
class SchurTerms:
    """The reduced Gauss-Newton system at one point: ``S`` (P x P) = A - sum B D^-1 B^T
    in u; ``g`` the reduced gradient g_u - sum B D^-1 g_s; per profile log the solves
    ``XB`` (P, N) = D^-1 B^T and ``Xg`` (N,) = D^-1 g_s; ``cg_iterations`` (most over the
    logs); the `Tangent` and B^T (N, P) per log (for `shift_joint`); ``z_trace`` ~
    sigma_z^2 trace(J_z^T J_z), summed over the logs (from the preconditioner's column);
    ``r``, ``J``: the residuals and Jacobian they were formed from."""

    S: np.ndarray
    g: np.ndarray
    XB: dict
    Xg: dict
    cg_iterations: int
    tangents: dict
    Bt: dict
    z_trace: float = 0.0
    r: np.ndarray | None = None
    J: np.ndarray | None = None


def schur_terms(prob: Problem, u, r, J, s: dict, warm: dict | None = None) -> SchurTerms:
    """`SchurTerms` of the joint problem at (``u``, profile z_m + sigma_z ``s``), where
    ``prob`` is driven by that profile and ``r``, ``J`` are its residuals and Jacobian."""
    P = J.shape[1]
    S = J.T @ J
    g = J.T @ r
    XB, Xg, tans, Bts, its, trace = {}, {}, {}, {}, 0, 0.0
    rows = _log_rows(prob)
    for k in s:
        lg = prob.logs[k]
        N, C = lg.n_samples, len(lg.channels)
        sz = lg.sigma_z
        tan = tangent(prob, to_device(u, float), k)
        W = np.concatenate([J[rows[k]].T, r[rows[k]][None]]).reshape(P + 1, N, C)
        add = np.zeros((P + 1, N))
        add[P] = s[k]
        X0 = np.zeros((P + 1, N)) if warm is None or k not in warm else warm[k]
        tol = to_device(np.r_[np.full(P, CG_TOL), CG_TOL_STEP])
        out = profile_solve(tan, sz, to_device(W, float), to_device(add), to_device(X0, float), tol)
        R, X, it, dg, res = (np.asarray(a) for a in out)
        # R^T D^-1 R to second order in the error of X: R X^T + X res^T (res = R - D X)
        M = R @ X.T + X @ res.T
        M = 0.5 * (M + M.T)
        Bt = R[:P]
        its = max(its, int(it))
        trace += N * float(dg)
        XB[k], Xg[k], tans[k], Bts[k] = X[:P], X[P], tan, Bt
        S = S - M[:P, :P]
        g = g - M[:P, P]
    S = 0.5 * (S + S.T)
    return SchurTerms(
        S=S, g=g, XB=XB, Xg=Xg, cg_iterations=its, tangents=tans, Bt=Bts, z_trace=trace, r=r, J=J
    )


def joint_information(prob: Problem, u, r, J) -> SchurTerms:
    """The Fisher information of the joint model (parameters with the profile
    marginalised), S, at ``u`` with the measured profile (s = 0): its inverse is the joint
    Cramér-Rao bound (in u)."""
    s = {k: np.zeros(prob.logs[k].n_samples) for k in profile_logs(prob)}
    return schur_terms(prob, u, r, J, s)


def _solve_sym(M, b):
    d = np.sqrt(np.maximum(np.diag(M), 1e-300))
    return np.linalg.solve(M / np.outer(d, d), b / d) / d


def inverse_information(S) -> np.ndarray:
    """S^-1 (symmetric positive semi-definite S; pseudo-inverse after normalising)."""
    d = np.sqrt(np.maximum(np.diag(S), 1e-300))
    w, V = np.linalg.eigh(S / np.outer(d, d))
    tol = max(w.max(), 0) * 1e-15 * len(w)
    winv = np.where(w > tol, 1.0 / np.where(w > tol, w, 1.0), 0.0)
    return (V * winv) @ V.T / np.outer(d, d)


def _joint_loss(prob: Problem, u, s: dict, zm: dict):
    """(joint loss, (r, J)) at (``u``, profile z_m + sigma_z ``s``): the residuals with
    their Jacobian (the program of the plain fit; an accepted trial point's serve the
    next iteration)."""
    pz = with_profile(prob, {k: zm[k] + float(prob.logs[k].sigma_z) * s[k] for k in s})
    r, J = evaluate(u, pz)
    return float(r @ r) + sum(float(v @ v) for v in s.values()), (r, J)


def eiv_solve(prob: Problem, u, *, steps: int = 30, callback=None, it0: int = 0, first=None):
    """The errors-in-variables fit from ``u`` (a plain fit's optimum of ``prob``, which is
    driven by the measured z): Levenberg-Marquardt on the Schur-reduced system (damping on
    the parameter block; the profile step follows from it without new solves, so a
    rejected step costs one residual evaluation). Stops when no parameter moves by more
    than `STEP_TOL` of its joint bound. Returns a dict {u, s (per profile log), zeta,
    problem (driven by zeta), r, J, terms (`SchurTerms` at the optimum, or at the last
    iterate when that moved u by < `STEP_TOL` bounds), iterations, converged,
    cg_iterations, moves (per step the largest parameter move in joint bounds)}.
    ``first``: the `SchurTerms` at ``u`` with the measured profile if already known
    (`stage_uncertainty` computes them)."""
    ks = profile_logs(prob)
    zm = {k: np.asarray(prob.logs[k].z) for k in ks}
    s = {k: np.zeros(prob.logs[k].n_samples) for k in ks}
    u = np.asarray(u, dtype=float)
    lam, converged, it, warm, cg, moves = 0.0, False, 0, None, 0, []
    nu = n_used(prob)
    rj = (first.r, first.J) if first is not None and first.r is not None else evaluate(u, prob)
    for it in range(1, steps + 1):
        pz = with_profile(prob, {k: zm[k] + float(prob.logs[k].sigma_z) * s[k] for k in ks})
        r, J = rj
        loss = float(r @ r) + sum(float(v @ v) for v in s.values())
        if it == 1 and first is not None:
            st = first
        else:
            st = schur_terms(pz, u, r, J, s, warm)
        cg = max(cg, st.cg_iterations)
        warm = {k: np.concatenate([st.XB[k], st.Xg[k][None]]) for k in ks}
        se = np.sqrt(np.maximum(np.diag(inverse_information(st.S)), 1e-300))
        accepted = False
        for _ in range(12):
            du = -_solve_sym(st.S + lam * np.diag(np.diag(st.S)), st.g)
            ds = {k: -(st.Xg[k] + du @ st.XB[k]) for k in ks}
            sn = {k: s[k] + ds[k] for k in ks}
            lossn, rjn = _joint_loss(prob, u + du, sn, zm)
            if np.isfinite(lossn) and lossn <= loss * (1 + 1e-12):
                accepted = True
                break
            lam = max(10.0 * lam, 1e-4)
        if not accepted:
            break
        u, s, rj = u + du, sn, rjn
        lam = lam / 10.0 if lam > 1e-6 else 0.0
        if callback is not None:
            callback(it0 + it, lossn / nu)
        moves.append(float(np.max(np.abs(du[: prob.n_params]) / se[: prob.n_params])))
        if moves[-1] < STEP_TOL:
            converged = True
            break
    zeta = {k: zm[k] + float(prob.logs[k].sigma_z) * s[k] for k in ks}
    pz = with_profile(prob, zeta)
    r, J = rj
    if not converged:  # else the last step moved u by < STEP_TOL bounds: keep its terms
        st = schur_terms(pz, u, r, J, s, warm)
    return {
        "u": u,
        "s": s,
        "zeta": zeta,
        "problem": pz,
        "r": r,
        "J": J,
        "terms": st,
        "iterations": it,
        "converged": converged,
        "cg_iterations": max(cg, st.cg_iterations),
        "moves": moves,
    }


@filter_jit
def sigma_jzt(tan: Tangent, sigma_z, w):
    """sigma_z J_z^T w (N,) for one cotangent ``w`` (N, C) (compiled)."""
    return sigma_z * jzt_product(tan, w)


def shift_joint(prob: Problem, terms: SchurTerms, J, delta, cov_u):
    """The move of the joint estimate (in u) caused by a perturbation ``delta`` of the
    weighted output residuals (e.g. the fit model's own error), to first order:
    -S^-1 (J^T delta - sum_k B_k D_k^-1 sigma_z J_z,k^T delta_k), with ``cov_u`` = S^-1 and
    the tangents and solves D^-1 B^T of ``terms`` (one transposed tangent scan per log)."""
    g = J.T @ delta
    rows = _log_rows(prob)
    for k, tan in terms.tangents.items():
        lg = prob.logs[k]
        N, C = lg.n_samples, len(lg.channels)
        w = sigma_jzt(tan, lg.sigma_z, to_device(np.asarray(delta[rows[k]]).reshape(N, C), float))
        # B D^-1 w = (D^-1 B^T)^T w: the solves XB of `schur_terms`, no new one
        g = g - terms.XB[k] @ np.asarray(w)
    return -cov_u @ g


def _physical(prob: Problem, u, cov_u):
    """The parameter block of a covariance in u, in SI units squared."""
    P = prob.n_params
    car, _ = prob.unpack(to_device(u, float))
    D = np.asarray(prob.transform.scales(car))
    return cov_u[:P, :P] * np.outer(D, D)


def stage_uncertainty(u, prob: Problem, *, z_noise: bool = True, rj=None) -> dict:
    """The uncertainty summary of a plain-fit stage inside an EIV fit (the
    `qcar_jax.identify._uncertainty.fit_uncertainty` keys the fit's stages read): ``cov_u``
    the joint bound S^-1 at the measured profile, ``expected_loss`` the plain fit's loss
    expected at the truth (1 + sigma_z^2 trace(J_z J_z^T) / n, from `SchurTerms.z_trace`)."""
    r, J = evaluate(u, prob) if rj is None else rj
    terms = joint_information(prob, u, r, J)
    cov_u = inverse_information(terms.S)
    nu = n_used(prob)
    extra = terms.z_trace if z_noise else 0.0
    cov = _physical(prob, u, cov_u)
    return {
        "cov": cov,
        "cov_cramer_rao": _physical(prob, u, inverse_information(J.T @ J)),
        "cov_model": np.zeros_like(cov),
        "cov_u": cov_u,
        "hessian": J.T @ J,
        "expected_loss": (nu + extra) / nu,
        "warnings": [],
        "terms": terms,
        "u": np.asarray(u, dtype=float),
    }


def eiv_uncertainty(sol: dict, identifiability) -> dict:
    """Covariances at the joint optimum ``sol`` of `eiv_solve`: ``cov`` = the joint bound
    S^-1 plus the fit model's own error (RK4 and the ground interpolation, estimated as for
    plain fits against the reference model driven by the same estimated profile, and moved
    through the joint estimator, `shift_joint`) in quadrature; ``cov_joint`` (the bound),
    ``cov_cramer_rao`` (z exact), ``cov_model``, ``cov_u``, ``hessian`` (S), ``warnings``
    (from ``identifiability(transform, car, cov, S normalised)``), ``expected_loss`` (1: the
    joint loss per measured value at the optimum)."""
    prob, u, r, J, terms = sol["problem"], sol["u"], sol["r"], sol["J"], sol["terms"]
    cov_joint_u = inverse_information(terms.S)
    ref = dataclasses.replace(prob, substeps=2 * prob.substeps, ground="local6")
    delta = r - np.asarray(residuals_jit(to_device(u, float), ref))
    du = np.zeros(len(u))
    if np.all(np.isfinite(delta)):
        du = shift_joint(prob, terms, J, delta, cov_joint_u)
    cov_u = cov_joint_u + np.outer(du, du)
    P = prob.n_params
    car, _ = prob.unpack(jnp.asarray(u))
    cov = _physical(prob, u, cov_u)
    d = np.sqrt(np.maximum(np.diag(terms.S), 1e-300))
    Sn = terms.S / np.outer(d, d)
    D = np.asarray(prob.transform.scales(car))
    return {
        "cov": cov,
        "cov_joint": _physical(prob, u, cov_joint_u),
        "cov_cramer_rao": _physical(prob, u, inverse_information(J.T @ J)),
        "cov_model": np.outer(du[:P] * D, du[:P] * D),
        "cov_u": cov_u,
        "hessian": terms.S,
        "expected_loss": 1.0,
        "warnings": identifiability(prob.transform, car, cov, Sn[:P, :P]),
    }
