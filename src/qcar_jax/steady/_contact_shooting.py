"""Shooting with unilateral contact: the period map with lift-off and touchdown located.

With the unilateral tire (`QuarterCar.contact == "unilateral"`) the z0-scaled field
(`._scaled`) is smooth on either side of the switching surface u1 = gap (gap = -x1s / z0,
the wheel is airborne for u1 > gap) and continuous across it; only its Jacobian jumps. A
step that straddles a switch loses the integrator's order, so the period is cut at the
switching times s_1 < ... < s_2k (k flights) into smooth segments, each integrated in its
own contact mode (contact: the tire law `tire_increment` as a polynomial; flight: the
constant lift-off value) by fixed steps of the 8th-order Dormand-Prince tableau (Diffrax's
``Dopri8``), the steps spread over the segments in proportion to their lengths. The
switching times are unknowns of the Newton iteration beside the initial state w0:

    w(2 pi; w0, s) = w0,        u1(s_j; w0, s) = gap   (j = 1..2k),

with the block-triangular Jacobian [[Phi - I, 0], [Phi_j[0], u1'(s_j)]]: the field is
continuous, so moving a switch changes the end state only at second order in the event
residual (dw(2 pi)/ds_j is proportional to u1(s_j) - gap, zero at the solution; quadratic
convergence is kept). At the solution the segments meet the switching surface exactly:
the orbit is accurate to the tableau's order, with an embedded error estimate reported.

Floquet multipliers: the monodromy is the product of the segments' variational matrices
(piecewise Jacobian, tire stiffness 0 in flight). The saltation matrix of a transversal
switch is I + (f+ - f-) n^T / (n^T f-), and f+ = f- on the switching surface because the
force is continuous, so no jump is applied.

The number of flights is fixed per solve from the start orbit (sign changes of u1 - gap on
a fine grid of the start's Fourier series); up to ``max_flights`` per period. The converged
orbit is checked to stay on the side of the surface its segment assumes at every step
node; otherwise (a flight appeared or vanished) the point is flagged not converged.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from ._linear_solve import solve_linear, varying
from ._scaled import ScaledPoint, scaled_forcing


@functools.cache
def _dopri8():
    """(c, a, b, e) of the 13 stages of Dopri8 (the 14th is first-same-as-last with zero
    weights), from Diffrax's tableau; imported here, on first use, so that importing
    the steady layer does not import Diffrax (0.3 s of every `qcar` command)."""
    import diffrax

    tab = diffrax.Dopri8.tableau
    c = np.concatenate([[0.0], np.asarray(tab.c[:12])])
    return (
        c,
        [np.asarray(a) for a in tab.a_lower[:12]],
        np.asarray(tab.b_sol[:13]),
        np.asarray(tab.b_error[:13]),
    )


#: samples of the start orbit's series used to find its switching times
START_GRID = 512


def _field(p: ScaledPoint, t, Y, fly):
    """d/dtau of Y = [w | Phi] (4, 5) in one contact mode (``fly``: airborne)."""
    om = p.omega
    u1 = Y[0, 0]
    i1, i2 = 1.0 / (p.m1 * om**2), 1.0 / (p.m2 * om**2)
    inv = jnp.stack([1.0, 1.0, i1, i2])[:, None]
    f = scaled_forcing(p) @ jnp.stack([jnp.cos(t), jnp.sin(t)])
    u1c = jnp.clip(u1, -p.ulim, p.ulim)
    lift = p.kap * p.gap + p.mus * p.gap**2  # the increment at lift-off, W / z0
    tire = jnp.where(fly, lift, p.kap * u1 + p.mus * u1c**2)
    kt = jnp.where(fly, 0.0, p.kap + 2.0 * p.mus * u1c * (jnp.abs(u1) < p.ulim))
    # Y rows: u1, u2, v1, v2; column 0 the state, columns 1: the variational matrix
    fs = p.k2 * (Y[1] - Y[0]) + p.c2 * om * (Y[3] - Y[2])
    t1 = jnp.concatenate([tire[None], kt * Y[0, 1:]])
    rhs = jnp.stack([Y[2], Y[3], fs - t1, -fs])
    rhs = rhs.at[2, 0].add(f[0]).at[3, 0].add(f[1])
    return rhs * inv


def _rk_step(p, t, h, Y, fly, H: int):
    """One Dopri8 step: (Y_next, error estimate of w, Fourier quadrature increment of the
    orbit and of its derivative in w0 (2, 5, 2H+1), u1 at the 13 stages)."""
    _C, _A, _B, _E = _dopri8()
    ks = []
    us = []
    for i in range(13):
        terms = [] if i == 0 else [(a, k) for a, k in zip(_A[i - 1], ks, strict=False) if a]
        Yi = Y if not terms else Y + h * sum(float(a) * k for a, k in terms)
        us.append(Yi[:2])
        ks.append(_field(p, t + _C[i] * h, Yi, fly))
    Yn = Y + h * sum(float(b) * k for b, k in zip(_B, ks, strict=True) if b != 0.0)
    err = h * sum(float(e) * k[:, 0] for e, k in zip(_E, ks, strict=True) if e != 0.0)
    ts = t + jnp.asarray(_C) * h
    kk = jnp.arange(1, H + 1)
    basis = jnp.concatenate(
        [jnp.full((13, 1), 0.5), jnp.cos(ts[:, None] * kk), jnp.sin(ts[:, None] * kk)], 1
    )
    wq = (h / jnp.pi) * jnp.asarray(_B)[:, None] * basis  # (13, 2H+1)
    dq = jnp.einsum("sij,sk->ijk", jnp.stack(us), wq)  # (2, 5, 2H+1)
    return Yn, err, dq, jnp.stack([u[0, 0] for u in us])


def contact_period(p: ScaledPoint, w0, s, fly0, H: int, steps: int):
    """Integrate one period from w0 with the switches at s (2F,) (unused ones at 2 pi).

    ``fly0``: airborne at tau = 0. Returns (Y at the end of each of the 2F+1 segments
    (2F+1, 4, 5), Fourier coefficients of the orbit and their derivatives in w0
    (2, 5, 2H+1), u1 at every stage of every step (13 steps,: dense samples for the
    extremes), summed error estimate, largest violation of the segment's side of u1 = gap
    at the step nodes inside the segments).
    """
    S = s.shape[0] + 1
    b = jnp.concatenate([jnp.zeros(1), s, jnp.full((1,), 2.0 * math.pi)])
    L = jnp.maximum(b[1:] - b[:-1], 0.0)
    free = steps - S
    n = jnp.where(L > 0, jnp.maximum(1, jnp.floor(free * L / (2.0 * math.pi))), 0).astype(int)
    ends = jnp.cumsum(n)
    Y0 = jnp.concatenate([w0[:, None], jnp.eye(4, dtype=w0.dtype)], 1)

    def body(carry, i):
        Y, rec, q, err, viol = carry
        j = jnp.sum(ends <= i)
        active = j < S
        jj = jnp.minimum(j, S - 1)
        nj = jnp.maximum(n[jj], 1)
        h = jnp.where(active, L[jj] / nj, 0.0)
        first = i == ends[jj] - n[jj]  # the node on the switch itself (its residual)
        t = b[jj] + (i - (ends[jj] - n[jj])) * h
        fly = jnp.logical_xor(fly0, jj % 2 == 1)
        side = jnp.where(fly, p.gap - Y[0, 0], Y[0, 0] - p.gap)  # > 0: wrong side
        viol = jnp.where(active & ~first, jnp.maximum(viol, side), viol)
        Yn, e, dq, u1 = _rk_step(p, t, h, Y, fly, H)
        end = active & (i + 1 == ends[jj])
        rec = jnp.where((jnp.arange(S) == jj)[:, None, None] & end, Yn, rec)
        return (Yn, rec, q + dq, err + jnp.max(jnp.abs(e)), viol), jnp.where(active, u1, u1[0])

    v = functools.partial(varying, like=p.omega)
    init = (
        Y0,
        jnp.broadcast_to(Y0, (S, 4, 5)),
        v(jnp.zeros((2, 5, 2 * H + 1))),
        v(jnp.array(0.0)),
        v(jnp.array(-jnp.inf)),
    )
    (Y, rec, q, err, viol), u1s = jax.lax.scan(body, init, jnp.arange(steps))
    filled = [jnp.where(n[0] > 0, rec[0], Y0)]
    for j in range(1, S):  # a zero-length segment ends where the previous one did
        filled.append(jnp.where(n[j] > 0, rec[j], filled[-1]))
    return jnp.stack(filled), q, u1s.reshape(-1), err, viol


def start_switches(p: ScaledPoint, c, Hc: int, max_flights: int):
    """Switching times (2F,) of the orbit of HB coefficients c (Hc harmonics) on a fine
    grid (sign changes of u1 - gap, linearly interpolated; unused at 2 pi), airborne at
    tau = 0, the number of flights k, and whether there were more than F."""
    M = START_GRID
    tau = 2.0 * np.pi * np.arange(M + 1) / M
    k = np.arange(1, Hc + 1)
    Tg = np.concatenate(
        [np.ones((M + 1, 1)), np.cos(np.outer(tau, k)), np.sin(np.outer(tau, k))], 1
    )
    u1 = jnp.asarray(Tg) @ c[: 2 * Hc + 1]
    up = u1 > p.gap
    change = up[:-1] != up[1:]
    nc = jnp.sum(change)
    F2 = 2 * max_flights
    idx = jnp.nonzero(change, size=F2, fill_value=M)[0]
    i0 = jnp.minimum(idx, M - 1)
    du = u1[i0 + 1] - u1[i0]
    frac = jnp.clip((p.gap - u1[i0]) / jnp.where(du == 0, 1.0, du), 0.0, 1.0)
    s = jnp.where(idx < M, (i0 + frac) * (2.0 * np.pi / M), 2.0 * np.pi)
    return s, up[0], jnp.minimum(nc, F2) // 2, nc > F2, jnp.max(u1) - p.gap


def _newton_step(p, w, s, k, rec, lapack):
    """The block-triangular Newton step (dw, ds) and its size, from one integration."""
    F2 = s.shape[0]
    w1, Phi = rec[-1][:, 0], rec[-1][:, 1:]
    dw = solve_linear(Phi - jnp.eye(4), w - w1, lapack)
    at = rec[:F2]  # the state and variational matrix at each switch
    g = at[:, 0, 0] - p.gap + at[:, 0, 1:] @ dw
    v1 = at[:, 2, 0]
    use = jnp.arange(F2) < 2 * k
    ds = jnp.where(use, -g / jnp.where(v1 == 0, 1.0, v1), 0.0)
    ds = jnp.clip(ds, -0.5, 0.5)
    dn = jnp.maximum(jnp.max(jnp.abs(dw)), jnp.max(jnp.abs(ds), initial=0.0))
    return dw, ds, dn, Phi


#: the last Newton step is applied by extrapolation (no confirming integration) once it is
#: below this (z0, rad) and its predicted error below ``tol`` (see `contact_shoot`)
EXTRAPOLATE_BELOW = 1e-5


def contact_shoot(p: ScaledPoint, w0, s0, fly0, k, H: int, sh, lapack: bool = True):
    """Newton on (w0, switching times), at most ``sh.max_newton`` integrations of
    ``sh.steps`` steps. Returns (w, s, Phi, q, u1s, dn, ok, it, err, viol, w_next,
    s_next): the orbit, its monodromy and samples, the convergence measure ``dn``, and the
    next iterate (w_next, s_next) (where a caller continues an iteration that ran out of
    integrations).

    Convergence: a Newton step below ``sh.tol`` at an evaluated iterate (which is then the
    orbit), or, saving that confirming integration, a step dn_k below `EXTRAPOLATE_BELOW`
    whose predicted error C dn_k^2 (C = max(1, dn_k / dn_{k-1}^2), quadratic convergence)
    is below ``tol``: the step is applied (w + dw, s + ds) and the Fourier coefficients
    extrapolated to first order with their derivatives in w0 (they depend on the switching
    times only at second order: the field is continuous); ``dn`` is then that predicted
    error; the monodromy and the samples are those of the last evaluated iterate (one
    step, <= 1e-5, away)."""
    steps, max_newton = sh.steps, sh.max_newton

    def evaluate(w, s):
        rec, q, u1s, err, viol = contact_period(p, w, s, fly0, H, steps)
        dw, ds, dn, Phi = _newton_step(p, w, s, k, rec, lapack)
        ok = jnp.isfinite(dn) & jnp.all(jnp.isfinite(u1s))
        b = jnp.concatenate([jnp.zeros(1), s, jnp.full(1, 2 * math.pi)])
        ok = ok & jnp.all(jnp.diff(b) >= 0)  # the switching times stay ordered
        return dw, ds, jnp.where(ok, dn, jnp.inf), ok, Phi, q, u1s, err, viol

    def cond(st):
        return (~st[3]) & (st[2] < max_newton)

    def body(st):
        w, s, it, _, dn_prev, _, _, _, _, _, _, _, _ = st
        dw, ds, dn, ok, Phi, q, u1s, err, viol = evaluate(w, s)
        C = jnp.maximum(1.0, dn / jnp.where(jnp.isfinite(dn_prev), dn_prev, jnp.inf) ** 2)
        lin = ok & (dn < EXTRAPOLATE_BELOW) & (C * dn**2 < sh.tol)
        exact = dn < sh.tol
        done = exact | lin | ~ok
        w_next = jnp.where(done & ~lin, w, w + dw)
        s_next = jnp.where(done & ~lin, s, jnp.clip(s + ds, 0.0, 2.0 * math.pi))
        q_lin = q[:, 0] + jnp.where(lin & ~exact, 1.0, 0.0) * (q[:, 1:].transpose(0, 2, 1) @ dw)
        w_out = jnp.where(lin & ~exact, w_next, w)
        s_out = jnp.where(lin & ~exact, s_next, s)
        dn_out = jnp.where(lin & ~exact, C * dn**2, dn)
        out = (w_out, s_out, Phi, q_lin, u1s, err, viol)
        return (w_next, s_next, it + 1, done, dn_out, ok, *out)

    v = functools.partial(varying, like=p.omega)
    init = (
        w0,
        s0,
        v(jnp.array(0)),
        v(jnp.array(False)),
        v(jnp.array(jnp.inf)),
        v(jnp.array(False)),
        w0,
        s0,
        v(jnp.full((4, 4), jnp.nan)),
        v(jnp.full((2, 2 * H + 1), jnp.nan)),
        v(jnp.full((13 * steps,), jnp.nan)),
        v(jnp.array(jnp.inf)),
        v(jnp.array(jnp.inf)),
    )
    out = jax.lax.while_loop(cond, body, init)
    w_next, s_next, it, _, dn, ok, w, s, Phi, q, u1s, err, viol = out
    return w, s, Phi, q, u1s, dn, ok, it, err, viol, w_next, s_next


def flight_summary(s, k, fly0):
    """(airborne fraction of the period, flights per period) of converged switch times."""
    b = jnp.concatenate([jnp.zeros(1), s, jnp.full((1,), 2.0 * math.pi)])
    L = b[1:] - b[:-1]
    fly = jnp.logical_xor(fly0, jnp.arange(L.shape[0]) % 2 == 1)
    return jnp.sum(jnp.where(fly, L, 0.0)) / (2.0 * math.pi), k


def sampled_flight(p: ScaledPoint, u1s):
    """(airborne fraction, flights) from u1 sampled uniformly over a period (u1s (N,)):
    the crossings of u1 = gap linearly interpolated; zeros for the bilateral model."""
    if not p.unilateral:
        z = jnp.zeros((), dtype=u1s.dtype)
        return z, jnp.zeros((), dtype=int)
    a = u1s - p.gap
    b = jnp.roll(a, -1)
    both = (a > 0) & (b > 0)
    mixed = (a > 0) != (b > 0)
    part = jnp.where(a > 0, a, b) / jnp.where(mixed, jnp.abs(a) + jnp.abs(b), 1.0)
    frac = jnp.mean(jnp.where(both, 1.0, jnp.where(mixed, part, 0.0)))
    return frac, jnp.sum((a <= 0) & (b > 0))
