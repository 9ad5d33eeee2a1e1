"""Small dense linear solves for the Newton iterations of the exact methods.

`solve_linear` uses LAPACK by default and has a LAPACK-free Gauss-Jordan form for sweeps
sharded over several XLA:CPU devices; `varying` marks loop carries for ``jax.shard_map``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def solve_linear(A, b, lapack: bool = True):
    """Solve A x = b (n x n). ``lapack=False``: Gauss-Jordan elimination with partial
    pivoting in plain array operations (no LAPACK custom call, no row swaps).

    Sweeps sharded over several XLA:CPU devices use the LAPACK-free form: programs
    with LAPACK calls (solve, eig) were measured to hang when several CPU devices
    (``--xla_force_host_platform_device_count``) run them at once."""
    if lapack:
        return jnp.linalg.solve(A, b)
    n = A.shape[-1]
    M = jnp.concatenate([A, b[:, None]], axis=1)
    ids = jnp.arange(n)

    def step(k, s):
        M, used, piv = s
        p = jnp.argmax(jnp.where(used, -1.0, jnp.abs(M[:, k])))
        oh = ids == p
        row = oh.astype(M.dtype) @ M
        f = jnp.where(oh, 0.0, M[:, k] / row[k])
        return M - f[:, None] * row[None, :], used | oh, piv.at[k].set(p)

    init = (M, varying(jnp.zeros(n, bool), b[0]), varying(jnp.zeros(n, int), b[0]))
    M, _, piv = jax.lax.fori_loop(0, n, step, init)
    return M[piv, n] / M[piv, ids]


def varying(x, like):
    """``x`` made data-dependent on ``like`` (same value): loop carries that start from
    constants must be 'varying' inside ``jax.shard_map``, whose while-loops would
    otherwise treat them as replicated across devices."""
    return jnp.where(like == like, x, x)
