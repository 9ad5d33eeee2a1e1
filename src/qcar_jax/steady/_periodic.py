"""Exact periodic steady state for the harmonic ground input z = z0 cos(omega t).

The periodic orbit is found directly, not by integrating until transients die,
started from the closed-form (asymptotic) steady state when that module is
available, else from the linear frequency response. Two methods, one result type:

* `HarmonicBalance` (default): Newton on the Fourier coefficients of xi = x - xs
  (16 harmonics; the quadratic tire term evaluated alias-free at collocation
  points, exact Jacobian), which is algebraic and cheap; the Floquet multipliers
  come from the variational equation along that orbit, integrated by the
  fourth-order Magnus method (exact for mu1 = 0).
* `Shooting`: Newton on the one-period map of the exact equations, integrated by
  Diffrax together with the 4x4 variational matrix (forward sensitivities) and
  the Fourier quadratures of the orbit (no interpolation); the converged
  monodromy matrix gives the Floquet multipliers. It starts from the HB orbit
  (one integration certifies it) or from the closed form directly. Independent of
  the HB truncation, slower: used as a check and for the benchmark.

Conventions (MODEL.md): xi = x - xs measured from the static equilibrium, x1 the
tire elongation, x2 the sprung-mass position; ``xi(t) = mean + sum_k (c_k cos k w t
+ s_k sin k w t)``. Internally the state is scaled by z0 and integrated in the phase
tau = omega t over [0, 2 pi], so every member of a batch shares one time scale and
one tolerance (relative to z0):

    omega^2 M u'' + omega C u' + Ke u + mu1 z0 u1^2 e1 = f(tau) / z0,   xi = z0 u,

with ' = d/dtau. No host callbacks are used (no ``eqx.error_if``, ``throw=False``
everywhere), so sweeps compile once and are stored in JAX's persistent cache.
"""

from __future__ import annotations

import functools
import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import warn_if_float32
from ..model._car import QuarterCar
from ._harmonics import Harmonics

__all__ = [
    "HarmonicBalance",
    "PeriodicSteadyState",
    "Shooting",
    "periodic_steady_state",
]


# ---------------------------------------------------------------------------
# Methods (static configuration objects)
# ---------------------------------------------------------------------------


class HarmonicBalance(eqx.Module):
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
        n = self.samples or 4 * max(self.harmonics, H)
        return max(n, 3 * max(self.harmonics, H) + 1)


class Shooting(eqx.Module):
    """Shooting: Newton on the one-period map, Diffrax with variational equations.

    ``solver`` a Diffrax solver (default Dopri8), adaptive step with
    ``PIDController(rtol, atol)`` on the z0-scaled state; ``tol`` the Newton
    step tolerance (units of z0, on displacement and on d xi/d(omega t));
    ``max_newton`` iterations (each one integration of 4 + 16 + quadrature
    states over one period); ``max_steps`` solver steps per period (static);
    ``start``: ``"harmonic-balance"`` (default: HB from the start guess, then
    shooting) or ``"guess"`` (shoot directly from the start guess); ``hb`` the HB
    options; ``samples`` orbit samples per period for the tension/escape flags.
    """

    solver: diffrax.AbstractSolver = eqx.field(static=True, default=diffrax.Dopri8())
    rtol: float = eqx.field(static=True, default=1e-11)
    atol: float = eqx.field(static=True, default=1e-12)
    tol: float = eqx.field(static=True, default=1e-10)
    max_newton: int = eqx.field(static=True, default=8)
    max_steps: int = eqx.field(static=True, default=4096)
    start: str = eqx.field(static=True, default="harmonic-balance")
    hb: HarmonicBalance = eqx.field(static=True, default=HarmonicBalance())
    samples: int = eqx.field(static=True, default=64)

    def __check_init__(self):
        if self.start not in ("harmonic-balance", "guess"):
            raise ValueError(f"start must be 'harmonic-balance' or 'guess', got {self.start!r}")


# ---------------------------------------------------------------------------
# Result
# ---------------------------------------------------------------------------


