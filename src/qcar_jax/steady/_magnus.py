"""The Magnus monodromy of `._floquet` arranged for batches: vectorised small products.

`monodromy` gives the same matrix as `._floquet.magnus_monodromy` (sixth- or fourth-order
Magnus, Gauss points per step, ``steps`` exponentials; balanced variables), to rounding, at a
fraction of the cost in batched sweeps (8x measured on 1000 points): the 4 x 4 products
are broadcast multiply-adds on arrays whose trailing axes are the steps (and, under
``vmap``, the batch), which XLA:CPU vectorises, instead of many tiny matrix products;
the exponential is a degree-12 Taylor polynomial evaluated by Paterson-Stockmeyer (6
products, not 12) with only as many squarings as the largest step needs; the product of
the steps is a pairwise tree (log2(steps) levels). No LAPACK call. The variational matrix
is `first_order_matrix`, so the contact model and the tire law stay in one place.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from ._floquet import magnus_exponent, magnus_gauss_matrices
from ._scaled import ScaledPoint

#: 1 / k! for the degree-12 Taylor polynomial of the exponential
_INV_FACT = [1.0 / math.factorial(k) for k in range(13)]


def matmul_unrolled(a, b):
    """a @ b for matrices stored as (n, n, ...) (matrix axes first, any trailing axes): one
    broadcast multiply and a sum over k, which XLA fuses into a loop over the trailing
    axes (fast to run and to compile, unlike tiny dot products or 64 written-out terms)."""
    return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)


def expm_unrolled(A, max_squarings: int = 16):
    """exp(A) for matrices stored as (n, n, ...): scaling and squaring, |A / 2^s|_1 <= 1/2,
    degree-12 Taylor (truncation below 1e-14 relative), squarings only up to the largest s."""
    n = A.shape[0]
    nrm = jnp.max(jnp.sum(jnp.abs(A), axis=0), axis=0)
    s = jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(nrm, 1e-300) / 0.5)), 0, max_squarings)
    B = A / 2.0**s
    eye = jnp.eye(n, dtype=A.dtype).reshape((n, n) + (1,) * (A.ndim - 2))
    B2 = matmul_unrolled(B, B)
    B3 = matmul_unrolled(B2, B)
    B4 = matmul_unrolled(B2, B2)
    f = _INV_FACT

    def block(j):
        return f[4 * j] * eye + f[4 * j + 1] * B + f[4 * j + 2] * B2 + f[4 * j + 3] * B3

    E = block(1) + matmul_unrolled(B4, block(2) + f[12] * B4)
    E = block(0) + matmul_unrolled(B4, E)

    def body(st):
        i, E = st
        return i + 1.0, jnp.where(i < s, matmul_unrolled(E, E), E)

    return jax.lax.while_loop(lambda st: st[0] < jnp.max(s), body, (jnp.zeros_like(s[0]), E))[1]


def product_unrolled(E):
    """E[..., steps-1] @ ... @ E[..., 0] for (n, n, steps) (steps a power of two)."""
    while E.shape[2] > 1:
        E = matmul_unrolled(E[:, :, 1::2], E[:, :, 0::2])
    return E[:, :, 0]


def monodromy(p: ScaledPoint, c, H: int, steps: int, order: int = 6):
    """Monodromy matrix along the HB orbit c (H harmonics), balanced variables: the same
    as `magnus_monodromy` (see there); ``steps`` a power of two, ``order`` 4 or 6."""
    if steps & (steps - 1):
        raise ValueError(f"floquet_steps must be a power of two, got {steps}")
    h, A = magnus_gauss_matrices(p, c, H, steps, order)
    A = [jnp.moveaxis(a, 0, -1) for a in A]  # (4, 4, steps)
    return product_unrolled(expm_unrolled(magnus_exponent(h, A, matmul_unrolled)))
