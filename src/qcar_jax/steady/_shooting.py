"""Shooting: Newton on the one-period map of the exact (z0-scaled) equations.

One period is integrated by Diffrax together with the 4x4 variational matrix (forward
sensitivities) and the Fourier quadratures of the orbit (no interpolation); the converged
monodromy matrix gives the Floquet multipliers. Started from the harmonic-balance orbit
(one integration then certifies it) or from the closed form directly. Independent of the
HB truncation, slower: a check, and the benchmark's reference.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model._equations import tire_increment_stiffness
from ._contact_shooting import contact_shoot, flight_summary, start_switches
from ._harmonic_balance import HarmonicBalance, hb_solve
from ._harmonics import Harmonics
from ._linear_solve import solve_linear, varying
from ._orbit import AbstractPeriodicMethod, orbit_result
from ._result import where_result
from ._scaled import ScaledPoint, scaled_forcing, scaled_point, state_from_vec, vec_from_quadrature

if TYPE_CHECKING:
    import diffrax


class Shooting(AbstractPeriodicMethod):
    """Shooting: Newton on the one-period map, Diffrax with variational equations.

    ``solver`` a Diffrax solver (default None: Dopri8), adaptive step with
    ``PIDController(rtol, atol)`` on the z0-scaled state; ``tol`` the Newton
    step tolerance (units of z0, on displacement and on d xi/d(omega t));
    ``max_newton`` iterations (each one integration of 4 + 16 + quadrature
    states over one period); ``max_steps`` solver steps per period (static);
    ``start``: ``"harmonic-balance"`` (default: HB from the start guess, then
    shooting) or ``"guess"`` (shoot directly from the start guess); ``hb`` the HB
    options; ``samples`` orbit samples per period for the tension/escape flags.

    Unilateral contact (``car.contact == "unilateral"``, `._contact_shooting`): the
    period is cut at the located lift-off and touchdown times, which are Newton unknowns
    beside the initial state, and each smooth segment is integrated by ``steps`` fixed
    Dopri8 steps per period in all (spread in proportion to the segments' lengths); at
    most ``max_flights`` flights per period; a point is converged when the Newton step
    (state in z0, switching times in rad) is below ``tol``, the summed embedded error
    estimate below ``err_tol`` (z0) and the orbit stays on each segment's side of the
    switching surface. Where the error estimate is above ``err_tol`` the steps are
    doubled (once for one point; up to ``refine_steps`` times per point in `exact_sweep`,
    which shoots only the points whose start reaches lift-off, see `._contact_sweep`).
    Where the harmonic-balance start is itself converged and stays clear of lift-off
    (`keep_harmonic_balance`) its result is kept, bit for bit that of ``hb`` (so below
    lift-off both contact models give identical results).
    """

    solver: diffrax.AbstractSolver | None = eqx.field(static=True, default=None)
    rtol: float = eqx.field(static=True, default=1e-11)
    atol: float = eqx.field(static=True, default=1e-12)
    tol: float = eqx.field(static=True, default=1e-10)
    max_newton: int = eqx.field(static=True, default=8)
    max_steps: int = eqx.field(static=True, default=4096)
    start: str = eqx.field(static=True, default="harmonic-balance")
    hb: HarmonicBalance = eqx.field(static=True, default=HarmonicBalance())
    samples: int = eqx.field(static=True, default=64)
    steps: int = eqx.field(static=True, default=32)
    refine_steps: int = eqx.field(static=True, default=2)
    max_flights: int = eqx.field(static=True, default=2)
    err_tol: float = eqx.field(static=True, default=1e-8)

    def __check_init__(self):
        if self.start not in ("harmonic-balance", "guess"):
            raise ValueError(f"start must be 'harmonic-balance' or 'guess', got {self.start!r}")

    def hb_size(self, H: int) -> int:
        return self.hb.hb_size(H)

    def solve(self, car, omega, z0, c_guess, harmonics: int, *, lapack=True):
        H, H_hb = harmonics, self.hb_size(harmonics)
        p = scaled_point(car, omega, z0)
        if p.unilateral:
            return self._solve_contact(car, p, z0, c_guess, H, H_hb, lapack)
        if self.start == "harmonic-balance":
            c_hb, _, _, _, left = hb_solve(p, c_guess, H_hb, self.hb, lapack)
        else:
            c_hb, left = c_guess, jnp.array(False)
        w0 = state_from_vec(c_hb, H_hb)
        w, Phi, q, u1s, dn, ok, it = shoot(p, w0, H, self, self.max_newton, lapack)
        conv = ok & (dn < self.tol)
        harm = Harmonics(
            mean=q[:, 0] * p.scale, cos=q[:, 1 : H + 1] * p.scale, sin=q[:, H + 1 :] * p.scale
        )
        c = jnp.where(conv & (it == 1), c_hb, vec_from_quadrature(q, H, H_hb))
        res = orbit_result(p, z0, harm, Phi, u1s, w, conv, dn, it, left, lapack)
        return res, c

    def _solve_contact(self, car, p, z0, c_guess, H, H_hb, lapack):
        """Unilateral contact: HB start, then shooting with the switches located (the
        steps doubled once where the error estimate asks for it)."""
        res_hb = None
        c_hb = c_guess
        if self.start == "harmonic-balance":
            res_hb, c_hb = self.hb.solve(car, p.omega, z0, c_guess, H, lapack=lapack)
            c_hb = jnp.where(jnp.all(jnp.isfinite(c_hb)), c_hb, c_guess)
        s0, fly0, k, many, umax = start_switches(p, c_hb, H_hb, self.max_flights)
        w0 = state_from_vec(c_hb, H_hb)
        res, c, fl = contact_result(p, z0, w0, s0, fly0, k, many, H, H_hb, self, lapack)
        fine = dataclasses.replace(self, steps=2 * self.steps)

        def refine(_):
            return contact_result(p, z0, fl.w, fl.s, fly0, k, many, H, H_hb, fine, lapack)[:2]

        res, c = jax.lax.cond(fl.newton & ~fl.err_ok, refine, lambda _: (res, c), None)
        if res_hb is not None:  # a converged HB start without flight is exact: keep it
            keep = keep_harmonic_balance(res_hb.converged, umax, k, res.converged)
            res = where_result(keep, res_hb, res)
            c = jnp.where(keep, c_hb, c)
        return res, c


#: an HB start whose largest u1 comes within this of the lift-off value (units of z0) is
#: checked by shooting even where it does not fly (the grid misses a grazing flight)
FLY_MARGIN = 1e-3


def keep_harmonic_balance(hb_converged, umax, k, shot_converged):
    """Where a unilateral point keeps its harmonic-balance result (bit for bit that of the
    bilateral model): HB converged and its orbit stays clear of lift-off (``umax``, the
    largest u1 - gap of the start, below -`FLY_MARGIN`), or the shooting from it found no
    flight (``k == 0``) and converged."""
    return hb_converged & ((umax < -FLY_MARGIN) | ((k == 0) & shot_converged))


class ContactIterate(eqx.Module):
    """Where a contact shooting stopped: ``newton`` the Newton step is below ``tol``,
    ``err_ok`` the error estimate below ``err_tol``, ``ok`` finite and ordered; ``w, s``
    the last evaluated iterate, ``w_next, s_next`` the next one; ``it`` integrations."""

    newton: jnp.ndarray
    err_ok: jnp.ndarray
    ok: jnp.ndarray
    w: jnp.ndarray
    s: jnp.ndarray
    w_next: jnp.ndarray
    s_next: jnp.ndarray
    it: jnp.ndarray


def contact_result(p, z0, w0, s0, fly0, k, many, H: int, H_hb: int, sh: Shooting, lapack=True):
    """Shooting of a unilateral point from (w0, switching times s0) (`contact_shoot`):
    (`SteadyState`, HB coefficient vector of the orbit (H_hb), `ContactIterate`)."""
    out = contact_shoot(p, w0, s0, fly0, k, H, sh, lapack)
    w, s, Phi, q, u1s, dn, ok, it, err, viol, w_next, s_next = out
    newton = ok & (dn < sh.tol)
    err_ok = err < sh.err_tol
    conv = newton & ~many & err_ok & (viol < 1e3 * sh.tol)
    harm = Harmonics(
        mean=q[:, 0] * p.scale, cos=q[:, 1 : H + 1] * p.scale, sin=q[:, H + 1 :] * p.scale
    )
    flight = flight_summary(s, k, fly0)
    left = jnp.zeros((), dtype=bool)
    res = orbit_result(p, z0, harm, Phi, u1s, w, conv, dn, it, left, lapack, flight)
    c = vec_from_quadrature(q, H, H_hb)
    return res, c, ContactIterate(newton, err_ok, ok, w, s, w_next, s_next, it)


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
    f = scaled_forcing(p) @ jnp.stack([ct, st])  # road forcing / z0
    g1 = f[0] + fs - p.kap * u1 - p.mus * u1c**2
    g2 = f[1] - fs
    dw = jnp.stack([v1, v2, g1 * i1, g2 * i2])
    kt = tire_increment_stiffness(p.kap, p.mus, u1c * (jnp.abs(u1) < p.ulim))
    dfs = p.k2 * (Phi[1] - Phi[0]) + p.c2 * om * (Phi[3] - Phi[2])
    dPhi = jnp.stack([Phi[2], Phi[3], (dfs - kt * Phi[0]) * i1, -dfs * i2])
    k = jnp.arange(1, H + 1)
    basis = jnp.concatenate([jnp.full((1,), 0.5), jnp.cos(k * tau), jnp.sin(k * tau)])
    dq = jnp.stack([u1, u2])[:, None] * basis[None, :] / jnp.pi
    return dw, dPhi, dq


def period_map(p: ScaledPoint, w, H: int, sh: Shooting):
    """Integrate one period from w: (w(2pi), monodromy, Fourier coefs (2, 2H+1), u1 samples, ok)."""
    import diffrax  # here, not at import: the steady layer loads without Diffrax

    y0 = (w, jnp.eye(4, dtype=w.dtype), jnp.zeros((2, 2 * H + 1), dtype=w.dtype))
    ts = jnp.asarray(2.0 * np.pi * np.arange(sh.samples) / sh.samples)
    saveat = diffrax.SaveAt(
        subs=[diffrax.SubSaveAt(t1=True), diffrax.SubSaveAt(ts=ts, fn=lambda t, y, a: y[0][0])]
    )
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_vector_field),
        diffrax.Dopri8() if sh.solver is None else sh.solver,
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


def shoot(p: ScaledPoint, w0, H: int, sh: Shooting, max_newton: int, lapack: bool = True):
    """Newton on the period map; returns the outputs of the last evaluated iterate."""
    eye = jnp.eye(4)

    def evaluate(w):
        w1, Phi, q, u1s, ok = period_map(p, w, H, sh)
        d = solve_linear(Phi - eye, w - w1, lapack)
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

    v = functools.partial(varying, like=p.omega)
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
