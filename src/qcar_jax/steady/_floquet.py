"""Floquet multipliers of a periodic orbit: the monodromy matrix by the Magnus method.

The variational equation of the z0-scaled equations (`._scaled`) along an orbit, for the
state (u1, u2, u1', u2'), is integrated over one period by the sixth-order Magnus
method (three Gauss points per step, matrix exponentials; the fourth-order method with two
points is kept as an option), which is exact for mu1 = 0; at the default 32 steps the
largest multiplier is within 4e-10 to 2e-7 of a 2048-step run (passenger to a lightly
damped car at 3 cm), where the fourth-order method at 64 steps was off by 1e-9 to 3e-5
(`HarmonicBalance` gives the figures). Matrix products only (no LAPACK
call) except the eigenvalues of `floquet_multipliers`.

Unilateral contact: the tire force is continuous at lift-off and touchdown (u1 = gap), only
its derivative jumps, so the variational equation has a piecewise Jacobian (tire stiffness
0 in flight) and the monodromy needs no saltation matrix at transversal switches. Magnus
steps that straddle a switch are only first-order accurate there: along an orbit with
flight phases these multipliers are approximate (`Shooting` locates the switches).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..model._equations import tire_increment_stiffness
from ._scaled import ScaledPoint, scaled_matrices


def first_order_matrix(p: ScaledPoint, u1):
    """A(tau) of the variational equation for the state (u1, u2, u1', u2')."""
    _, C, K = scaled_matrices(p)
    om = p.omega
    minv = 1.0 / jnp.stack([p.m1, p.m2])
    u1c = jnp.clip(u1, -p.ulim, p.ulim) * (jnp.abs(u1) < p.ulim)
    kt = tire_increment_stiffness(p.kap, p.mus, u1c)
    if p.unilateral:  # the piecewise Jacobian: no tire stiffness in flight
        kt = jnp.where(u1 > p.gap, 0.0, kt)
    Kt = K.at[0, 0].set(kt + p.k2)
    top = jnp.concatenate([jnp.zeros((2, 2)), jnp.eye(2)], 1)
    bot = jnp.concatenate([-Kt * minv[:, None] / om**2, -C * minv[:, None] / om], 1)
    return jnp.concatenate([top, bot], 0)


def expm(A, max_squarings: int = 16):
    """Matrix exponential of small matrices (..., n, n) by scaling and squaring with a
    degree-12 Taylor polynomial (|A / 2^s|_1 <= 1/2: truncation below 1e-14 relative).
    Matrix products only (no LAPACK call), so it batches and shards well."""
    nrm = jnp.max(jnp.sum(jnp.abs(A), axis=-2), axis=-1)
    s = jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(nrm, 1e-300) / 0.5)), 0, max_squarings)
    B = A / (2.0**s)[..., None, None]
    eye = jnp.broadcast_to(jnp.eye(A.shape[-1], dtype=A.dtype), A.shape)
    E = eye
    for k in range(12, 0, -1):  # Horner: I + B/1 (I + B/2 (I + ...))
        E = eye + (B @ E) / k

    def square(i, E):
        return jnp.where((i < s)[..., None, None], E @ E, E)

    return jax.lax.fori_loop(0, max_squarings, square, E)


#: Gauss-Legendre nodes on [0, 1] of the Magnus methods, by order
GAUSS_NODES = {
    4: (0.5 - np.sqrt(3.0) / 6.0, 0.5 + np.sqrt(3.0) / 6.0),
    6: (0.5 - np.sqrt(15.0) / 10.0, 0.5, 0.5 + np.sqrt(15.0) / 10.0),
}


def magnus_gauss_matrices(p: ScaledPoint, c, H: int, steps: int, order: int = 6):
    """(h, [A_1, ..]): the step 2 pi / ``steps`` and the balanced first-order matrices
    S^-1 A S (``(steps, 4, 4)`` each) at the Gauss points (`GAUSS_NODES`: two for
    ``order`` 4, three for 6) of every step along the HB orbit c (H harmonics), S =
    diag(1, 1, sigma, sigma), sigma = sqrt(kappa/m1)/omega. The one sampling of the
    variational equation behind both Magnus monodromies."""
    if order not in GAUSS_NODES:
        raise ValueError(f"floquet_order must be 4 or 6, got {order}")
    h = 2.0 * np.pi / steps
    g = np.array(GAUSS_NODES[order])
    taus = (np.arange(steps)[:, None] + g[None, :]) * h  # (steps, nodes)
    k = np.arange(1, H + 1)
    Tg = np.concatenate(
        [np.ones(taus.shape + (1,)), np.cos(taus[..., None] * k), np.sin(taus[..., None] * k)], -1
    )
    u1 = jnp.asarray(Tg) @ c[: 2 * H + 1]  # (steps, nodes)
    sig = jnp.sqrt(p.kap / p.m1) / p.omega
    S = jnp.array([1.0, 1.0, 1.0, 1.0]).at[2:].set(sig)
    bal = S[None, :] / S[:, None]  # S^-1 A S

    def Ab(u):
        return first_order_matrix(p, u) * bal

    return h, [jax.vmap(Ab)(u1[:, j]) for j in range(len(g))]


#: the order-4 Magnus commutator coefficient sqrt(3) / 12 (`magnus_exponent`)
MAGNUS4_COMMUTATOR = np.sqrt(3.0) / 12.0


def commutator(a, b):
    """[a, b] = a b - b a of matrices (or stacks of them)."""
    return a @ b - b @ a


def magnus_exponent(h, A):
    """The Magnus exponent Omega of one step of length h from the matrices ``A`` at its
    Gauss points (`magnus_gauss_matrices`).

    Order 4 (two points): Omega = h/2 (A1 + A2) + sqrt(3)/12 h^2 [A2, A1].
    Order 6 (three points; Blanes, Casas & Ros, BIT 40 (2000), and Blanes et al., Phys.
    Rep. 470 (2009), eq. (253)): a1 = h A2, a2 = sqrt(15) h/3 (A3 - A1), a3 = 10 h/3
    (A3 - 2 A2 + A1), C1 = [a1, a2], C2 = -1/60 [a1, 2 a3 + C1], Omega = a1 + a3/12 +
    1/240 [-20 a1 - a3 + C1, a2 + C2]."""
    if len(A) == 2:
        A1, A2 = A
        return 0.5 * h * (A1 + A2) + MAGNUS4_COMMUTATOR * h**2 * commutator(A2, A1)
    A1, A2, A3 = A
    a1 = h * A2
    a2 = (np.sqrt(15.0) * h / 3.0) * (A3 - A1)
    a3 = (10.0 * h / 3.0) * (A3 - 2.0 * A2 + A1)
    C1 = commutator(a1, a2)
    C2 = -(1.0 / 60.0) * commutator(a1, 2.0 * a3 + C1)
    return a1 + a3 / 12.0 + (1.0 / 240.0) * commutator(-20.0 * a1 - a3 + C1, a2 + C2)


def magnus_monodromy(p: ScaledPoint, c, H: int, steps: int, order: int = 6):
    """Monodromy matrix along the HB orbit c (Magnus of ``order`` 4 or 6, ``steps``
    steps), returned in the balanced variables (u1, u2, u1'/sigma, u2'/sigma), sigma =
    sqrt(kappa/m1)/omega: a similarity transform, so its eigenvalues are the Floquet
    multipliers, and the exponentials need few squarings."""
    h, A = magnus_gauss_matrices(p, c, H, steps, order)
    E = expm(magnus_exponent(h, A))
    return jax.lax.associative_scan(lambda a, b: b @ a, E)[-1]


def floquet_multipliers(Phi, lapack: bool = True):
    """The four Floquet multipliers (eigenvalues of the monodromy ``Phi``), by decreasing
    modulus. ``lapack=False``: NaN (no eig call; `exact_sweep` fills them in on the host)."""
    if lapack:
        mult = jnp.linalg.eigvals(Phi)
        return mult[jnp.argsort(-jnp.abs(mult))]
    return jnp.full((4,), jnp.nan, dtype=jnp.result_type(Phi.dtype, jnp.complex64))