class PeriodicSteadyState(eqx.Module):
    """Periodic steady state for z = z0 cos(omega t) (batch dims ``...`` first).

    Attributes:
        omega: forcing frequency [rad/s]; z0: ground amplitude [m].
        harmonics: `Harmonics` of xi = x - xs [m] (x1 tire elongation, x2 sprung
            mass), H harmonics.
        converged: Newton converged to ``tol`` (units of z0) with a finite orbit.
        stable: converged and all Floquet multipliers inside the unit circle.
        max_floquet: largest Floquet multiplier modulus (NaN if not converged).
        floquet: the four Floquet multipliers (complex, eigenvalues of the
            monodromy matrix of the state (xi1, xi2, xi1', xi2')), sorted by
            decreasing modulus.
        tire_tension: the tire elongation x1 = x1s + xi1 is positive somewhere on
            the orbit (the model's tire pulls on the road; a real one lifts off).
        escaped: the orbit (or the last iterate) leaves the tire potential well
            (crosses the saddle x1 = x1s - kappa/mu1) or is not finite: no periodic
            orbit inside the well was found.
        x1_min, x1_max: extremes of the tire elongation x1 on the orbit [m]
            (paper coordinates, from the unstretched spring).
        state0: (xi1, xi2, xi1_dot, xi2_dot) at t = 0 [m, m/s].
        iterations: shooting Newton iterations (integrations over one period).
        newton_step: size of the last Newton step [units of z0].
        monodromy: (4, 4) monodromy matrix over one period (shooting: of the
            z0-scaled state (u, du/dtau); harmonic balance: of a diagonally balanced
            version of it). Its eigenvalues are ``floquet``.
    """

    omega: jnp.ndarray
    z0: jnp.ndarray
    harmonics: Harmonics
    converged: jnp.ndarray
    stable: jnp.ndarray
    max_floquet: jnp.ndarray
    floquet: jnp.ndarray
    tire_tension: jnp.ndarray
    escaped: jnp.ndarray
    x1_min: jnp.ndarray
    x1_max: jnp.ndarray
    state0: jnp.ndarray
    iterations: jnp.ndarray
    newton_step: jnp.ndarray
    monodromy: jnp.ndarray


# ---------------------------------------------------------------------------
# Model pieces (no eqx.error_if: invalid parameters give NaN and flags)
# ---------------------------------------------------------------------------


class _Point(eqx.Module):
    """Everything one point needs, as arrays (vmappable)."""

    omega: jnp.ndarray
    m1: jnp.ndarray
    m2: jnp.ndarray
    k2: jnp.ndarray
    c2: jnp.ndarray
    kap: jnp.ndarray
    mus: jnp.ndarray  # mu1 * scale
    amp: jnp.ndarray  # z0 / scale (1, or 0 when z0 = 0)
    scale: jnp.ndarray  # z0 (or 1 when z0 = 0)
    x1s: jnp.ndarray
    ulim: jnp.ndarray  # clip of u1 in the quadratic term (3x the saddle distance)
    usad: jnp.ndarray  # signed saddle position in u (inf for mu1 = 0)


def _point(car: QuarterCar, omega, z0) -> _Point:
    omega = jnp.asarray(omega, dtype=float)
    z0 = jnp.asarray(z0, dtype=float)
    x1s, _, kap, ok = car.static_equilibrium_unchecked()  # no host callback
    kap = jnp.where(ok, kap, jnp.nan)
    x1s = jnp.where(ok, x1s, jnp.nan)
    scale = jnp.where(z0 == 0, 1.0, z0)
    amp = z0 / scale
    mus = car.mu1 * scale
    safe = jnp.where(mus == 0, 1.0, mus)
    usad = jnp.where(mus == 0, jnp.inf, -kap / safe)
    ulim = 3.0 * jnp.abs(usad)
    return _Point(omega, car.m1, car.m2, car.k2, car.c2, kap, mus, amp, scale, x1s, ulim, usad)


def _matrices(p: _Point):
    z = jnp.zeros_like(p.m1)
    M = jnp.array([[p.m1, z], [z, p.m2]])
    C = p.c2 * jnp.array([[1.0, -1.0], [-1.0, 1.0]])
    K = jnp.array([[p.kap + p.k2, -p.k2], [-p.k2, p.k2]])
    return M, C, K


