"""Harmonic balance: Newton on the Fourier coefficients of the periodic orbit.

The orbit xi = z0 u of the z0-scaled equations (`._scaled`) is sought as u(tau) = mean +
sum_{k<=H} (c_k cos k tau + s_k sin k tau) per channel; the linear part of the balance of
every harmonic is exact, the tire term is evaluated at N > 3H collocation points per
period (alias-free for the quadratic law, so the Jacobian is exact). The Floquet
multipliers come from the variational equation along the orbit (Magnus, `._magnus`).

The number of harmonics follows the orbit: a point is solved with ``harmonics`` harmonics
and, where Newton converged but the tail (the two highest harmonics) is above
``tail_tol`` times the largest coefficient, solved again with twice as many from the
padded solution, up to ``max_harmonics``; a point whose tail is still too large there is
flagged (``converged=False``), never returned as an orbit.

Newton's method runs on the tire channel alone: the sprung-mass equations are linear, so
per harmonic k their solution is u2_k = (f2_k - L21(k) u1_k) / L22(k) with the complex
dynamic stiffnesses L_ij(k) = K_ij - (k omega)^2 M_ij + i k omega C_ij, and the tire
channel obeys the reduced balance S(k) u1_k + N_k(u1) = f1_k - L12 f2_k / L22 with
S = L11 - L12 L21 / L22. Every Newton step equals the step of the full two-channel system
(the sprung-mass rows are satisfied after each step), in half the unknowns. The tire term's
Jacobian Tp diag(n'(u1)) T is assembled from the 4H + 1 discrete Fourier coefficients of
n'(u1) (a Toeplitz-plus-Hankel matrix), which equals the product to rounding.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._harmonics import pad_harmonics
from ._linear_solve import solve_linear, varying
from ._magnus import monodromy
from ._orbit import AbstractPeriodicMethod, orbit_result
from ._scaled import (
    ScaledPoint,
    from_vec,
    scaled_forcing,
    scaled_matrices,
    scaled_point,
    state_from_vec,
    tire_term,
)


class HarmonicBalance(AbstractPeriodicMethod):
    """Harmonic balance (default method): Newton on the Fourier coefficients.

    The orbit xi(tau) = z0 (mean + sum_k c_k cos k tau + s_k sin k tau) is found by
    Newton's method on the balance of every harmonic, the tire term being evaluated at
    ``samples`` collocation points per period (default 4 x the harmonics, more than 3H
    so it is alias-free: the Jacobian is exact). ``harmonics``: the first truncation
    (at least the reported number); ``max_harmonics``: the largest (the truncation is
    doubled per point while the tail is too large, see the module). ``tol``: Newton step
    tolerance (units of z0); ``max_iter`` iterations; ``tail_tol``: the two highest
    retained harmonics must be below ``tail_tol`` times the largest coefficient,
    otherwise the truncation is doubled, and at ``max_harmonics`` the point is flagged
    ``converged=False``. ``presolve`` (default 0: off): in `exact_sweep`, the first
    truncation's Newton starts from a ``presolve``-harmonic balance solved first
    (`presolved`; e.g. 8: then 1 step at 16 harmonics instead of 3 to 6; see
    docs/sweeps.md, "Performance", for what it buys and costs in compilation).

    Floquet multipliers: the variational equation along the HB orbit is
    integrated by the Magnus method of ``floquet_order`` 6 (three Gauss points per step;
    4: two), ``floquet_steps`` steps per period (a power of two), matrix exponentials;
    exact for mu1 = 0. Against a 2048-step run, the largest multiplier at the default
    (order 6, 32 steps) is within 4e-10 (passenger), 2e-8 (c2 = 50, z0 = 1 cm) and 2e-7
    (c2 = 300, z0 = 3 cm), where order 4 at 64 steps (the default before) was off by
    1e-9, 3e-7 and 3e-5; the matrix entries are within 2e-6 to 1.6e-5 of the largest
    entry (order 4 at 64 steps: 5e-7 to 7e-6; order 6 at 64 steps: 2e-8 to 9e-7).
    """

    harmonics: int = eqx.field(static=True, default=16)
    samples: int = eqx.field(static=True, default=0)
    tol: float = eqx.field(static=True, default=1e-12)
    max_iter: int = eqx.field(static=True, default=40)
    tail_tol: float = eqx.field(static=True, default=1e-11)
    floquet_steps: int = eqx.field(static=True, default=32)
    floquet_order: int = eqx.field(static=True, default=6)
    max_harmonics: int = eqx.field(static=True, default=64)
    presolve: int = eqx.field(static=True, default=0)

    def n_samples(self, H: int) -> int:
        """Collocation points per period for H_hb = H harmonics (> 3 H)."""
        Hh = max(self.harmonics, H)
        n = 4 * Hh if not self.samples else self.samples * Hh // max(self.harmonics, 1)
        return max(n, 3 * Hh + 1)

    def hb_size(self, H: int) -> int:
        return max(self.harmonics, H)

    def levels(self, H: int) -> tuple[int, ...]:
        """The truncations tried for H reported harmonics: hb_size(H), doubled up to
        ``max_harmonics`` (inclusive)."""
        out = [self.hb_size(H)]
        while 2 * out[-1] <= self.max_harmonics:
            out.append(2 * out[-1])
        return tuple(out)

    def at_level(self, Hl: int) -> HarmonicBalance:
        """This method fixed at Hl harmonics (no doubling), same sampling ratio."""
        samples = self.samples * Hl // max(self.harmonics, 1) if self.samples else 0
        return dataclasses.replace(self, harmonics=Hl, max_harmonics=Hl, samples=samples)

    def solve_level(self, car, omega, z0, c_guess, harmonics: int, *, lapack=True, presolve=False):
        """One truncation, hb_size(harmonics): (`SteadyState`, c, more) where ``more``:
        Newton converged but the tail is too large (worth doubling the harmonics).
        ``presolve``: Newton starts from the `presolved` solution (the first level of
        `exact_sweep`)."""
        Hl = self.hb_size(harmonics)
        p = scaled_point(car, omega, z0)
        if presolve:
            c_guess = self.presolved(p, c_guess, Hl, lapack)
        c, ok, dn, it, left = hb_newton(p, c_guess, Hl, self, lapack)
        return self.finish_level(p, z0, c, ok, dn, it, left, harmonics, lapack)

    def finish_level(self, p, z0, c, ok, dn, it, left, harmonics: int, lapack=True):
        """(`SteadyState`, c, more) of the Newton result c at hb_size(harmonics) (see
        `solve_level`): the tail check, the monodromy and the flags."""
        Hl = self.hb_size(harmonics)
        tail = tail_ok(c, Hl, self.tail_tol)
        res = self.result(p, z0, c, Hl, harmonics, ok & tail, dn, it, left, lapack)
        return res, c, ok & ~tail & jnp.all(jnp.isfinite(c))

    def presolved(self, p, c_guess, Hl: int, lapack=True):
        """The start at Hl harmonics refined by a cheaper balance first: Newton at
        ``presolve`` harmonics (< Hl; 4x as many collocation points) from the truncated
        guess, its solution padded with zeros where it converged inside the potential
        well (else ``c_guess``). Newton at Hl then needs 1 to 2 steps instead of 3 to 6;
        the converged orbit is the same (the Hl balance decides it)."""
        Hp = self.presolve
        if not 0 < Hp < Hl:
            return c_guess
        c0 = resize_vec(c_guess, Hl, Hp)
        cp, ok, _, _, left = hb_newton(p, c0, Hp, self.at_level(Hp), lapack)
        return jnp.where(ok & ~left, resize_vec(cp, Hp, Hl), c_guess)

    def result(self, p, z0, c, Hl: int, H: int, conv, dn, it, left, lapack=True):
        """The `SteadyState` (H reported harmonics) of the HB coefficients c (Hl)."""
        Phi = monodromy(p, c, Hl, self.floquet_steps, self.floquet_order)
        harm = pad_harmonics(from_vec(c, Hl, p.scale), H)
        T = jnp.asarray(hb_ops(Hl, self.n_samples(Hl))[0])
        u1s = T @ c[: 2 * Hl + 1]
        w = state_from_vec(c, Hl)
        return orbit_result(p, z0, harm, Phi, u1s, w, conv, dn, it, left, lapack)

    def solve(self, car, omega, z0, c_guess, harmonics: int, *, lapack=True):
        """One point, the harmonics doubled while the tail is too large (``lax.cond``:
        under ``vmap`` every level runs; `exact_sweep` escalates on the host instead).
        The returned coefficients have hb_size(harmonics) harmonics (truncated)."""
        levels = self.levels(harmonics)
        p = scaled_point(car, omega, z0)

        def attempt(i, c0):
            Hl = levels[i]
            c, ok, dn, it, left = hb_newton(p, c0, Hl, self, lapack)
            tail = tail_ok(c, Hl, self.tail_tol)

            def finish(_):
                res = self.result(p, z0, c, Hl, harmonics, ok & tail, dn, it, left, lapack)
                return res, resize_vec(c, Hl, levels[0])

            if i + 1 == len(levels):
                return finish(None)
            more = ok & ~tail & jnp.all(jnp.isfinite(c))
            nxt = functools.partial(attempt, i + 1)
            return jax.lax.cond(more, lambda _: nxt(resize_vec(c, Hl, levels[i + 1])), finish, 0)

        return attempt(0, c_guess)


def resize_vec(c, H_from: int, H_to: int):
    """HB coefficient vector with H_from harmonics padded with zeros / truncated to H_to."""
    v = c.reshape(2, 2 * H_from + 1)
    m = min(H_from, H_to)
    out = jnp.zeros((2, 2 * H_to + 1), dtype=c.dtype)
    out = out.at[:, : m + 1].set(v[:, : m + 1])
    out = out.at[:, H_to + 1 : H_to + 1 + m].set(v[:, H_from + 1 : H_from + 1 + m])
    return out.reshape(-1)


def tail_ratio(c, H: int):
    """Largest coefficient of the two highest harmonics (H - 1, H) over the largest
    coefficient of the vector (both channels)."""
    v = c.reshape(2, 2 * H + 1)
    top = np.array(sorted({max(H - 1, 1), H}))
    tail = jnp.max(jnp.abs(jnp.concatenate([v[:, top], v[:, H + top]], axis=1)))
    return tail / jnp.max(jnp.abs(v))


def tail_ok(c, H: int, tail_tol: float):
    """The truncation resolves the orbit: `tail_ratio` <= tail_tol."""
    return tail_ratio(c, H) <= tail_tol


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

    def nonlin(c):  # the tire beyond kappa u1 (unilateral: zero force in flight)
        nl, dnl = tire_term(p, T @ c[:n])
        return dnl, jnp.concatenate([Tp @ nl, jnp.zeros(n)])

    def residual(c, omega):
        L, Fv = parts(omega)
        return L @ c + nonlin(c)[1] - Fv

    def jacobian(c, omega):
        L, _ = parts(omega)
        # the tire's tangent stiffness beyond kappa (which is in L)
        dn = nonlin(c)[0]
        Jn = Tp @ (dn[:, None] * T)
        return L.at[:n, :n].add(Jn)

    return residual, jacobian, T


def _complex_apply_real(z, x, H: int):
    """Multiply each harmonic of the real one-channel vector x = [mean, c_1..c_H,
    s_1..s_H] by the complex z_k (k = 0..H; a_k = c_k - i s_k, z_0 real)."""
    zr, zi = z.real, z.imag
    c, s = x[1 : H + 1], x[H + 1 :]
    zr1, zi1 = zr[1:], zi[1:]
    return jnp.concatenate([zr[:1] * x[:1], zr1 * c + zi1 * s, zr1 * s - zi1 * c])


def _complex_matrix_real(z, H: int):
    """The dense (2H+1, 2H+1) real matrix of `_complex_apply_real` (z)."""
    n = 2 * H + 1
    ic, is_ = np.arange(1, H + 1), np.arange(H + 1, n)
    A = jnp.zeros((n, n), dtype=z.real.dtype).at[0, 0].set(z.real[0])
    A = A.at[ic, ic].set(z.real[1:]).at[is_, is_].set(z.real[1:])
    return A.at[ic, is_].set(z.imag[1:]).at[is_, ic].set(-z.imag[1:])


@functools.cache
def _toeplitz_hankel(H: int, N: int):
    """(E, idx1, a1, idx2, a2): the tire Jacobian Tp diag(d) T = a1 * F[idx1] + a2 *
    F[idx2] from F = E @ d, the discrete cos (0..2H) and sin (0..2H) coefficients of d."""
    tau = 2.0 * np.pi * np.arange(N) / N
    m = np.arange(2 * H + 1)
    E = np.concatenate([np.cos(np.outer(m, tau)), np.sin(np.outer(m, tau))], 0) / N
    n = 2 * H + 1
    kind = np.array([0] + [1] * H + [2] * H)  # 0 mean, 1 cos, 2 sin
    order = np.concatenate([[0], np.arange(1, H + 1), np.arange(1, H + 1)])
    idx1, a1, idx2, a2 = (
        np.zeros((n, n), int),
        np.zeros((n, n)),
        np.zeros((n, n), int),
        np.zeros((n, n)),
    )
    S = 2 * H + 1  # offset of the sin coefficients in F

    def cosf(j):
        return abs(j), 1.0

    def sinf(j):  # sin(j) = sign(j) sin|j|
        return S + abs(j), float(np.sign(j))

    for i in range(n):
        for j in range(n):
            k, lo = order[i], order[j]
            w = 1.0 if kind[i] == 0 else 2.0
            # product of the row's and the column's basis functions as 1/2 (f(k-l) +- f(k+l))
            ki, kj = kind[i], kind[j]
            if ki != 2 and kj != 2:  # cos k cos l (mean = cos 0)
                t1, t2, s2 = cosf(k - lo), cosf(k + lo), 1.0
            elif ki == 2 and kj == 2:  # sin k sin l = 1/2 (cos(k-l) - cos(k+l))
                t1, t2, s2 = cosf(k - lo), cosf(k + lo), -1.0
            elif ki == 2:  # sin k cos l = 1/2 (sin(k+l) + sin(k-l))
                t1, t2, s2 = sinf(k - lo), sinf(k + lo), 1.0
            else:  # cos k sin l = 1/2 (sin(k+l) - sin(k-l))
                t1, t2, s2 = sinf(lo - k), sinf(k + lo), 1.0
            idx1[i, j], a1[i, j] = t1[0], 0.5 * w * t1[1]
            idx2[i, j], a2[i, j] = t2[0], 0.5 * w * s2 * t2[1]
    return E, idx1, a1, idx2, a2


def tire_jacobian(d, H: int, N: int):
    """Tp diag(d) T (the tire term's Jacobian on one channel) from the N samples d."""
    E, idx1, a1, idx2, a2 = _toeplitz_hankel(H, N)
    F = jnp.asarray(E) @ d
    return jnp.asarray(a1) * F[idx1] + jnp.asarray(a2) * F[idx2]


def reduced_system(p: ScaledPoint, H: int, N: int):
    """(residual(c1), jacobian(c1), u2_of(c1)) of the balance reduced to the tire channel
    (see the module): ``u2_of`` gives the sprung-mass coefficients solving their linear
    equations for the tire-channel coefficients c1."""
    T, Tp, _ = (jnp.asarray(a) for a in hb_ops(H, N))
    M, C, K = scaled_matrices(p)
    kw = p.omega * jnp.arange(H + 1)
    L = K[:, :, None] - kw**2 * M[:, :, None] + 1j * kw * C[:, :, None]  # (2, 2, H+1)
    F = scaled_forcing(p)
    f = jnp.zeros((2, H + 1), dtype=L.dtype).at[:, 1].set(F[:, 0] - 1j * F[:, 1])
    S = L[0, 0] - L[0, 1] * L[1, 0] / L[1, 1]
    f1 = f[0] - L[0, 1] * f[1] / L[1, 1]
    G = -L[1, 0] / L[1, 1]
    f2 = f[1] / L[1, 1]
    A = _complex_matrix_real(S, H)
    ones = jnp.ones(2 * H + 1)
    f1v = _complex_apply_real(f1, ones.at[H + 1 :].set(0.0), H)  # (Re f1, -Im f1) at k = 1
    f2v = _complex_apply_real(f2, ones.at[H + 1 :].set(0.0), H)

    def residual(c1):
        return A @ c1 + Tp @ tire_term(p, T @ c1)[0] - f1v

    def jacobian(c1):
        return A + tire_jacobian(tire_term(p, T @ c1)[1], H, N)

    def u2_of(c1):
        return _complex_apply_real(G, c1, H) + f2v

    return residual, jacobian, u2_of


#: Newton stops without a confirming iteration once a step below this (z0) predicts, by
#: quadratic convergence from the last two steps, an error below ``tol`` (`hb_newton`)
QUADRATIC_BELOW = 1e-5


def newton_converged(c, dn):
    """Newton's verdict on its last iterate c with last step (or predicted error) dn."""
    return (dn < 1e-10) & jnp.all(jnp.isfinite(c))


class NewtonState(eqx.Module):
    """Where a (possibly interrupted) `hb_newton` stands, per point: ``it`` iterations
    done, ``dn`` the last step (or its predicted error), ``left`` an iterate left the
    potential well, ``pending``: stopped by the call's iteration cap (not converged, not
    failed, below ``max_iter``), so a later call can go on from here."""

    it: jnp.ndarray
    dn: jnp.ndarray
    left: jnp.ndarray
    pending: jnp.ndarray

    @classmethod
    def start(cls, like) -> NewtonState:
        """Before the first iteration, shaped like ``like`` (and data-dependent on it,
        `varying`: loop carries inside ``jax.shard_map``)."""
        v = functools.partial(varying, like=like)
        zero = jnp.zeros(jnp.shape(like), int)
        return cls(v(zero), v(jnp.full(zero.shape, jnp.inf)), v(zero < 0), v(zero == 0))


def hb_newton(
    p: ScaledPoint,
    c0,
    H: int,
    hb: HarmonicBalance,
    lapack: bool = True,
    *,
    state: NewtonState | None = None,
    cap=None,
):
    """Newton on the HB equations from c0 (reduced to the tire channel, the same steps as
    on both channels); returns (c, Newton converged, step size, iterations, left: an
    iterate left the tire potential well). No tail check (`tail_ok`). With ``cap``
    (iterations, may be traced) it returns (c, ok, `NewtonState`) and stops at ``cap``
    iterations in all; ``state`` goes on from an earlier capped call (``c0`` its c): the
    iterates are those of one uninterrupted run (`exact_sweep` runs the few points that
    need many iterations in small batches this way).

    Converged: a step below ``hb.tol``, or a step dn_k below `QUADRATIC_BELOW` (after at
    least one earlier step) whose predicted error C dn_k^2, C = max(1, dn_k / dn_{k-1}^2),
    is below ``hb.tol``; the step size returned is then that predicted error. This saves
    the confirming iteration: 4 -> 3 on 83 % of the points of a 1000-point sweep."""
    N = hb.n_samples(H)
    n = 2 * H + 1
    residual, jacobian, u2_of = reduced_system(p, H, N)
    T = jnp.asarray(hb_ops(H, N)[0])
    limit = hb.max_iter if cap is None else jnp.minimum(cap, hb.max_iter)

    def outside(c):
        u1 = T @ c[:n]
        return jnp.any(jnp.where(p.mus > 0, u1 < p.usad, u1 > p.usad))

    def cond(s):
        return (~s[3]) & (s[1] < limit)

    def body(s):
        c, it, dn_prev, _, left = s
        c1 = c[:n]
        d1 = solve_linear(jacobian(c1), -residual(c1), lapack)
        d = jnp.concatenate([d1, u2_of(c1 + d1) - c[n:]])
        dn = jnp.max(jnp.abs(d))
        # limit a wild first step (far start): at most the current size, or 1 (z0)
        lim = jnp.maximum(1.0, jnp.max(jnp.abs(c)))
        ok = jnp.isfinite(dn)
        c = jnp.where(ok, c + d * jnp.minimum(1.0, lim / dn), c)
        left = left | outside(c)
        # quadratic convergence: the iterate just made is C dn^2 from the orbit, with
        # C = max(1, dn / dn_prev^2) measured on the last two steps; once that is below
        # tol the confirming iteration (a step below tol) is skipped (`QUADRATIC_BELOW`)
        C = jnp.maximum(1.0, dn / jnp.where(it > 0, dn_prev, jnp.inf) ** 2)
        quad = ok & (it > 0) & (dn < QUADRATIC_BELOW) & (C * dn**2 < hb.tol)
        dn_out = jnp.where(ok, jnp.where(quad & (dn >= hb.tol), C * dn**2, dn), jnp.inf)
        return c, it + 1, dn_out, (dn < hb.tol) | quad | ~ok, left

    state = NewtonState.start(p.omega) if state is None else state
    init = (c0, state.it, state.dn, ~state.pending, state.left)
    c, it, dn, done, left = jax.lax.while_loop(cond, body, init)
    ok = newton_converged(c, dn)
    if cap is None:
        return c, ok, dn, it, left
    return c, ok, NewtonState(it, dn, left, ~done & (it < hb.max_iter))


def hb_solve(p: ScaledPoint, c0, H: int, hb: HarmonicBalance, lapack: bool = True):
    """Newton on the HB equations from c0 at H harmonics; returns (c, converged: Newton
    converged and the tail resolved, step size, iterations, left: an iterate left the
    tire potential well)."""
    c, ok, dn, it, left = hb_newton(p, c0, H, hb, lapack)
    return c, ok & tail_ok(c, H, hb.tail_tol), dn, it, left
