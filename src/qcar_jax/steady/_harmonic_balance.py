"""Harmonic balance: Newton on the Fourier coefficients of the periodic orbit.

The orbit xi = z0 u of the z0-scaled equations (`._scaled`) is sought as u(tau) = mean +
sum_{k<=H} (c_k cos k tau + s_k sin k tau) per channel; the linear part of the balance of
every harmonic is exact, the quadratic tire term is evaluated at N > 3H collocation points
per period (alias-free, so the Jacobian is exact). The Floquet multipliers come from the
variational equation along the orbit (`._floquet`, Magnus).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model._equations import tire_increment_stiffness
from ._floquet import magnus_monodromy
from ._harmonics import pad_harmonics
from ._linear_solve import solve_linear, varying
from ._orbit import AbstractPeriodicMethod, orbit_result
from ._scaled import (
    ScaledPoint,
    from_vec,
    scaled_forcing,
    scaled_matrices,
    scaled_point,
    state_from_vec,
)


class HarmonicBalance(AbstractPeriodicMethod):
    """Harmonic balance (default method): Newton on the Fourier coefficients.

    The orbit xi(tau) = z0 (mean + sum_k c_k cos k tau + s_k sin k tau) with
    ``harmonics`` retained harmonics (internally; at least the reported number) is
    found by Newton's method on the balance of every harmonic, the quadratic tire
    term being evaluated at ``samples`` collocation points per period (default
    4 * harmonics, more than 3H so it is alias-free: the Jacobian is exact).
    ``tol``: Newton step tolerance (units of z0); ``max_iter`` iterations;
    ``tail_tol``: the highest retained harmonic must be below ``tail_tol`` times
    the largest coefficient, otherwise the truncation is not trusted and the point
    is flagged ``converged=False`` (raise ``harmonics``).

    Floquet multipliers: the variational equation along the HB orbit is
    integrated by the fourth-order Magnus method (two Gauss points per step,
    ``floquet_steps`` steps per period, matrix exponentials), which is exact for
    mu1 = 0 and agrees with the shooting monodromy to ~1e-9 at 64 steps.
    """

    harmonics: int = eqx.field(static=True, default=16)
    samples: int = eqx.field(static=True, default=0)
    tol: float = eqx.field(static=True, default=1e-12)
    max_iter: int = eqx.field(static=True, default=40)
    tail_tol: float = eqx.field(static=True, default=1e-11)
    floquet_steps: int = eqx.field(static=True, default=64)

    def n_samples(self, H: int) -> int:
        """Collocation points per period for H_hb = H harmonics (> 3 H)."""
        n = self.samples or 4 * max(self.harmonics, H)
        return max(n, 3 * max(self.harmonics, H) + 1)

    def hb_size(self, H: int) -> int:
        return max(self.harmonics, H)

    def solve(self, car, omega, z0, c_guess, harmonics: int, *, lapack=True):
        H, H_hb = harmonics, self.hb_size(harmonics)
        p = scaled_point(car, omega, z0)
        c, conv, dn, it, left = hb_solve(p, c_guess, H_hb, self, lapack)
        Phi = magnus_monodromy(p, c, H_hb, self.floquet_steps)
        harm = pad_harmonics(from_vec(c, H_hb, p.scale), H)
        T = jnp.asarray(hb_ops(H_hb, self.n_samples(H_hb))[0])
        u1s = T @ c[: 2 * H_hb + 1]
        w = state_from_vec(c, H_hb)
        res = orbit_result(p, z0, harm, Phi, u1s, w, conv, dn, it, left, lapack)
        return res, c


def hb_ops(H: int, N: int):
    """(T, Tp, D): synthesis at N collocation points (N, 2H+1), analysis (2H+1, N) and
    d/dtau (2H+1, 2H+1) on one channel's coefficients [mean, c_1..c_H, s_1..s_H]."""
    tau = 2.0 * np.pi * np.arange(N) / N
    k = np.arange(1, H + 1)
    T = np.concatenate([np.ones((N, 1)), np.cos(np.outer(tau, k)), np.sin(np.outer(tau, k))], 1)
    Tp = np.concatenate(
        [
            np.ones((1, N)) / N,
            2.0 / N * np.cos(np.outer(k, tau)),
            2.0 / N * np.sin(np.outer(k, tau)),
        ],
        0,
    )
    D = np.zeros((2 * H + 1, 2 * H + 1))
    D[1 + np.arange(H), H + 1 + np.arange(H)] = k
    D[H + 1 + np.arange(H), 1 + np.arange(H)] = -k
    return T, Tp, D