def _forcing(p: _Point):
    """(cos, sin) coefficients of f/z0 for each equation, (2, 2)."""
    om = p.omega
    return p.amp * jnp.array([[p.m1 * om**2 - p.k2, p.c2 * om], [p.k2, -p.c2 * om]])


def linear_guess(car: QuarterCar, omega, z0, *, harmonics: int = 1) -> Harmonics:
    """Exact steady state of the linearised system about equilibrium (order 1), as the
    Newton start. Same values as ``qcar_jax.linear_response(car, omega) * z0`` (the
    public function), but computed from the callback-free `_point`, so that the sweep
    program carries no ``eqx.error_if`` and can be persistently cached.

    Solves (Ke - omega^2 M + i omega C) X = F by a 2x2 complex solve; returns the
    `Harmonics` of xi [m] with only the first harmonic non-zero (``harmonics``
    columns). Exact for mu1 = 0. Jittable, vmappable.
    """
    p = _point(car, omega, z0)
    M, C, K = _matrices(p)
    F = _forcing(p)
    Fc = (F[:, 0] - 1j * F[:, 1]) * p.scale  # f = Re(Fc e^{i w t})
    Z = (K - p.omega**2 * M + 1j * p.omega * C).astype(complex)
    det = Z[0, 0] * Z[1, 1] - Z[0, 1] * Z[1, 0]  # 2x2 by Cramer's rule (no LAPACK call)
    X = jnp.stack([Z[1, 1] * Fc[0] - Z[0, 1] * Fc[1], Z[0, 0] * Fc[1] - Z[1, 0] * Fc[0]]) / det
    cos = jnp.zeros((2, harmonics)).at[:, 0].set(X.real)
    sin = jnp.zeros((2, harmonics)).at[:, 0].set(-X.imag)
    return Harmonics(mean=jnp.zeros(2), cos=cos, sin=sin)


def _start_guess(car, omega, z0, H: int, order: int) -> Harmonics:
    """Closed-form start (asymptotic module when present, else linear), H harmonics."""
    if order > 1:
        try:
            from ._asymptotic import asymptotic_steady_state
        except ImportError:
            asymptotic_steady_state = None
        if asymptotic_steady_state is not None:
            h = asymptotic_steady_state(car, omega, z0, order=order).harmonics
            return _pad_harmonics(h, H)
    return linear_guess(car, omega, z0, harmonics=H)


def _pad_harmonics(h: Harmonics, H: int) -> Harmonics:
    Hh = h.cos.shape[-1]
    if Hh >= H:
        return Harmonics(mean=h.mean, cos=h.cos[..., :H], sin=h.sin[..., :H])
    pad = [(0, 0)] * (h.cos.ndim - 1) + [(0, H - Hh)]
    return Harmonics(mean=h.mean, cos=jnp.pad(h.cos, pad), sin=jnp.pad(h.sin, pad))


# coefficient vector layout per channel: [mean, c_1..c_H, s_1..s_H]
def _to_vec(h: Harmonics, scale):
    v = jnp.concatenate([h.mean[:, None], h.cos, h.sin], axis=1)  # (2, 2H+1)
    return (v / scale).reshape(-1)


def _from_vec(c, H: int, scale) -> Harmonics:
    v = c.reshape(2, 2 * H + 1) * scale
    return Harmonics(mean=v[:, 0], cos=v[:, 1 : H + 1], sin=v[:, H + 1 :])


# ---------------------------------------------------------------------------
# Harmonic balance
# ---------------------------------------------------------------------------


def _hb_ops(H: int, N: int):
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


def _hb_system(p: _Point, H: int, N: int):
    """(residual(c, omega), jacobian(c, omega)) of the HB equations, c scaled by z0."""
    T, Tp, D = (jnp.asarray(a) for a in _hb_ops(H, N))
    n = 2 * H + 1
    I = jnp.eye(n)
    e1 = jnp.zeros(n).at[1].set(1.0)
    e1s = jnp.zeros(n).at[H + 1].set(1.0)

    def parts(omega):
        q = eqx.tree_at(lambda t: t.omega, p, omega)
        M, C, K = _matrices(q)
        L = jnp.kron(K, I) + omega * jnp.kron(C, D) + omega**2 * jnp.kron(M, D @ D)
        F = _forcing(q)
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
        dn = 2.0 * p.mus * u1c * (jnp.abs(u1) < p.ulim)
        Jn = Tp @ (dn[:, None] * T)
        return L.at[:n, :n].add(Jn)

    return residual, jacobian, T


