"""The built-in Levenberg-Marquardt: one pure step, two drivers.

The update (Nielsen's damping rule, Marquardt scaling by the diagonal of
J^T J, the damped normal equations solved in the scaled variables) is written
once, as two pure JAX functions of the Gauss-Newton terms (`lm_terms`: 0.5 |r|^2,
J^T J, J^T r; P x P at most, so they compile once per number of unknowns P,
whatever the number of residuals): `lm_propose` (the trial step) and `lm_update`
(accept or reject it, update the damping, test convergence), around the
residual-and-Jacobian evaluation at the trial point; `lm_step` composes them.

- `lm_solve`: the whole solve as one ``lax.while_loop`` (vmappable; the fleet fit).
- `lm_host`: a host loop over the same two compiled functions, with the
  compiled residual-and-Jacobian evaluation between them (one per iteration,
  shared with the rest of the fit) and the terms reduced on the host, so it can
  report progress, write checkpoints and be interrupted (Ctrl-C) between
  iterations.

Convergence: an accepted step with max|delta| <= xtol (1 + max|u|) or a loss
decrease <= ftol loss, or a rejected step that small; the solve gives up when the
damping exceeds 1e16.

Why not Optimistix's ``LevenbergMarquardt`` as the one LM: on the 20 s, 1 kHz
chirp log of `experiments/bench_fit.py` (start 30 % off, rtol = atol = 1e-10,
no continuation) it reached the same optimum (to 1e-13 relative) in 29
iterations and 44 s (compiled, 2 shared CPU cores), against 6 iterations and
12 s for this one, and its loop gives no per-iteration progress or checkpoints.
It stays available as an optimizer (``optimizer=optx.LevenbergMarquardt(...)``,
`qcar_jax.identify._optimizers`).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._arrays import is_concrete, to_device
from .._executables import jit

LAM0 = 1e-3
"""Initial damping."""
LAM_MAX = 1e16
"""The solve stops (not converged) when the damping exceeds this."""


class LMState(eqx.Module):
    """State of the Levenberg-Marquardt iteration: iterate ``u`` (P,); at u the
    Gauss-Newton terms ``loss`` = 0.5 |r|^2, ``A`` = J^T J, ``g`` = J^T r; damping
    ``lam`` and its growth factor ``nu``; trial steps taken ``iteration``;
    ``accepted`` (the last trial step was), ``done`` and ``converged`` flags."""

    u: jnp.ndarray
    loss: jnp.ndarray
    A: jnp.ndarray
    g: jnp.ndarray
    lam: jnp.ndarray
    nu: jnp.ndarray
    iteration: jnp.ndarray
    done: jnp.ndarray
    converged: jnp.ndarray
    accepted: jnp.ndarray


def lm_terms(r, J, xp=jnp):
    """(0.5 |r|^2, J^T J, J^T r, J finite) for residuals ``r`` (N,) and Jacobian
    ``J`` (N, P); ``xp``: the array module (``jax.numpy`` traced, ``numpy`` on
    the host)."""
    return 0.5 * (r @ r), J.T @ J, J.T @ r, xp.all(xp.isfinite(J))


def lm_init(u, terms, lam=LAM0) -> LMState:
    """The state at ``u`` with the `lm_terms` ``terms`` there (done at once when
    the Jacobian is not finite)."""
    loss, A, g, finite = terms
    return LMState(
        u=to_device(u, float),
        loss=to_device(loss, float),
        A=to_device(A, float),
        g=to_device(g, float),
        lam=to_device(lam, float),
        nu=to_device(2.0),
        iteration=to_device(0),
        done=to_device(np.logical_not(finite)) if is_concrete(finite) else ~finite,
        converged=to_device(False),
        accepted=to_device(False),
    )


def lm_propose(state: LMState):
    """The trial step ``delta`` (the trial point is u + delta) and the decrease
    of 0.5 |r|^2 that the linear model predicts for it."""
    A, g, lam = state.A, state.g, state.lam
    dA = jnp.diag(A)
    dA = jnp.maximum(dA, 1e-12 * jnp.max(dA) + 1e-300)
    Mx = A + lam * jnp.diag(dA)
    # solve in the Marquardt-scaled variables for conditioning
    s = 1.0 / jnp.sqrt(dA)
    delta = -s * jnp.linalg.solve(Mx * s[:, None] * s[None, :], g * s)
    pred = -(g @ delta) - 0.5 * delta @ A @ delta
    return delta, pred


def lm_update(state: LMState, delta, pred, terms, xtol=1e-10, ftol=1e-13) -> LMState:
    """The next state, given the trial step ``delta`` from `lm_propose` (with its
    predicted decrease ``pred``) and the `lm_terms` at the trial point."""
    u, loss, lam, nu = state.u, state.loss, state.lam, state.nu
    lossn, An, gn, finite = terms
    actual = loss - lossn
    rho = actual / jnp.where(pred > 0, pred, 1e-300)
    ok = jnp.isfinite(lossn) & finite & (actual > 0) & (pred > 0)
    step_small = jnp.max(jnp.abs(delta)) <= xtol * (1.0 + jnp.max(jnp.abs(u)))
    f_small = actual <= ftol * loss
    converged = (ok & (step_small | f_small)) | (~ok & step_small)
    lam_ok = jnp.maximum(lam * jnp.maximum(1 / 3, 1 - (2 * rho - 1) ** 3), 1e-12)
    lam_new = jnp.where(ok, lam_ok, lam * nu)
    pick = lambda a, b: jnp.where(ok, a, b)
    return LMState(
        u=pick(u + delta, u),
        loss=pick(lossn, loss),
        A=pick(An, state.A),
        g=pick(gn, state.g),
        lam=lam_new,
        nu=jnp.where(ok, 2.0, nu * 2.0),
        iteration=state.iteration + 1,
        done=converged | (lam_new > LAM_MAX),
        converged=converged,
        accepted=ok,
    )


def lm_step(state: LMState, res_jac: Callable, xtol=1e-10, ftol=1e-13) -> LMState:
    """One trial step (accepted or not); ``res_jac(u) -> (r, J)`` traceable."""
    delta, pred = lm_propose(state)
    rn, Jn = res_jac(state.u + delta)
    return lm_update(state, delta, pred, lm_terms(rn, Jn), xtol, ftol)


def lm_solve(u0, res_jac: Callable, max_steps: int, xtol=1e-10, ftol=1e-13, lam0=LAM0):
    """The whole solve as one ``lax.while_loop`` (vmappable): at most ``max_steps``
    trial steps from ``u0``; returns the final `LMState`."""
    st = lm_init(u0, lm_terms(*res_jac(u0)), lam0)

    def cond(s):
        return (~s.done) & (s.iteration < max_steps)

    return jax.lax.while_loop(cond, lambda s: lm_step(s, res_jac, xtol, ftol), st)


_propose_jit = jit(lm_propose)  # jax.jit; kept whole on disk by the CLI
_update_jit = jit(lm_update)


def lm_host(
    u,
    res_jac: Callable,
    steps: int,
    *,
    n_used: int,
    xtol=1e-10,
    ftol=1e-13,
    lam=LAM0,
    callback=None,
    it0=0,
    on_iterate=None,
):
    """The same iteration in a host loop: at most ``steps`` trial steps from ``u``.

    ``res_jac(u) -> (r, J)``: compiled residuals and Jacobian as host arrays;
    ``n_used``: residuals counted in the loss that ``callback(iteration, loss)``
    receives after each trial step (loss = |r|^2 / n_used); ``on_iterate(u,
    iteration)`` after each accepted step (checkpoints); ``it0`` offsets the
    iteration numbers. Returns (u, r, J, iterations, converged) as host values."""
    u = np.asarray(u, dtype=float)
    r, J = res_jac(u)
    st = lm_init(u, lm_terms(r, J, np), lam)
    it = 0
    while it < steps:
        it += 1
        delta, pred = _propose_jit(st)
        un = u + np.asarray(delta)
        rn, Jn = res_jac(un)
        st = _update_jit(st, delta, pred, lm_terms(rn, Jn, np), xtol, ftol)
        if bool(st.accepted):
            u, r, J = un, rn, Jn
            if on_iterate is not None:
                on_iterate(u, it0 + it)
        if callback is not None:
            callback(it0 + it, float(r @ r) / n_used)
        if bool(st.done):
            break
    return u, r, J, it, bool(st.converged)
