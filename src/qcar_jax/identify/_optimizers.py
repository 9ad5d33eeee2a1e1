"""The fit's optimizers over the unknowns of a `Problem`.

``"lm"``: the built-in Levenberg-Marquardt (`qcar_jax.identify._lm`) in a host
loop; any optimistix least-squares solver (e.g. ``optx.LevenbergMarquardt``,
``optx.GaussNewton``) on the residual vector, in one compiled call; any
``optax.GradientTransformation`` (``"adam"``: `default_adam`) on the loss, the
mean squared weighted residual.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from .._errors import QcarInputError
from ._lm import lm_host
from ._problem import Problem, evaluate, n_used, residuals


def default_adam(steps: int):
    """The default optax transformation: Adam on the unconstrained parameters
    (log k1, k2, c2; scaled mu1) with a 5 % linear warm-up to 0.05 and a cosine
    decay to 1e-6 over ``steps``, gradient clipped to norm 1e3."""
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
    return isinstance(opt, optax.GradientTransformation)


def optimizer_name(opt) -> str:
    """The optimizer's name for the result (``"lm"``, ``"adam"`` or the class
    name); `QcarInputError` for an unknown string."""
    if isinstance(opt, str):
        if opt not in ("lm", "adam"):
            raise QcarInputError(
                f"optimizer {opt!r}: use 'lm', 'adam', an optax "
                "GradientTransformation or an optimistix least-squares solver"
            )
        return opt
    return type(opt).__name__


@eqx.filter_jit
def optx_solve(u0, prob: Problem, solver, max_steps: int):
    """An optimistix least-squares solve of the residuals from ``u0``: (u,
    successful, steps)."""
    sol = optx.least_squares(
        residuals, solver, u0, args=prob, max_steps=max_steps, throw=False, options={"jac": "fwd"}
    )
    return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]


def run_least_squares(optimizer, u, prob: Problem, steps, xtol, ftol, callback, it0, on_iterate):
    """Least-squares optimizer: built-in LM in a host loop (``"lm"``), or an
    optimistix solver. Returns (u, iterations, converged)."""
    if not isinstance(optimizer, str):
        if not isinstance(optimizer, optx.AbstractLeastSquaresSolver):
            raise QcarInputError(f"unsupported optimizer {optimizer!r}")
        u_new, ok, n = optx_solve(jnp.asarray(u), prob, optimizer, steps)
        u_new, n = np.asarray(u_new), int(n)
        if callback is not None:
            r, _ = evaluate(u_new, prob)
            callback(it0 + n, float(r @ r) / n_used(prob))
        if on_iterate is not None:
            on_iterate(u_new, it0 + n)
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
