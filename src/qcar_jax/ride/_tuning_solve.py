"""The tuning solve as one loop with one evaluation site (docs/tuning.md, "Tuning").

A tuning problem (`_tuning._Problem`) gives ``parts(u, w)`` = (J, g): the objective and
the scaled constraints g <= 0 (``nc`` metric constraints, then the upper and lower bounds
of the n unknowns, (u - u_hi)/span and (u_lo - u)/span), and ``project(u)``, the
projection of every step onto the box (and onto the designs with an equilibrium where
k1 and mu1 are both tuned). `solve` runs

1. the augmented Lagrangian (Powell-Hestenes-Rockafellar): ``outer`` multiplier updates
   lambda <- max(0, lambda + rho g), each after ``inner`` projected steps of an Optax
   optimiser on L = J + sum(max(0, lambda + rho g)^2 - lambda^2) / (2 rho), from u = 0;
2. `ACTIVE_SET_ROUNDS` primal-dual active-set rounds of a damped, box-projected Newton
   polish of the KKT system F(u, lambda) = [grad J + sum_a lambda_a grad g_a; g_a
   (active); lambda_i (inactive)] = 0 (a Newton path that crosses a constraint steps
   back to the first one crossed and activates it).

Every evaluation of the problem is one reverse-mode pullback of (J, g) at one point with
one cotangent, at the one call site of a single `lax.while_loop` whose state says what
the evaluation is for (a state machine). XLA compiles each call site of the metrics
separately, and the metrics with their skewness and lift-off integrals are most of the
program: the two phases with their own sites (a scan of pullbacks, then a forward-mode
Jacobian vmapped over the Newton stencil) compiled in 3.2 s against 1.7 s for this one
(2-core x86_64, tension-limited case). A Newton iteration at z = (u, lambda) takes its
evaluations in slots (`newton_slot`): slot 0 the gradient of the Lagrangian at u
(cotangent (1, lambda_a)), which with g there gives F and the stopping test; then, unless
it stops, the ``nc`` metric-constraint rows of dg (cotangents (0, e_i); the bound rows are
exact constants) and the central-difference stencil u +- h_j e_j of the Lagrangian's
gradient, whose differences are the Hessian block (`kkt_from_slots`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

__all__ = [
    "ACTIVE_SET_ROUNDS",
    "FD_STEP",
    "NEWTON_TOL",
    "kkt_system",
    "polish_accepted",
    "solve",
]

FD_STEP = 1e-5
"""Relative step h_j = FD_STEP max(1, |u_j|) of the central differences of the exact
gradient that give the Newton polish its Hessian (docs/tuning.md, "Tuning")."""

NEWTON_TOL = 1e-13
"""The Newton polish stops once max |F| <= this (the residual's rounding floor is
~1e-16 on the cases of docs/tuning.md; the acceptance test asks for 1e-7)."""

ACTIVE_SET_ROUNDS = 4
PROJECTED_TOL = 1e-9
"""A constraint that the steps are projected onto (``problem.projected``) counts as reached
where its scaled value is above -PROJECTED_TOL."""
_AL, _NEWTON, _DONE = 0, 1, 2


def _sizes(problem, act):
    n = len(problem.names)
    return n, act.shape[0] - 2 * n


def _step_sizes(u):
    return FD_STEP * jnp.maximum(1.0, jnp.abs(u))


def newton_slot(problem, z, act, slot):
    """(point, (cotangent of J, cotangent of g)) of Newton evaluation ``slot`` at z =
    (u, lambda) with active set ``act``: slot 0 the Lagrangian's gradient at u, slots 1..nc
    the metric-constraint rows of dg there, then u + h_j e_j and u - h_j e_j (the
    Lagrangian's gradient; j = 0..n-1)."""
    n, nc = _sizes(problem, act)
    u, lam = z[:n], z[n:]
    lam_a = jnp.where(act, lam, 0.0)
    j = slot - 1 - nc
    e = jnp.zeros(n, u.dtype).at[jnp.mod(j, n)].set(1.0)
    point = jnp.where(slot > nc, u + jnp.where(j < n, 1.0, -1.0) * _step_sizes(u) * e, u)
    row = (slot >= 1) & (slot <= nc)
    e_g = jnp.zeros(act.shape[0], u.dtype).at[jnp.clip(slot - 1, 0, nc)].set(1.0)
    return point, (jnp.where(row, 0.0, 1.0), jnp.where(row, e_g, lam_a))


def slot_count(problem, act) -> int:
    """Evaluations of one full Newton iteration: 1 + nc + 2 n."""
    n, nc = _sizes(problem, act)
    return 1 + nc + 2 * n


def kkt_residual(lgrad, g, z, act):
    """F(u, lambda) = [grad of the Lagrangian ``lgrad``; g_a (active); lambda_i (inactive)]."""
    return jnp.concatenate([lgrad, jnp.where(act, g, z[lgrad.shape[0] :])])


def kkt_from_slots(problem, z, act, g, grads):
    """(F, dF/dz) at z from one Newton iteration's slot gradients ``grads`` (rows in slot
    order, `newton_slot`) and the constraints ``g`` at u. The Hessian of the Lagrangian by
    central differences of its exact gradient, symmetrised; every other block exactly (F
    is linear in lambda, its constraint rows are g_a, the bound rows of dg are constant)."""
    n, nc = _sizes(problem, act)
    u = z[:n]
    span = problem.u_hi - problem.u_lo
    dg = jnp.concatenate([grads[1 : 1 + nc], jnp.diag(1.0 / span), -jnp.diag(1.0 / span)])
    h = _step_sizes(u)
    hess = (grads[1 + nc : 1 + nc + n] - grads[1 + nc + n :]) / (2 * h[:, None])
    hess = 0.5 * (hess + hess.T)
    top = jnp.concatenate([hess, jnp.where(act[None, :], dg.T, 0.0)], axis=1)
    bottom = jnp.concatenate([jnp.where(act[:, None], dg, 0.0), jnp.diag(~act * 1.0)], axis=1)
    return kkt_residual(grads[0], g, z, act), jnp.concatenate([top, bottom])


def kkt_system(problem, w, z, act):
    """(F, dF/dz) at z by the evaluations of one Newton iteration of `solve`, one after
    the other (for checks; `solve` takes them in its loop)."""
    f = _parts(problem, w)
    grads, g = [], None
    for s in range(slot_count(problem, act)):
        point, (cJ, cg) = newton_slot(problem, z, act, s)
        (J, gs), back, _ = jax.vjp(f, point, has_aux=True)
        grads.append(back((cJ * jnp.ones_like(J), cg))[0])
        g = gs if s == 0 else g
    return kkt_from_slots(problem, z, act, g, jnp.stack(grads))


def _parts(problem, w):
    return lambda u: problem.parts_and_statistics(u, w)


def _newton_step(problem, z, F, Jz):
    """The damped (|du| <= 0.5), box-projected Newton step from z."""
    n = len(problem.names)
    dz = jnp.linalg.solve(Jz, -F)
    dz = jnp.where(jnp.all(jnp.isfinite(dz)), dz, 0.0)
    scale = jnp.minimum(1.0, 0.5 / jnp.maximum(jnp.max(jnp.abs(dz[:n])), 1e-300))
    zs = z + scale * dz
    return jnp.concatenate([problem.project(zs[:n]), zs[n:]])


def initial_active_set(problem, u_al, lam_al, g_al, ga, rho, tol):
    """(active, lambda0) at the AL point (constraints ``g_al`` and AL gradient ``ga``
    there): metric constraints the AL's own active set; bounds where u sits on them
    (within ``tol``) with the projected gradient pushing outward, their multiplier
    estimate from that gradient."""
    nc = len(problem.constraint_names)
    span = problem.u_hi - problem.u_lo
    at_hi = (u_al >= problem.u_hi - tol) & (ga < 0)
    at_lo = (u_al <= problem.u_lo + tol) & (ga > 0)
    # a constraint that the steps are projected onto is active where the AL point sits
    # on it (its AL multiplier stays 0 there, as a bound's does)
    on_it = problem.projected & (g_al[:nc] > -PROJECTED_TOL)
    active = jnp.concatenate([(lam_al[:nc] + rho * g_al[:nc] > 0) | on_it, at_hi, at_lo])
    lam0 = jnp.concatenate([lam_al[:nc], jnp.abs(ga) * span, jnp.abs(ga) * span])
    return active, lam0


def polish_accepted(ev_n, z, active, J_al, g_al):
    """(ok, residual): the polished z (evaluation ``ev_n`` = (J, g, Lagrangian gradient)
    there) is finite, feasible, has a KKT residual max |F| below 1e-7, nonnegative active
    multipliers and an objective no worse than the AL point's ``J_al`` (constraints
    ``g_al`` there), up to 1e-3 relative, or, where the AL point is infeasible, no worse
    than its Lagrangian J_al + sum_a lambda_a g_al,a with the polished multipliers (a
    minimum of the Lagrangian is below it to second order; the AL's Adam iterate can end
    ~1 % outside a constraint, and making it feasible costs about that much objective)."""
    J_n, g_n, lgrad = ev_n
    res = jnp.max(jnp.abs(kkt_residual(lgrad, g_n, z, active)))
    lam_a = jnp.where(active, z[lgrad.shape[0] :], 0.0)
    slack = jnp.maximum(0.0, lam_a @ g_al) + 1e-3 * jnp.abs(J_al) + 1e-12
    ok = (
        jnp.all(jnp.isfinite(z))
        & (res < 1e-7)
        & jnp.all(g_n <= 1e-9)
        & jnp.all(lam_a >= -1e-12)
        & (J_n <= J_al + slack)
    )
    return ok, res


def box_tolerance(problem):
    """How close to a bound an unknown counts as on it: 1e-9 of the box's span."""
    return 1e-9 * (problem.u_hi - problem.u_lo)


def _blocking_step(g0, g1, act):
    """(t, block): where the Newton path u_prev -> u_new (scaled constraints ``g0``,
    ``g1`` there) first crosses an inactive constraint that held at u_prev (linear
    interpolation of g), t in [0, 1] (1 if none does), and the mask of the
    constraints crossed there."""
    cross = ~act & (g0 <= 1e-10) & (g1 > 1e-10)
    t = jnp.where(cross, jnp.clip(g0 / jnp.minimum(g0 - g1, -1e-300), 0.0, 1.0), 1.0)
    t_min = jnp.min(t)
    return t_min, cross & (t <= t_min + 1e-12)


def _next_round(problem, c, ev_end, tol):
    """The active-set update at the end of a round's Newton polish (z = its end point,
    ``ev_end`` = (J, g, Lagrangian gradient) there): if the path from the round's start
    crossed a constraint that held, step back to the first one crossed and activate it;
    else activate violated constraints and bounds reached, and release those with
    negative multipliers. Returns (z, active) of the next round."""
    n, nc = _sizes(problem, c["act"])
    act, z_start = c["act"], c["z_round"]
    zn = c["z"]
    g, lam = ev_end[1], zn[n:]
    on_box = jnp.concatenate(
        [
            problem.projected & (g[:nc] > -PROJECTED_TOL),
            zn[:n] >= problem.u_hi - tol,
            zn[:n] <= problem.u_lo + tol,
        ]
    )
    t, block = _blocking_step(c["g_start"], g, act)
    blocked = jnp.any(block)
    new = jnp.where(
        blocked,
        (act & (lam > 0)) | block,
        (act & (lam > 0)) | (~act & ((g > 1e-10) | on_box)),
    )
    u = jnp.where(blocked, z_start[:n] + t * (zn[:n] - z_start[:n]), zn[:n])
    return jnp.concatenate([u, jnp.where(new & ~block, lam, 0.0)]), new


def _select(pred, a, b):
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)


