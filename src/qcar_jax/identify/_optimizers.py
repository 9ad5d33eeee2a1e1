"""The fit's optimizers over the unknowns of a `Problem`.

``"lm"``: the built-in Levenberg-Marquardt (`qcar_jax.identify._lm`) in a host
loop; ``"lbfgs"``: ``optax.lbfgs`` with its zoom line search on 0.5 |r|^2, the
whole loop one compiled ``lax.while_loop`` (`lbfgs_solve`), in unknowns
preconditioned by the Gauss-Newton matrix at the start; any optimistix
least-squares solver (e.g. ``optx.LevenbergMarquardt``, ``optx.GaussNewton``) on
the residual vector, in one compiled call; any ``optax.GradientTransformation``
(``"adam"``: `default_adam`) on the loss, the mean squared weighted residual.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import QcarInputError
from ._lm import lm_host
from ._problem import Problem, evaluate, n_used, residuals, residuals_and_jacobian

OPTIMIZER_NAMES = ("lm", "lbfgs", "adam")
"""The optimizers named by a string."""


def default_adam(steps: int):
    """The default optax transformation: Adam on the unconstrained parameters
    (log k1, k2, c2; scaled mu1) with a 5 % linear warm-up to 0.05 and a cosine
    decay to 1e-6 over ``steps``, gradient clipped to norm 1e3."""
    import optax  # here, not at import (77 ms): the default LM fit runs without it

    sched = optax.warmup_cosine_decay_schedule(
        init_value=1e-3,
        peak_value=0.05,
        warmup_steps=max(1, steps // 20),
        decay_steps=max(2, steps),
        end_value=1e-6,
    )
    return optax.chain(optax.clip_by_global_norm(1e3), optax.adam(sched))


def is_optax(opt) -> bool:
    """True for ``"adam"`` and any ``optax.GradientTransformation``."""
    if isinstance(opt, str):
        return opt == "adam"
    import optax  # a caller's transformation: optax is imported already

    return isinstance(opt, optax.GradientTransformation)


def optimizer_name(opt) -> str:
    """The optimizer's name for the result (``"lm"``, ``"adam"`` or the class
    name); `QcarInputError` for an unknown string."""
    if isinstance(opt, str):
        if opt not in OPTIMIZER_NAMES:
            raise QcarInputError(
                f"optimizer {opt!r}: use 'lm', 'lbfgs', 'adam', an optax "
                "GradientTransformation or an optimistix least-squares solver"
            )
        return opt
    return type(opt).__name__


@eqx.filter_jit
def optx_solve(u0, prob: Problem, solver, max_steps: int):
    """An optimistix least-squares solve of the residuals from ``u0``: (u,
    successful, steps)."""
    import optimistix as optx  # here, not at import: only these solvers need it

    sol = optx.least_squares(
        residuals, solver, u0, args=prob, max_steps=max_steps, throw=False, options={"jac": "fwd"}
    )
    return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]


def run_least_squares(optimizer, u, prob: Problem, steps, xtol, ftol, callback, it0, on_iterate):
    """Least-squares optimizer: built-in LM in a host loop (``"lm"``), compiled
    L-BFGS (``"lbfgs"``, `run_lbfgs`), or an optimistix solver. Returns (u,
    iterations, converged)."""
    if optimizer == "lbfgs":
        return run_lbfgs(u, prob, steps, xtol, ftol, callback, it0, on_iterate)
    if not isinstance(optimizer, str):
        import optimistix as optx  # here, not at import (0.2 s): LM and L-BFGS run without it

        if not isinstance(optimizer, optx.AbstractLeastSquaresSolver):
            raise QcarInputError(f"unsupported optimizer {optimizer!r}")
        u_new, ok, n = optx_solve(jnp.asarray(u), prob, optimizer, steps)
        u_new, n = report_compiled_run(u_new, n, prob, callback, it0, on_iterate)
        return u_new, n, bool(ok)
    u, _, _, it, conv = lm_host(
        u,
        lambda v: evaluate(v, prob),
        steps,
        n_used=n_used(prob),
        xtol=xtol,
        ftol=ftol,
        callback=callback,
        it0=it0,
        on_iterate=on_iterate,
    )
    return u, it, conv


def run_optax(tx, u, prob: Problem, steps, callback, it0, on_iterate):
    """Any optax transformation on the loss (mean squared weighted residual);
    the gradient is 2 J^T r / n from the forward-mode Jacobian. Keeps the best
    iterate. Returns (u, steps, converged)."""
    n = n_used(prob)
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
# L-BFGS (optax), the whole loop compiled
# ---------------------------------------------------------------------------

LBFGS_MEMORY = 10
"""Pairs (s, y) kept by L-BFGS."""
LBFGS_LINESEARCH_STEPS = 30
"""Most trial points of one zoom line search."""
BAD_LOSS = 1e100
"""The loss of a trial point whose simulation is not finite (its gradient: 0)."""


def gn_loss(u, prob: Problem):
    """0.5 |r(u)|^2 whose derivative is J^T r from the forward-mode Jacobian
    (a ``jax.custom_jvp``: one `residuals_and_jacobian` per gradient, ~8x
    cheaper than reverse mode through the integrator on the 20 s chirp);
    `BAD_LOSS` with a zero gradient where the simulation is not finite."""

    @jax.custom_jvp
    def f(v):
        r = residuals(v, prob)
        val = 0.5 * (r @ r)
        return jnp.where(jnp.isfinite(val), val, BAD_LOSS)

    @f.defjvp
    def f_jvp(primals, tangents):
        (v,), (dv,) = primals, tangents
        r, J = residuals_and_jacobian(v, prob)
        val, g = 0.5 * (r @ r), J.T @ r
        ok = jnp.isfinite(val) & jnp.all(jnp.isfinite(g))
        return jnp.where(ok, val, BAD_LOSS), jnp.where(ok, g, 0.0) @ dv

    return f(u)


def lbfgs_preconditioner(J):
    """``T`` with u = u_k + T v: the inverse of the Cholesky factor R (R^T R =
    J^T J, a tiny ridge added) of the Gauss-Newton matrix at u_k, so that the
    Hessian of 0.5 |r|^2 in v is about the identity and |v - v*| counts Cramér-Rao
    standard errors (the diagonal scaling where the Cholesky fails; the
    identity where J is not finite). Traceable."""
    P = J.shape[1]
    eye = jnp.eye(P, dtype=J.dtype)
    A = J.T @ J
    d = jnp.maximum(jnp.diag(A), 1e-300)
    L = jnp.linalg.cholesky(A + 1e-12 * jnp.max(d) * eye)
    T = jax.scipy.linalg.solve_triangular(L.T, eye, lower=False)
    T = jnp.where(jnp.all(jnp.isfinite(T)), T, jnp.diag(1.0 / jnp.sqrt(d)))
    return jnp.where(jnp.all(jnp.isfinite(T)), T, eye)


def _lbfgs_inner(u0, T, prob: Problem, max_steps, gtol, ftol):
    """L-BFGS in v (u = u0 + T v) from v = 0 for at most ``max_steps`` iterations,
    or until an iteration lowers the loss by more than `LBFGS_STALE` of itself:
    (u, iterations, converged, not finite)."""
    import optax  # here, not at import (see `default_adam`)

    loss_v = lambda v: gn_loss(u0 + T @ v, prob)
    opt = optax.lbfgs(
        memory_size=LBFGS_MEMORY,
        # the Hessian in v is about the identity: no secant rescaling (and the
        # first step is the Gauss-Newton step, not a unit step)
        scale_init_precond=False,
        linesearch=optax.scale_by_zoom_linesearch(LBFGS_LINESEARCH_STEPS),
    )
    value_and_grad = optax.value_and_grad_from_state(loss_v)
    get = optax.tree_utils.tree_get

    def step(carry):
        v, state, *_ = carry
        f, g = value_and_grad(v, state=state)
        upd, state = opt.update(g, state, v, value=f, grad=g, value_fn=loss_v)
        f_new, g_new = get(state, "value"), get(state, "grad")
        dec = f - f_new
        conv = (jnp.sqrt(g_new @ g_new) <= gtol) | ((dec >= 0) & (dec <= ftol * jnp.abs(f_new)))
        stale = dec > LBFGS_STALE * f  # far from the optimum: precondition afresh
        return optax.apply_updates(v, upd), state, conv, ~(f_new < BAD_LOSS), stale

    def cond(carry):
        _, state, conv, bad, stale = carry
        return (get(state, "count") < max_steps) & ~conv & ~bad & ~stale

    v0 = jnp.zeros_like(u0)
    false = jnp.asarray(False)
    v, state, conv, bad, _ = jax.lax.while_loop(cond, step, (v0, opt.init(v0)) + (false,) * 3)
    return u0 + T @ v, get(state, "count"), conv, bad


@eqx.filter_jit
def lbfgs_solve(u0, prob: Problem, max_steps, gtol, ftol, restart):
    """L-BFGS (``optax.lbfgs``, zoom line search) on `gn_loss` from ``u0``, as one
    compiled loop: at the start, after an iteration that lowered the loss by
    more than `LBFGS_STALE` of itself (far from the optimum, where the Gauss-Newton
    model changes fast) and every ``restart`` iterations, the unknowns are
    preconditioned afresh by the Gauss-Newton matrix there
    (`lbfgs_preconditioner`; the first step after it is the Gauss-Newton step,
    line-searched) and the L-BFGS memory cleared. Stops when |grad_v| <=
    ``gtol``, the loss decreases by <= ``ftol`` x loss in an iteration, the loss
    is not finite, or after ``max_steps`` iterations. Returns (u, iterations,
    converged)."""

    def outer(carry):
        u, it, _, _ = carry
        _, J = residuals_and_jacobian(u, prob)
        T = lbfgs_preconditioner(J)
        u, n, conv, bad = _lbfgs_inner(u, T, prob, jnp.minimum(restart, max_steps - it), gtol, ftol)
        return u, it + n, conv, bad

    def cond(carry):
        _, it, conv, bad = carry
        return (it < max_steps) & ~conv & ~bad

    init = (u0, jnp.asarray(0), jnp.asarray(False), jnp.asarray(False))
    u, it, conv, _ = jax.lax.while_loop(cond, outer, init)
    return u, it, conv


LBFGS_RESTART = 10
"""Most iterations between fresh Gauss-Newton preconditioners of `lbfgs_solve`."""
LBFGS_STALE = 0.5
"""`lbfgs_solve` preconditions afresh after an iteration that lowered the loss by
more than this fraction of itself."""


def lbfgs_gtol(xtol: float) -> float:
    """The gradient-norm stop of `lbfgs_solve` (in Cramér-Rao standard errors)
    for the fit's step tolerance ``xtol``: 100 sqrt(xtol) within [1e-4, 0.1]
    (1e-3 for the final fit's 1e-10, 0.1 for continuation stages)."""
    return float(min(0.1, max(1e-4, 100.0 * np.sqrt(max(xtol, 0.0)))))


def run_lbfgs(u, prob: Problem, steps, xtol, ftol, callback, it0, on_iterate, restart=None):
    """``"lbfgs"``: `lbfgs_solve` from ``u`` (restarts every ``restart``, default
    `LBFGS_RESTART`, iterations); compiled as a whole, so ``callback`` and
    ``on_iterate`` are called once, at the end. Returns (u, iterations,
    converged)."""
    restart = LBFGS_RESTART if restart is None else int(restart)
    u_new, n, conv = lbfgs_solve(
        jnp.asarray(u, dtype=float),
        prob,
        # arrays, not static: one compilation for every stage and tolerance
        jnp.asarray(int(steps)),
        jnp.asarray(lbfgs_gtol(xtol)),
        jnp.asarray(float(ftol)),
        jnp.asarray(restart),
    )
    u_new, n = report_compiled_run(u_new, n, prob, callback, it0, on_iterate)
    return u_new, n, bool(conv)


def report_compiled_run(u_new, n, prob, callback, it0: int, on_iterate):
    """After a run compiled as one program (Optimistix, L-BFGS): (u, iterations) on the
    host, the progress callback with the final loss per used residual, and the iterate hook
    (checkpoints), as the host loop reports each of its iterations."""
    u_new, n = np.asarray(u_new), int(n)
    if callback is not None:
        r, _ = evaluate(u_new, prob)
        callback(it0 + n, float(r @ r) / n_used(prob))
    if on_iterate is not None:
        on_iterate(u_new, it0 + n)
    return u_new, n
