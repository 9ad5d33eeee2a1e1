"""Exact sweeps with unilateral contact: harmonic balance everywhere, shooting where the
wheel flies.

`exact_sweep` of a unilateral car with `Shooting` (its default exact method) runs:

1. the harmonic-balance program of the bilateral sweep (``Shooting.hb``, the piecewise tire
   force) for every point, at its first truncation;
2. the start of every point from those coefficients (`start_switches`: the switching
   times on a fine grid and the largest u1 - gap). A point whose orbit comes within
   `FLY_MARGIN` (z0) of lift-off, or whose HB failed, is *flying*; the others are escalated
   in harmonics exactly as in the bilateral sweep, so they keep the bilateral result bit for
   bit;
3. the flying points alone, compacted into batches of a few fixed sizes (powers of two and
   three times powers of two, `batch_size`), are shot with the switches located
   (`contact_result`) from their HB start at that first truncation (no escalation: the kinked
   orbit never resolves in harmonics, and the shooting polishes it anyway), ``steps`` fixed
   Dopri8 steps a period, at most `FIRST_NEWTON` integrations in the first batch (a
   ``vmap`` while-loop runs as long as its slowest point, so the few points needing more
   continue in a second, small batch with the rest of ``max_newton``); converged points whose
   error estimate is above ``err_tol`` are shot again from their orbit with twice the steps,
   up to ``refine_steps`` times. A flying point whose shooting finds no flight and whose HB
   converged keeps the HB result (`keep_harmonic_balance`).

Host side (NumPy between the compiled batches); the compiled batch programs are sharded
over the sweep's device mesh like the sweep's own and cached per (options, devices).
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model._car import QuarterCar
from ..model._equations import is_unilateral
from ._batches import assign_rows, batched_program, call_padded, row_point
from ._contact_shooting import start_switches
from ._orbit import start_vector
from ._scaled import scaled_point, state_from_vec
from ._shooting import FLY_MARGIN, Shooting, contact_result, keep_harmonic_balance

__all__ = [
    "FIRST_NEWTON",
    "batch_size",
    "contact_starts",
    "shoot_flights",
    "shoot_flying",
    "shoot_rows",
    "single_mesh",
    "split_contact_method",
]

#: Newton integrations of the first shooting batch (from the HB start two integrations
#: and the extrapolated last step of `contact_shoot`; measured on the passenger car at
#: z0 = 3 cm)
FIRST_NEWTON = 2


def split_contact_method(method, car: QuarterCar):
    """(the method `exact_sweep` runs first, the `Shooting` that then shoots its flying
    points or None): (``method.hb``, ``method``) for a unilateral car with shooting started
    from harmonic balance, else (``method``, None)."""
    ok = isinstance(method, Shooting) and method.start == "harmonic-balance"
    return (method.hb, method) if ok and is_unilateral(car) else (method, None)


def batch_size(k: int, nd: int) -> int:
    """The smallest 2^a or 3 * 2^a >= k (few distinct compiled shapes, at most 33 %
    padding), at least and a multiple of the device count nd."""
    a = 1 << max(0, math.ceil(math.log2(max(k, 1))))
    size = min(a, 3 * a // 4) if 3 * a // 4 >= k else a
    size = max(size, nd)
    return int(math.ceil(size / nd) * nd)


def _start_fn(H_hb: int, max_flights: int, guess_order: int, contact: str):
    def one(row, c):
        car, omega, z0 = row_point(row, contact)
        p = scaled_point(car, omega, z0)
        finite = jnp.all(jnp.isfinite(c))
        c = jnp.where(finite, c, start_vector(car, omega, z0, None, H_hb, guess_order))
        s0, fly0, k, many, umax = start_switches(p, c, H_hb, max_flights)
        return state_from_vec(c, H_hb), s0, fly0, k, many, jnp.where(finite, umax, jnp.inf)

    return one


def _round_fn(sh: Shooting, H: int, H_hb: int, contact: str, lapack: bool):
    def one(row, w, s, fly0, k, many):
        car, omega, z0 = row_point(row, contact)
        p = scaled_point(car, omega, z0)
        res, _, it = contact_result(p, z0, w, s, fly0, k, many, H, H_hb, sh, lapack)
        return res, it

    return one


def _run(fn, mesh, args):
    """fn over the rows of NumPy ``args`` padded to `batch_size` (`call_padded`)."""
    size = batch_size(np.asarray(args[0]).shape[0], mesh.devices.size)
    return call_padded(fn, mesh, args, size)


def shoot_rows(sh: Shooting, rows, w, s, fly0, k, many, *, H, H_hb, mesh, lapack, contact):
    """Shoot the points ``rows`` (n, 9: the seven parameters, omega, z0) from the starts
    (w, s, fly0, k, many) (`start_switches`), batch after batch (see the module): the
    `SteadyState` of NumPy arrays of every row, ``iterations`` the integrations summed
    over the batches."""
    n = rows.shape[0]
    out, used = None, np.zeros(n, dtype=int)
    # queue of batches: (positions, w, s, doublings of the steps, integrations allowed)
    queue = [(np.arange(n), np.asarray(w), np.asarray(s), 0, min(FIRST_NEWTON, sh.max_newton))]
    rest = max(1, sh.max_newton - FIRST_NEWTON)
    while queue:
        pos, w_b, s_b, lev, cap = queue.pop(0)
        if pos.size == 0:
            continue
        shl = dataclasses.replace(sh, steps=sh.steps * 2**lev, max_newton=cap)
        fn = batched_program(
            ("round", repr(shl), H, H_hb, contact, lapack),
            lambda shl=shl: _round_fn(shl, H, H_hb, contact, lapack),
            mesh,
        )
        r, it = _run(fn, mesh, [rows[pos], w_b, s_b, fly0[pos], k[pos], many[pos]])
        used[pos] += it.it
        out = r if out is None else jax.tree.map(lambda a, b, i=pos: assign_rows(a, i, b), out, r)
        more = it.ok & ~it.newton & (cap < rest) & (lev == 0)  # ran out of integrations
        finer = it.newton & ~it.err_ok & (lev < sh.refine_steps)
        queue.append((pos[more], it.w_next[more], it.s_next[more], lev, rest))
        queue.append((pos[finer], it.w[finer], it.s[finer], lev + 1, rest))
    return eqx.tree_at(lambda t: t.stats.iterations, out, used)


def single_mesh() -> jax.sharding.Mesh:
    """A one-device mesh (axis ``"batch"``) for shooting batches outside a sweep."""
    return jax.sharding.Mesh(np.array(jax.devices()[:1]), ("batch",))


def contact_starts(sh: Shooting, rows, c, *, H, mesh, contact, guess_order=1):
    """The shooting starts of ``rows`` from HB coefficients c (``sh.hb_size(H)``
    harmonics; the linear response where not finite): NumPy (w, s, fly0, k, many, umax),
    ``umax`` the largest u1 - gap of the start (inf where c is not finite)."""
    H_hb = sh.hb_size(H)
    key = ("start", H_hb, sh.max_flights, guess_order, contact)
    fn = batched_program(key, lambda: _start_fn(H_hb, sh.max_flights, guess_order, contact), mesh)
    return _run(fn, mesh, [rows, c])


def shoot_flying(sh: Shooting, rows, start, hb_converged, *, H, mesh, lapack, contact):
    """Shoot the points of ``rows`` whose start (`contact_starts`) comes within
    `FLY_MARGIN` (z0) of lift-off, or whose HB failed (`shoot_rows`), and keep HB where its
    converged result needs no shooting (`keep_harmonic_balance`; ``hb_converged`` per row):
    (indices of the rows whose shooting result replaces HB, the `SteadyState` of those in
    that order), or (no indices, None) when no point flies."""
    w, s, fly0, k, many, umax = start
    idx = np.flatnonzero(~(umax < -FLY_MARGIN))
    if idx.size == 0:
        return idx, None
    shot = shoot_rows(
        sh,
        rows[idx],
        w[idx],
        s[idx],
        fly0[idx],
        k[idx],
        many[idx],
        H=H,
        H_hb=sh.hb_size(H),
        mesh=mesh,
        lapack=lapack,
        contact=contact,
    )
    keep = keep_harmonic_balance(hb_converged[idx], umax[idx], k[idx], np.asarray(shot.converged))
    return idx[~keep], jax.tree.map(lambda a: a[~keep], shot)


def shoot_flights(
    sh: Shooting, rows, res, c, more, *, H, mesh, lapack, contact, guess_order, escalate
):
    """One chunk of a unilateral `exact_sweep` after its harmonic-balance program (``res``,
    coefficients ``c``, ``more``: the tail asks for more harmonics): the points that stay
    clear of lift-off are escalated (``escalate(res, c, more)``, the bilateral sweep's),
    the flying ones shot (`shoot_flying`). Returns the chunk's `SteadyState` (NumPy)."""
    start = contact_starts(sh, rows, c, H=H, mesh=mesh, contact=contact, guess_order=guess_order)
    fly = ~(start[5] < -FLY_MARGIN)
    res = escalate(res, c, more & ~fly)
    take, shot = shoot_flying(
        sh, rows, start, np.asarray(res.converged), H=H, mesh=mesh, lapack=lapack, contact=contact
    )
    if shot is None:
        return res
    return jax.tree.map(lambda a, b: assign_rows(a, take, b), res, shot)