def _solve_linear(A, b, lapack: bool = True):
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

    init = (M, _varying(jnp.zeros(n, bool), b[0]), _varying(jnp.zeros(n, int), b[0]))
    M, _, piv = jax.lax.fori_loop(0, n, step, init)
    return M[piv, n] / M[piv, ids]


def _varying(x, like):
    """``x`` made data-dependent on ``like`` (same value): loop carries that start from
    constants must be 'varying' inside ``jax.shard_map``, whose while-loops would
    otherwise treat them as replicated across devices."""
    return jnp.where(like == like, x, x)


def _hb_solve(p: _Point, c0, H: int, hb: HarmonicBalance, lapack: bool = True):
    """Newton on the HB equations from c0; returns (c, converged, step size, iterations)."""
    N = hb.n_samples(H)
    residual, jacobian, _ = _hb_system(p, H, N)

    T = jnp.asarray(_hb_ops(H, N)[0])

    def outside(c):
        u1 = T @ c[: 2 * H + 1]
        return jnp.any(jnp.where(p.mus > 0, u1 < p.usad, u1 > p.usad))

    def cond(s):
        return (~s[3]) & (s[1] < hb.max_iter)

    def body(s):
        c, it, _, _, left = s
        d = _solve_linear(jacobian(c, p.omega), -residual(c, p.omega), lapack)
        dn = jnp.max(jnp.abs(d))
        # limit a wild first step (far start): at most the current size, or 1 (z0)
        lim = jnp.maximum(1.0, jnp.max(jnp.abs(c)))
        ok = jnp.isfinite(dn)
        c = jnp.where(ok, c + d * jnp.minimum(1.0, lim / dn), c)
        left = left | outside(c)
        return c, it + 1, jnp.where(ok, dn, jnp.inf), (dn < hb.tol) | ~ok, left

    v = functools.partial(_varying, like=p.omega)
    init = (c0, v(jnp.array(0)), v(jnp.array(jnp.inf)), v(jnp.array(False)), v(jnp.array(False)))
    c, it, dn, _, left = jax.lax.while_loop(cond, body, init)
    v = c.reshape(2, 2 * H + 1)
    tail = jnp.max(jnp.abs(v[:, jnp.array([H, 2 * H])]))
    conv = (dn < 1e-10) & jnp.all(jnp.isfinite(c)) & (tail <= hb.tail_tol * jnp.max(jnp.abs(v)))
    return c, conv, dn, it, left


def _first_order_matrix(p: _Point, u1):
    """A(tau) of the variational equation for the state (u1, u2, u1', u2')."""
    _, C, K = _matrices(p)
    om = p.omega
    minv = 1.0 / jnp.stack([p.m1, p.m2])
    u1c = jnp.clip(u1, -p.ulim, p.ulim)
    Kt = K.at[0, 0].add(2.0 * p.mus * u1c * (jnp.abs(u1) < p.ulim))
    top = jnp.concatenate([jnp.zeros((2, 2)), jnp.eye(2)], 1)
    bot = jnp.concatenate([-Kt * minv[:, None] / om**2, -C * minv[:, None] / om], 1)
    return jnp.concatenate([top, bot], 0)


def _expm(A, max_squarings: int = 16):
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