def _like(new, old):
    """``new`` with the dtypes of ``old`` (the loop's carry keeps its types)."""
    return jax.tree.map(lambda x, ref: jnp.asarray(x, ref.dtype), new, old)


def _al_update(problem, optimizer, n_al, rho, tol, c, ev, lam):
    """One projected optimiser step on the AL; after the last step, the polish's start."""
    J, g, gr, aux = ev
    upd, opt = optimizer.update(gr, c["opt"], c["u"])
    # bounds: exact projection onto the box (their AL multipliers stay 0), and onto the
    # designs with an equilibrium where that is a constraint (`_Problem.project`)
    u_next = problem.project(optax.apply_updates(c["u"], upd))
    al = (c["u"], J, g, gr, aux)
    nxt = {**c, "u": u_next, "opt": opt, "lam": lam, "k": c["k"] + 1, "al": al}
    return jax.lax.cond(
        c["k"] == n_al - 1, lambda c: _start_polish(problem, rho, tol, c), lambda c: c, nxt
    )


def _start_polish(problem, rho, tol, c):
    """After the last AL step (its record ``c["al"]``): the polish's start, from the AL
    point's active set and multiplier estimate ``lam0`` (`initial_active_set`)."""
    u, _, g, gr, _ = c["al"]
    active, lam0 = initial_active_set(problem, u, c["lam"], g, gr, rho, tol)
    z0 = jnp.concatenate([u, jnp.where(active, lam0, 0.0)])
    start = {"phase": jnp.asarray(_NEWTON), "k": jnp.asarray(0), "slot": jnp.asarray(0)}
    start.update(z=z0, z0=z0, z_round=z0, act=active, rnd=jnp.asarray(0), lam0=lam0)
    return _like({**c, **start}, c)


