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
import numpy as np

from ._floquet import MAGNUS4_COMMUTATOR, commutator, magnus_gauss_matrices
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


def rank_one_exponent(h, A0, d, order: int = 6):
    """The Magnus exponent of every step (4, 4, steps) for A(tau) = A0 + d(tau) E with
    E = e_2 e_0^T (only the tire row's u1 entry varies along the orbit: the tangent tire
    stiffness, `first_order_matrix`): ``d`` the variations at the Gauss points, a list of
    (steps,) arrays. The commutators of `magnus_exponent` are then scalar multiples of a
    few constant matrices, G = [A0, E], P = [A0, G], Q = [E, G] and their commutators,
    formed once per orbit: Omega is a linear combination of 4 x 4 constant matrices with
    per-step coefficients (the same matrix as `magnus_exponent`, to rounding)."""
    E = jnp.zeros((4, 4), dtype=A0.dtype).at[2, 0].set(1.0)
    G = commutator(A0, E)

    def comb(terms):  # sum of coefficient (steps,) x constant matrix (4, 4) -> (4, 4, steps)
        return sum(M[:, :, None] * k[None, None, :] for k, M in terms)

    if order == 4:
        d1, d2 = d
        one = jnp.ones_like(d1)
        return comb(
            [(h * one, A0), (0.5 * h * (d1 + d2), E), (MAGNUS4_COMMUTATOR * h**2 * (d1 - d2), G)]
        )
    d1, d2, d3 = d
    one = jnp.ones_like(d1)
    P, Q = commutator(A0, G), commutator(E, G)
    a2 = (np.sqrt(15.0) * h / 3.0) * (d3 - d1)
    a3 = (10.0 * h / 3.0) * (d3 - 2.0 * d2 + d1)
    # X = -20 a1 - a3 E + C1 on (A0, E, G); Y = a2 E + C2 on (E, G, P, Q) (`magnus_exponent`)
    x = [(-20.0 * h * one, A0), (-20.0 * h * d2 - a3, E), (h * a2, G)]
    y = [(a2, E), (-h * a3 / 30.0, G), (-(h**2) * a2 / 60.0, P), (-(h**2) * a2 * d2 / 60.0, Q)]
    xy = [(kx * ky, commutator(Mx, My)) for kx, Mx in x for ky, My in y]
    return comb([(h * one, A0), (h * d2 + a3 / 12.0, E)] + [(k / 240.0, M) for k, M in xy])


def monodromy(p: ScaledPoint, c, H: int, steps: int, order: int = 6):
    """Monodromy matrix along the HB orbit c (H harmonics), balanced variables: the same
    as `magnus_monodromy` (see there), with the exponents of `rank_one_exponent`;
    ``steps`` a power of two, ``order`` 4 or 6."""
    if steps & (steps - 1):
        raise ValueError(f"floquet_steps must be a power of two, got {steps}")
    h, A = magnus_gauss_matrices(p, c, H, steps, order)
    A0 = A[0][0].at[2, 0].set(0.0)  # the constant part (every entry but [2, 0])
    Om = rank_one_exponent(h, A0, [a[:, 2, 0] for a in A], order)
    return product_unrolled(expm_unrolled(Om))
