"""Batched exact steady states: broadcasting, chunking and sharding over devices.

`exact_sweep` evaluates an exact method (`AbstractPeriodicMethod.solve` from
`start_vector`, i.e. `periodic_steady_state`) for any batch of (vehicle, z0,
omega): the inputs broadcast against each other (NumPy rules; a batched
`QuarterCar` has fields with a leading shape), the flattened batch is cut into
chunks of fixed size (so memory stays bounded for 1e6 points and the compiled
program is reused: one compilation per chunk size, kept in JAX's persistent
cache), and every chunk is sharded over all JAX devices with ``jax.shard_map``
and ``vmap`` inside, so each device runs its own while-loops independently.

The same code runs on one CPU, several CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=N``), GPUs, and several hosts
under ``jax.distributed``: each process passes the same inputs, holds its own
slice of every chunk, and the results are gathered on every host.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._progress import Progress
from ..model._car import PARAM_NAMES, QuarterCar
from ._batches import assign_rows, batched_program, call_padded, row_point
from ._contact_sweep import shoot_flights, split_contact_method
from ._harmonic_balance import (
    HarmonicBalance,
    NewtonState,
    hb_newton,
    newton_converged,
    resize_vec,
)
from ._orbit import AbstractPeriodicMethod, start_vector
from ._periodic import periodic_method
from ._result import SteadyState
from ._scaled import scaled_point

__all__ = ["exact_sweep", "sweep_mesh"]

_AXIS = "batch"


def sweep_mesh(devices=None) -> jax.sharding.Mesh:
    """A 1-D device mesh (axis ``"batch"``) over ``devices`` (default: all devices of
    all processes, ``jax.devices()``)."""
    devs = list(jax.devices() if devices is None else devices)
    return jax.sharding.Mesh(np.array(devs), (_AXIS,))


def _point_fn(
    method: AbstractPeriodicMethod,
    H: int,
    H_hb: int,
    guess_order: int,
    lapack: bool,
    contact: str = "bilateral",
    level: int | None = None,
):
    """The per-point program: (`SteadyState`, coefficients, more). ``level`` None: the
    first truncation from the start guess; else `HarmonicBalance` at ``level`` harmonics
    from the given coefficients (the host's escalation, see `exact_sweep`). ``more``: the
    tail asks for more harmonics (always False for `Shooting`)."""

    def one(row, c_prev=None):
        car, omega, z0 = row_point(row, contact)
        if c_prev is None:
            c0 = start_vector(car, omega, z0, None, H_hb, guess_order)
        else:
            c0 = c_prev
        if isinstance(method, HarmonicBalance):  # an escalation level (else `_staged_fn`)
            return method.at_level(level).solve_level(car, omega, z0, c0, H, lapack=lapack)
        res = method.solve(car, omega, z0, c0, H, lapack=lapack)[0]
        return res, c0, jnp.zeros((), dtype=bool)

    return one


#: Newton in rounds (`_staged_fn`): the iteration cap of each pass over a block of rows,
#: None = ``max_iter``; every round works on `ROUND_DIVISOR`-th of the block. A ``vmap``
#: while-loop runs as long as its slowest member, so the few points that need many
#: iterations (near folds and resonances) no longer hold the whole batch (measured in
#: docs/sweeps.md, "Performance").
NEWTON_PASSES = (2, None)
ROUND_DIVISOR = 8


def _staged_fn(method: HarmonicBalance, H: int, H_hb: int, guess_order, lapack, contact):
    """The first-truncation program of a harmonic-balance sweep on a block of n rows:
    (`SteadyState`, coefficients, more) as `_point_fn`, with Newton in rounds: each round
    takes up to n / `ROUND_DIVISOR` points that still iterate below the pass's cap
    (`NEWTON_PASSES`) and runs a vmapped Newton on them up to that cap; a pass ends when
    no point is left below its cap. One Newton loop in the program (the cap is traced),
    and the iterates are those of one uninterrupted Newton run per point."""
    Hl = method.hb_size(H)
    caps = np.array([method.max_iter if c is None else c for c in NEWTON_PASSES])

    def point(row):
        car, omega, z0 = row_point(row, contact)
        return car, omega, z0, scaled_point(car, omega, z0)

    def start(row):  # `presolved` returns c0 itself unless ``method.presolve`` is set
        car, omega, z0, p = point(row)
        c0 = start_vector(car, omega, z0, None, H_hb, guess_order)
        return method.presolved(p, c0, Hl, lapack)

    def newton(row, c, st, cap):
        return hb_newton(point(row)[3], c, Hl, method, lapack, state=st, cap=cap)[::2]

    def finish(row, c, st):
        _, _, z0, p = point(row)
        ok = newton_converged(c, st.dn)
        return method.finish_level(p, z0, c, ok, st.dn, st.it, st.left, H, lapack)

    def batch(rows):
        n = rows.shape[0]
        size = max(1, n // ROUND_DIVISOR)
        c0 = jax.vmap(start)(rows)
        st = NewtonState.start(rows[:, 7])

        def body(carry):
            c, st, k = carry
            cap = jnp.asarray(caps)[k]
            m = st.pending & (st.it < cap)
            idx = jnp.nonzero(m, size=size, fill_value=jnp.argmax(m))[0]
            sub = jax.tree.map(lambda a: a[idx], st)
            cn, sn = jax.vmap(lambda r, c, s: newton(r, c, s, cap))(rows[idx], c[idx], sub)
            st = jax.tree.map(lambda a, b: a.at[idx].set(b), st, sn)
            return c.at[idx].set(cn), st, k + jnp.where(jnp.any(m), 0, 1)

        c, st, _ = jax.lax.while_loop(lambda cs: cs[2] < len(NEWTON_PASSES), body, (c0, st, 0))
        return jax.vmap(finish)(rows, c, st)

    return batch


def _uses_lapack(mesh) -> bool:
    """LAPACK calls are avoided only when several CPU devices run the program at once
    (measured to hang there, see `solve_linear`)."""
    devs = list(mesh.devices.flat)
    return len(devs) == 1 or devs[0].platform != "cpu"


def _compiled(
    method, H: int, H_hb: int, guess_order: int, mesh, contact: str = "bilateral", level=None
):
    lapack = _uses_lapack(mesh)
    key = ("sweep", repr(method), H, H_hb, guess_order, contact, level)
    if level is None and isinstance(method, HarmonicBalance):
        m = method.at_level(method.hb_size(H))
        return batched_program(
            key,
            lambda: _staged_fn(m, H, H_hb, guess_order, lapack, contact),
            mesh,
            per_row=False,
        )
    return batched_program(
        key, lambda: _point_fn(method, H, H_hb, guess_order, lapack, contact, level), mesh
    )


def _chunk_size(n: int, chunk_size: int, nd: int) -> int:
    """Fixed chunk size: the next power of two >= n (few distinct compiled shapes),
    at most chunk_size, a multiple of the device count."""
    c = min(int(chunk_size), 1 << max(0, math.ceil(math.log2(max(n, 1)))))
    c = max(c, nd)
    return int(math.ceil(c / nd) * nd)


def exact_sweep(
    car: QuarterCar,
    omegas,
    z0,
    *,
    harmonics: int = 3,
    method=None,
    chunk_size: int = 2048,
    progress: bool | Progress | None = None,
    guess_order: int | str = "auto",
    mesh: jax.sharding.Mesh | None = None,
) -> SteadyState:
    """Exact periodic steady states for a batch of (vehicle, z0, omega).

    Args:
        car: a `QuarterCar`, possibly batched (fields with a leading shape).
        omegas: forcing frequencies [rad/s], any shape; z0: ground amplitude(s) [m].
            ``car`` fields, ``omegas`` and ``z0`` broadcast together (e.g.
            ``omegas[None, :]`` with ``z0[:, None]`` for a grid).
        harmonics: harmonics reported (H >= 1).
        method: `HarmonicBalance` (default; `Shooting` for a unilateral-contact car,
            see `periodic_method`) or `Shooting` (see `periodic_steady_state`).
        chunk_size: points per compiled call (memory bound: about 50 kB a point
            with the default method); a sweep of n points runs ceil(n / chunk) calls
            of one fixed shape.
        progress: a progress bar on stderr: ``None`` = when stderr is a terminal and
            there is more than one chunk, ``True``/``False``, or a `Progress`.
        guess_order: Newton's start: ``"auto"`` (default) the order-3 closed form where
            its validity checks pass, else the linear response; an integer: the closed
            form of that order everywhere (1: the linear response).
        mesh: device mesh (default all devices, `sweep_mesh`).

    Returns a `SteadyState` of NumPy arrays with the broadcast batch shape.
    Failing points (no convergence, escape from the tire potential well) are
    flagged (``converged=False``, ``escaped``) with NaN coefficients; they never
    abort the batch. Runs with x64 (float64) enabled.
    """
    method, shoot = split_contact_method(periodic_method(method, car), car)
    H = int(harmonics)
    if H < 1:
        raise ValueError(f"harmonics must be >= 1, got {harmonics}")
    H_hb = method.hb_size(H)
    fields = [np.asarray(getattr(car, k), dtype=float) for k in PARAM_NAMES]
    om = np.asarray(omegas, dtype=float)
    zz = np.asarray(z0, dtype=float)
    shape = np.broadcast_shapes(om.shape, zz.shape, *(f.shape for f in fields))
    cols = [np.broadcast_to(a, shape).reshape(-1) for a in (*fields, om, zz)]
    X = np.stack(cols, axis=1)  # (n, 9)
    n = X.shape[0]
    mesh = sweep_mesh() if mesh is None else mesh
    nd = mesh.devices.size
    chunk = _chunk_size(n, chunk_size, nd)
    go = guess_order if guess_order == "auto" else int(guess_order)
    fn = _compiled(method, H, H_hb, go, mesh, car.contact)
    esc = (method, H, go, mesh, car.contact)
    res = _run_chunks(X, fn, chunk, esc, shoot, progress)
    return jax.tree.map(lambda a: a.reshape(shape + a.shape[1:]), res)


def _run_chunks(X: np.ndarray, fn, chunk: int, esc, shoot, progress) -> SteadyState:
    """The rows X (n, 9) in fixed-size chunks through ``fn``, each chunk finished on the
    host (`_finish_chunk`, `_host_floquet`), with the progress bar; concatenated."""
    n, mesh = X.shape[0], esc[3]
    n_chunks = max(1, math.ceil(n / chunk))
    if isinstance(progress, Progress):
        bar, own = progress, False
    else:
        enabled = None if progress is None else bool(progress)
        if progress is None and n_chunks == 1:
            enabled = False
        bar, own = Progress(n, "exact sweep", enabled=enabled), True
    parts = []
    try:
        for i in range(n_chunks):
            blk = X[i * chunk : (i + 1) * chunk]
            m = blk.shape[0]
            out = call_padded(fn, mesh, [blk], chunk, rows=n_chunks * chunk)
            out = _finish_chunk(esc, shoot, blk, out)
            if not _uses_lapack(mesh):
                out = _host_floquet(out)
            parts.append(out)
            bar.update(m)
    finally:
        if own:
            bar.__exit__(None, None, None)
    return jax.tree.map(lambda *a: np.concatenate(a, axis=0), *parts)


def _finish_chunk(esc, shoot, rows: np.ndarray, out):
    """The chunk's points whose tail asks for more harmonics escalated (`_escalate`); with
    ``shoot`` (a unilateral sweep, `split_contact_method`) only those that stay clear of
    lift-off, the others shot (`shoot_flights`)."""
    if shoot is None:
        return _escalate(esc, rows, *out)
    _, H, guess_order, mesh, contact = esc
    return shoot_flights(
        shoot,
        rows,
        *out,
        H=H,
        mesh=mesh,
        lapack=_uses_lapack(mesh),
        contact=contact,
        guess_order=guess_order,
        escalate=lambda r, c, more: _escalate(esc, rows, r, c, more),
    )


def _escalate(esc, rows: np.ndarray, res: SteadyState, c: np.ndarray, more: np.ndarray):
    """Points whose tail asks for more harmonics, solved again with twice as many from
    their padded coefficients, level by level up to ``max_harmonics`` (converged points
    leave the batch; each level runs in fixed power-of-two shapes). Host side."""
    method, H, guess_order, mesh, contact = esc
    if not isinstance(method, HarmonicBalance):
        return res
    levels = method.levels(H)
    idx, cur = np.flatnonzero(more), c[more]
    for H_from, H_to in zip(levels[:-1], levels[1:], strict=True):
        if idx.size == 0:
            break
        k = idx.size
        size = _chunk_size(k, 1 << 30, mesh.devices.size)
        cg = np.asarray(jax.vmap(lambda v, a=H_from, b=H_to: resize_vec(v, a, b))(cur))
        fn = _compiled(method, H, levels[0], guess_order, mesh, contact, level=H_to)
        r2, c2, m2 = call_padded(fn, mesh, [rows[idx], cg], size)
        res = jax.tree.map(lambda a, b, i=idx: assign_rows(a, i, b), res, r2)
        idx, cur = idx[m2], c2[m2]
    return res


def _host_floquet(r: SteadyState) -> SteadyState:
    """Floquet multipliers from the monodromy matrices, on the host (NumPy)."""
    conv = np.asarray(r.converged)
    Phi = np.where(conv[:, None, None], np.asarray(r.monodromy), 0.0)
    mult = np.linalg.eigvals(Phi)
    mult = np.take_along_axis(mult, np.argsort(-np.abs(mult), axis=1), axis=1)
    mult = np.where(conv[:, None], mult, np.nan)
    maxf = np.where(conv, np.abs(mult[:, 0]), np.nan)
    with np.errstate(invalid="ignore"):
        stable = conv & (maxf < 1.0)
    return eqx.tree_at(
        lambda t: (t.stability.floquet, t.stability.max_floquet, t.stability.stable),
        r,
        (mult, maxf, stable),
    )