def hb_system(p: ScaledPoint, H: int, N: int):
    """(residual(c, omega), jacobian(c, omega), T) of the HB equations, c scaled by z0."""
    T, Tp, D = (jnp.asarray(a) for a in hb_ops(H, N))
    n = 2 * H + 1
    I = jnp.eye(n)
    e1 = jnp.zeros(n).at[1].set(1.0)
    e1s = jnp.zeros(n).at[H + 1].set(1.0)

    def parts(omega):
        q = eqx.tree_at(lambda t: t.omega, p, omega)
        M, C, K = scaled_matrices(q)
        L = jnp.kron(K, I) + omega * jnp.kron(C, D) + omega**2 * jnp.kron(M, D @ D)
        F = scaled_forcing(q)
        Fv = jnp.concatenate([F[0, 0] * e1 + F[0, 1] * e1s, F[1, 0] * e1 + F[1, 1] * e1s])
        return L, Fv

    def nonlin(c):
        u1 = T @ c[:n]
        u1c = jnp.clip(u1, -p.ulim, p.ulim)
        return u1, u1c, jnp.concatenate([Tp @ (p.mus * u1c**2), jnp.zeros(n)])

    def residual(c, omega):
        L, Fv = parts(omega)
        return L @ c + nonlin(c)[2] - Fv

    def jacobian(c, omega):
        L, _ = parts(omega)
        u1, u1c, _ = nonlin(c)
        # the tire's tangent stiffness beyond kappa (which is in L)
        dn = tire_increment_stiffness(0.0, p.mus, u1c * (jnp.abs(u1) < p.ulim))
        Jn = Tp @ (dn[:, None] * T)
        return L.at[:n, :n].add(Jn)

    return residual, jacobian, T


def hb_solve(p: ScaledPoint, c0, H: int, hb: HarmonicBalance, lapack: bool = True):
    """Newton on the HB equations from c0; returns (c, converged, step size, iterations,
    left: an iterate left the tire potential well)."""
    N = hb.n_samples(H)
    residual, jacobian, _ = hb_system(p, H, N)

    T = jnp.asarray(hb_ops(H, N)[0])

    def outside(c):
        u1 = T @ c[: 2 * H + 1]
        return jnp.any(jnp.where(p.mus > 0, u1 < p.usad, u1 > p.usad))

    def cond(s):
        return (~s[3]) & (s[1] < hb.max_iter)

    def body(s):
        c, it, _, _, left = s
        d = solve_linear(jacobian(c, p.omega), -residual(c, p.omega), lapack)
        dn = jnp.max(jnp.abs(d))
        # limit a wild first step (far start): at most the current size, or 1 (z0)
        lim = jnp.maximum(1.0, jnp.max(jnp.abs(c)))
        ok = jnp.isfinite(dn)
        c = jnp.where(ok, c + d * jnp.minimum(1.0, lim / dn), c)
        left = left | outside(c)
        return c, it + 1, jnp.where(ok, dn, jnp.inf), (dn < hb.tol) | ~ok, left

    v = functools.partial(varying, like=p.omega)
    init = (c0, v(jnp.array(0)), v(jnp.array(jnp.inf)), v(jnp.array(False)), v(jnp.array(False)))
    c, it, dn, _, left = jax.lax.while_loop(cond, body, init)
    v = c.reshape(2, 2 * H + 1)
    tail = jnp.max(jnp.abs(v[:, jnp.array([H, 2 * H])]))
    conv = (dn < 1e-10) & jnp.all(jnp.isfinite(c)) & (tail <= hb.tail_tol * jnp.max(jnp.abs(v)))
    return c, conv, dn, it, left