def _newton_update(problem, newton, tol, c, ev):
    """Record one Newton evaluation; at slot 0 stop the round or go on, after the last
    slot take the Newton step; at a round's end update the active set."""
    J, g, gr, aux = ev
    slot, k = c["slot"], c["k"]
    at0 = slot == 0
    grads = c["grads"].at[slot].set(gr)
    c = {**c, "grads": grads, "g_c": jnp.where(at0, g, c["g_c"])}
    c["g_start"] = jnp.where(at0 & (k == 0), g, c["g_start"])
    F0 = kkt_residual(gr, g, c["z"], c["act"])
    stop = at0 & ((k >= newton) | (jnp.max(jnp.abs(F0)) <= NEWTON_TOL))
    # a full iteration evaluated: the Newton step
    F, Jz = kkt_from_slots(problem, c["z"], c["act"], c["g_c"], grads)
    stepped = {**c, "z": _newton_step(problem, c["z"], F, Jz), "k": k + 1, "slot": 0 * slot}
    going = {**c, "slot": slot + 1}
    going = _select(slot == grads.shape[0] - 1, stepped, going)
    # the round's end: z is its polished point (non-finite only if z0 was: then z0)
    zn = jnp.where(jnp.all(jnp.isfinite(c["z"])), c["z"], c["z0"])
    z_next, act_next = _next_round(problem, {**c, "z": zn}, (J, g, gr), tol)
    rnd = c["rnd"] + 1
    ended = {**c, "z": z_next, "act": act_next, "z_round": z_next, "rnd": rnd, "k": 0 * k}
    ended.update(slot=0 * slot, out=(zn, c["act"], (J, g, gr), aux))
    ended["phase"] = jnp.where(rnd >= ACTIVE_SET_ROUNDS, _DONE, _NEWTON)
    return _select(stop, ended, going)