def _magnus_monodromy(p: _Point, c, H: int, steps: int):
    """Monodromy matrix along the HB orbit c (fourth-order Magnus, ``steps`` steps),
    returned in the balanced variables (u1, u2, u1'/sigma, u2'/sigma), sigma =
    sqrt(kappa/m1)/omega: a similarity transform, so its eigenvalues are the Floquet
    multipliers, and the exponentials need few squarings."""
    h = 2.0 * np.pi / steps
    g = np.array([0.5 - np.sqrt(3.0) / 6.0, 0.5 + np.sqrt(3.0) / 6.0])
    taus = (np.arange(steps)[:, None] + g[None, :]) * h  # (steps, 2)
    k = np.arange(1, H + 1)
    Tg = np.concatenate(
        [np.ones(taus.shape + (1,)), np.cos(taus[..., None] * k), np.sin(taus[..., None] * k)], -1
    )
    u1 = jnp.asarray(Tg) @ c[: 2 * H + 1]  # (steps, 2)
    sig = jnp.sqrt(p.kap / p.m1) / p.omega
    S = jnp.array([1.0, 1.0, 1.0, 1.0]).at[2:].set(sig)
    bal = S[None, :] / S[:, None]  # S^-1 A S

    def Ab(u):
        return _first_order_matrix(p, u) * bal

    A1, A2 = jax.vmap(Ab)(u1[:, 0]), jax.vmap(Ab)(u1[:, 1])
    Om = 0.5 * h * (A1 + A2) + (np.sqrt(3.0) / 12.0) * h**2 * (A2 @ A1 - A1 @ A2)
    E = _expm(Om)
    return jax.lax.associative_scan(lambda a, b: b @ a, E)[-1]


# ---------------------------------------------------------------------------
# Shooting: one-period map with variational matrix and Fourier quadrature
# ---------------------------------------------------------------------------


def _vector_field(tau, y, args):
    """d/dtau of (state w, variational matrix Phi, Fourier quadratures q)."""
    w, Phi, _ = y
    p, H = args
    om = p.omega
    u1, u2, v1, v2 = w[0], w[1], w[2], w[3]
    u1c = jnp.clip(u1, -p.ulim, p.ulim)
    ct, st = jnp.cos(tau), jnp.sin(tau)
    i1, i2 = 1.0 / (p.m1 * om**2), 1.0 / (p.m2 * om**2)
    fs = p.k2 * (u2 - u1) + p.c2 * om * (v2 - v1)  # suspension force / z0
    g1 = p.amp * ((p.m1 * om**2 - p.k2) * ct + p.c2 * om * st) + fs - p.kap * u1 - p.mus * u1c**2
    g2 = p.amp * (p.k2 * ct - p.c2 * om * st) - fs
    dw = jnp.stack([v1, v2, g1 * i1, g2 * i2])
    kt = p.kap + 2.0 * p.mus * u1c * (jnp.abs(u1) < p.ulim)
    dfs = p.k2 * (Phi[1] - Phi[0]) + p.c2 * om * (Phi[3] - Phi[2])
    dPhi = jnp.stack([Phi[2], Phi[3], (dfs - kt * Phi[0]) * i1, -dfs * i2])
    k = jnp.arange(1, H + 1)
    basis = jnp.concatenate([jnp.full((1,), 0.5), jnp.cos(k * tau), jnp.sin(k * tau)])
    dq = jnp.stack([u1, u2])[:, None] * basis[None, :] / jnp.pi
    return dw, dPhi, dq


def _period_map(p: _Point, w, H: int, sh: Shooting):
    """Integrate one period from w: (w(2pi), monodromy, Fourier coefs (2, 2H+1), u1 samples, ok)."""
    y0 = (w, jnp.eye(4, dtype=w.dtype), jnp.zeros((2, 2 * H + 1), dtype=w.dtype))
    ts = jnp.asarray(2.0 * np.pi * np.arange(sh.samples) / sh.samples)
    saveat = diffrax.SaveAt(
        subs=[diffrax.SubSaveAt(t1=True), diffrax.SubSaveAt(ts=ts, fn=lambda t, y, a: y[0][0])]
    )
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_vector_field),
        sh.solver,
        0.0,
        2.0 * math.pi,
        None,
        y0,
        args=(p, H),
        saveat=saveat,
        stepsize_controller=diffrax.PIDController(rtol=sh.rtol, atol=sh.atol),
        max_steps=sh.max_steps,
        throw=False,
    )
    (w1, Phi, q), u1s = sol.ys
    ok = sol.result == diffrax.RESULTS.successful
    return w1[0], Phi[0], q[0], u1s, ok


def _state_from_vec(c, H: int):
    """Scaled state (u1, u2, u1', u2') at tau = 0 from HB coefficients."""
    v = c.reshape(2, 2 * H + 1)
    k = jnp.arange(1, H + 1)
    u = v[:, 0] + jnp.sum(v[:, 1 : H + 1], axis=1)
    du = jnp.sum(k * v[:, H + 1 :], axis=1)
    return jnp.concatenate([u, du])