def _initial_state(problem, optimizer, f):
    n = len(problem.names)
    m = len(problem.constraint_names) + 2 * n
    u0, lam0, grad0 = jnp.zeros(n), jnp.zeros(m), jnp.zeros(n)
    zero, blank = jnp.asarray(0), jnp.zeros(n + m)
    aux0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(f, u0)[1])
    ev0 = (jnp.zeros(()), lam0, grad0)
    c = {"phase": jnp.asarray(_AL), "k": zero, "u": u0, "opt": optimizer.init(u0)}
    c.update(lam=lam0, al=(u0, jnp.zeros(()), lam0, grad0, aux0), z=blank, z0=blank)
    c.update(z_round=blank, act=jnp.zeros(m, bool), rnd=zero, slot=zero, g_c=lam0, lam0=lam0)
    c.update(g_start=lam0, grads=jnp.zeros((1 + m, n)), out=(blank, jnp.zeros(m, bool), ev0, aux0))
    return c


def solve(problem, w, optimizer, inner: int, outer: int, rho, newton: int):
    """The AL and the active-set Newton polish in one `lax.while_loop` (module
    docstring). Returns ((u_al, J_al, g_al, AL gradient, aux), lambda_al, lambda0,
    (z, active, (J, g, Lagrangian gradient), aux)): the AL point, its multipliers and the
    polish's multiplier estimate there (`initial_active_set`), and the last round's
    polished point z = (u, lambda) with the active set it was polished on; ``aux`` what
    ``problem.parts_and_statistics`` gave with (J, g) at that point."""
    n_al = inner * outer + 1
    tol = box_tolerance(problem)
    f = _parts(problem, w)

    def body(c):
        in_al = c["phase"] == _AL
        point, (cJ, cg) = newton_slot(problem, c["z"], c["act"], c["slot"])
        (J, g), back, aux = jax.vjp(f, jnp.where(in_al, c["u"], point), has_aux=True)
        # the AL's multiplier update uses the g of its step's own evaluation
        k = c["k"]
        lam = jnp.where((k > 0) & (k % inner == 0), jnp.maximum(0.0, c["lam"] + rho * g), c["lam"])
        cot = (jnp.where(in_al, 1.0, cJ), jnp.where(in_al, jnp.maximum(0.0, lam + rho * g), cg))
        (gr,) = back((cot[0] * jnp.ones_like(J), cot[1]))
        ev = (J, g, gr, aux)
        return jax.lax.cond(
            in_al,
            lambda c: _like(_al_update(problem, optimizer, n_al, rho, tol, c, ev, lam), c),
            lambda c: _like(_newton_update(problem, newton, tol, c, ev), c),
            c,
        )

    c0 = _initial_state(problem, optimizer, f)
    c = jax.lax.while_loop(lambda c: c["phase"] != _DONE, body, c0)
    return c["al"], c["lam"], c["lam0"], c["out"]