def _shoot(p: _Point, w0, H: int, sh: Shooting, max_newton: int, lapack: bool = True):
    """Newton on the period map; returns the outputs of the last evaluated iterate."""
    eye = jnp.eye(4)

    def evaluate(w):
        w1, Phi, q, u1s, ok = _period_map(p, w, H, sh)
        d = _solve_linear(Phi - eye, w - w1, lapack)
        dn = jnp.max(jnp.abs(d))
        ok = ok & jnp.isfinite(dn) & jnp.all(jnp.isfinite(u1s))
        return d, jnp.where(ok, dn, jnp.inf), ok, Phi, q, u1s

    def cond(s):
        return (~s[2]) & (s[1] < max_newton)

    def body(s):
        w, it, _, _, _, _, _, _, _ = s
        d, dn, ok, Phi, q, u1s = evaluate(w)
        done = (dn < sh.tol) | ~ok
        w_next = jnp.where(done, w, w + d)
        return w_next, it + 1, done, dn, ok, w, Phi, q, u1s

    v = functools.partial(_varying, like=p.omega)
    init = (
        w0,
        v(jnp.array(0)),
        v(jnp.array(False)),
        v(jnp.array(jnp.inf)),
        v(jnp.array(False)),
        w0,
        v(jnp.full((4, 4), jnp.nan)),
        v(jnp.full((2, 2 * H + 1), jnp.nan)),
        v(jnp.full((sh.samples,), jnp.nan)),
    )
    _, it, _, dn, ok, w, Phi, q, u1s = jax.lax.while_loop(cond, body, init)
    return w, Phi, q, u1s, dn, ok, it


# ---------------------------------------------------------------------------
# Public entry point
# ---------------------------------------------------------------------------


def _solve(car, omega, z0, c_guess, H: int, method, H_hb: int, lapack: bool = True):
    """Core (scalar point). ``c_guess``: scaled HB coefficients (2 (2 H_hb + 1),).

    Returns (PeriodicSteadyState, scaled HB coefficient vector of the solution)."""
    p = _point(car, omega, z0)
    if isinstance(method, HarmonicBalance):
        hb = method
        c, conv, dn, it, left = _hb_solve(p, c_guess, H_hb, hb, lapack)
        Phi = _magnus_monodromy(p, c, H_hb, hb.floquet_steps)
        harm = _pad_harmonics(_from_vec(c, H_hb, p.scale), H)
        _, _, T = _hb_system(p, H_hb, hb.n_samples(H_hb))
        u1s = T @ c[: 2 * H_hb + 1]
        w = _state_from_vec(c, H_hb)
    else:
        sh = method
        if sh.start == "harmonic-balance":
            c_hb, _, _, _, left = _hb_solve(p, c_guess, H_hb, sh.hb, lapack)
        else:
            c_hb, left = c_guess, jnp.array(False)
        w0 = _state_from_vec(c_hb, H_hb)
        w, Phi, q, u1s, dn, ok, it = _shoot(p, w0, H, sh, sh.max_newton, lapack)
        conv = ok & (dn < sh.tol)
        harm = Harmonics(
            mean=q[:, 0] * p.scale, cos=q[:, 1 : H + 1] * p.scale, sin=q[:, H + 1 :] * p.scale
        )
        c = jnp.where(conv & (it == 1), c_hb, _vec_from_quadrature(q, H, H_hb))
    if lapack:
        mult = jnp.linalg.eigvals(Phi)
        mult = mult[jnp.argsort(-jnp.abs(mult))]
    else:  # filled in on the host from ``monodromy`` (see _sweep)
        mult = jnp.full((4,), jnp.nan, dtype=jnp.result_type(Phi.dtype, jnp.complex64))
    x1 = p.x1s + p.scale * u1s
    out_of_well = jnp.where(p.mus > 0, u1s < p.usad, u1s > p.usad)
    escaped = jnp.any(out_of_well) | ~jnp.all(jnp.isfinite(u1s)) | ~jnp.isfinite(dn)
    converged = conv & ~escaped & jnp.all(jnp.isfinite(Phi))
    escaped = escaped | (left & ~converged)
    maxf = jnp.where(converged, jnp.abs(mult[0]), jnp.nan)
    nanh = jax.tree.map(lambda a: jnp.where(converged, a, jnp.nan), harm)
    state0 = jnp.concatenate([w[:2], w[2:] * p.omega]) * p.scale
    res = PeriodicSteadyState(
        omega=p.omega,
        z0=jnp.asarray(z0, dtype=float),
        harmonics=nanh,
        converged=converged,
        stable=converged & (maxf < 1.0),
        max_floquet=maxf,
        floquet=jnp.where(converged, mult, jnp.nan),
        tire_tension=converged & (jnp.max(x1) > 0),
        escaped=escaped,
        x1_min=jnp.where(converged, jnp.min(x1), jnp.nan),
        x1_max=jnp.where(converged, jnp.max(x1), jnp.nan),
        state0=jnp.where(converged, state0, jnp.nan),
        iterations=it,
        newton_step=dn,
        monodromy=jnp.where(converged, Phi, jnp.nan),
    )
    return res, c


def _vec_from_quadrature(q, H: int, H_hb: int):
    """HB coefficient vector (scaled, H_hb harmonics) from quadrature coefficients (H)."""
    out = jnp.zeros((2, 2 * H_hb + 1))
    Hm = min(H, H_hb)
    out = out.at[:, 0].set(q[:, 0])
    out = out.at[:, 1 : Hm + 1].set(q[:, 1 : Hm + 1])
    out = out.at[:, H_hb + 1 : H_hb + 1 + Hm].set(q[:, H + 1 : H + 1 + Hm])
    return out.reshape(-1)


def _default_method(method):
    if method is None:
        return HarmonicBalance()
    if isinstance(method, str):
        if method in ("shooting",):
            return Shooting()
        if method in ("harmonic-balance", "hb"):
            return HarmonicBalance()
        raise ValueError(f"unknown method {method!r}: use 'shooting' or 'harmonic-balance'")
    if not isinstance(method, (Shooting, HarmonicBalance)):
        raise TypeError(f"method must be Shooting or HarmonicBalance, got {type(method)}")
    return method


def _hb_size(method, H: int) -> int:
    hb = method if isinstance(method, HarmonicBalance) else method.hb
    return max(hb.harmonics, H)


def periodic_steady_state(
    car: QuarterCar,
    omega,
    z0,
    *,
    harmonics: int = 3,
    method: Shooting | HarmonicBalance | str | None = None,
    guess: Harmonics | None = None,
    guess_order: int = 1,
) -> PeriodicSteadyState:
    """Exact periodic steady state for the ground input z = z0 cos(omega t).

    Args:
        car: vehicle (unbatched; use ``jax.vmap`` or `exact_sweep` for batches).
        omega: forcing frequency [rad/s] (> 0); z0: ground amplitude [m].
        harmonics: number H >= 1 of harmonics reported.
        method: `HarmonicBalance` (default: Newton on the Fourier coefficients,
            Floquet multipliers by Magnus integration along the orbit) or
            `Shooting` (Newton on the one-period map integrated by Diffrax with the
            variational matrix; harmonic-balance start by default; slower, an
            independent check). Strings ``"harmonic-balance"``, ``"shooting"``.
        guess: starting `Harmonics` of xi [m] (any number of harmonics); default
            the closed form of order ``guess_order`` (linear response until the
            asymptotic module is available).

    Returns a `PeriodicSteadyState`. Never raises on values: failures are flagged
    (``converged=False``, NaN coefficients). Jittable and vmappable; float64
    strongly recommended (the accuracy target is 1e-9 z0 on the coefficients).
    """
    method = _default_method(method)
    if int(harmonics) < 1:
        raise ValueError(f"harmonics must be >= 1, got {harmonics}")
    H = int(harmonics)
    warn_if_float32(car.k1, jnp.asarray(omega))
    H_hb = _hb_size(method, H)
    c0 = _guess_vec(car, omega, z0, guess, H_hb, guess_order)
    return _solve(car, omega, z0, c0, H, method, H_hb)[0]


def _guess_vec(car, omega, z0, guess, H_hb: int, order: int):
    p = _point(car, omega, z0)
    if guess is None:
        guess = _start_guess(car, omega, z0, H_hb, order)
    return _to_vec(_pad_harmonics(guess, H_hb), p.scale)
