"""The z0-scaled form of the equations for periodic orbits, and the coefficient vectors.

Internally the exact methods scale the state by z0 and use the phase tau = omega t over
[0, 2 pi], so every member of a batch shares one time scale and one tolerance (relative
to z0) (docs/model.md conventions, xi = x - xs from the static equilibrium, x1 the tire
elongation, x2 the sprung-mass position):

    omega^2 M u'' + omega C u' + Ke u + mu1 z0 u1^2 e1 = f(tau) / z0,   xi = z0 u,

with ' = d/dtau, M, C, Ke and f those of `model._equations` (`linear_matrices`,
`harmonic_forcing`) about the equilibrium's tangent tire stiffness kappa. No checks, no
host callbacks: a car without a static equilibrium gives NaN (flagged by the solvers).

Contact (`QuarterCar.contact`, static): with the unilateral model the tire force vanishes
while the wheel is airborne, x1 > 0, i.e. u1 > gap = -x1s / z0 (the scaled lift-off
increment); `tire_term` is the one scaled tire law of every exact method.

Harmonic-balance coefficient vectors: per channel [mean, c_1..c_H, s_1..s_H] of u, the
two channels (u1, u2) concatenated, length 2 (2H + 1).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from ..model._car import QuarterCar
from ..model._equations import (
    harmonic_forcing,
    is_unilateral,
    linear_matrices,
    tire_increment_stiffness,
)
from ..model._linear import harmonic_response
from ._harmonics import Harmonics


class ScaledPoint(eqx.Module):
    """Everything one (car, omega, z0) point needs in scaled form, as arrays (vmappable)."""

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
    usad: jnp.ndarray  # signed saddle position in u (inf for mu1 = 0 or in flight)
    gap: jnp.ndarray  # scaled lift-off increment -x1s / scale (> 0): airborne for u1 > gap
    contact: str = eqx.field(static=True, default="bilateral")

    @property
    def unilateral(self) -> bool:
        """True for the unilateral contact model (static)."""
        return self.contact == "unilateral"


def scaled_point(car: QuarterCar, omega, z0) -> ScaledPoint:
    """The `ScaledPoint` of ``car`` at omega [rad/s], z0 [m] (pure: NaN without equilibrium).

    Unilateral contact: a saddle of the tire potential on the airborne side (mu1 < 0) does
    not exist (no tire force there), so ``usad`` is then +inf."""
    omega = jnp.asarray(omega, dtype=float)
    z0 = jnp.asarray(z0, dtype=float)
    x1s, _, kap = car.static_equilibrium()  # no host callback; NaN where none exists
    scale = jnp.where(z0 == 0, 1.0, z0)
    amp = z0 / scale
    mus = car.mu1 * scale
    safe = jnp.where(mus == 0, 1.0, mus)
    usad = jnp.where(mus == 0, jnp.inf, -kap / safe)
    gap = -x1s / scale
    uni = is_unilateral(car)
    if uni:
        usad = jnp.where(usad > gap, jnp.inf, usad)
    ulim = 3.0 * jnp.abs(usad)
    return ScaledPoint(
        omega, car.m1, car.m2, car.k2, car.c2, kap, mus, amp, scale, x1s, ulim, usad, gap,
        contact="unilateral" if uni else "bilateral",
    )


def tire_term(p: ScaledPoint, u1):
    """(n, dn): the tire's restoring force beyond the linear kappa u1 (scaled, / z0) and its
    derivative in u1, at scaled tire increments u1 (any shape).

    Bilateral: mu1 z0 u1^2 (u1 clipped to +-ulim, beyond which the orbit has escaped);
    unilateral: the same where u1 <= gap (bit for bit, so below lift-off both models agree
    to rounding) and the constant lift-off value minus kappa u1 in flight (u1 > gap), where
    the total increment `tire_increment` stays at its lift-off value W / z0.
    """
    u1c = jnp.clip(u1, -p.ulim, p.ulim)
    n = p.mus * u1c**2
    dn = tire_increment_stiffness(0.0, p.mus, u1c * (jnp.abs(u1) < p.ulim))
    if p.unilateral:
        fly = u1 > p.gap
        n = jnp.where(fly, p.kap * p.gap + p.mus * p.gap**2 - p.kap * u1, n)
        dn = jnp.where(fly, -p.kap, dn)
    return n, dn


def scaled_matrices(p: ScaledPoint):
    """(M, C, K) about kappa (`linear_matrices`; `ScaledPoint` carries m1, m2, k2, c2)."""
    return linear_matrices(p, p.kap)


def scaled_forcing(p: ScaledPoint):
    """(cos, sin) coefficients of f/z0 for each equation, (2, 2)."""
    f1, f2 = harmonic_forcing(p, p.omega)
    return p.amp * jnp.array([[f1.real, -f1.imag], [f2.real, -f2.imag]])


def linear_guess(car: QuarterCar, omega, z0, *, harmonics: int = 1) -> Harmonics:
    """Exact steady state of the linearised system about equilibrium (order 1), as the
    Newton start: ``qcar_jax.linear_response(car, omega) * z0`` (the same `harmonic_response`)
    without its entry-point check, so that the sweep program carries no ``eqx.error_if``
    and can be persistently cached (NaN where no static equilibrium exists).

    Returns the `Harmonics` of xi [m] with only the first harmonic non-zero
    (``harmonics`` columns). Exact for mu1 = 0. Jittable, vmappable.
    """
    omega = jnp.asarray(omega, dtype=float)
    z0 = jnp.asarray(z0, dtype=float)
    X = jnp.stack(harmonic_response(car, omega, car.static_equilibrium()[2])) * z0
    cos = jnp.zeros((2, harmonics)).at[:, 0].set(X.real)
    sin = jnp.zeros((2, harmonics)).at[:, 0].set(-X.imag)
    return Harmonics(mean=jnp.zeros(2), cos=cos, sin=sin)


def to_vec(h: Harmonics, scale):
    """Scaled coefficient vector (2 (2H + 1),) of unbatched `Harmonics` h [m] / scale."""
    v = jnp.concatenate([h.mean[:, None], h.cos, h.sin], axis=1)  # (2, 2H+1)
    return (v / scale).reshape(-1)


def from_vec(c, H: int, scale) -> Harmonics:
    """`Harmonics` [m] of a scaled coefficient vector with H harmonics."""
    v = c.reshape(2, 2 * H + 1) * scale
    return Harmonics(mean=v[:, 0], cos=v[:, 1 : H + 1], sin=v[:, H + 1 :])


def state_from_vec(c, H: int):
    """Scaled state (u1, u2, u1', u2') at tau = 0 from HB coefficients."""
    v = c.reshape(2, 2 * H + 1)
    k = jnp.arange(1, H + 1)
    u = v[:, 0] + jnp.sum(v[:, 1 : H + 1], axis=1)
    du = jnp.sum(k * v[:, H + 1 :], axis=1)
    return jnp.concatenate([u, du])


def vec_from_quadrature(q, H: int, H_hb: int):
    """HB coefficient vector (scaled, H_hb harmonics) from quadrature coefficients (H)."""
    out = jnp.zeros((2, 2 * H_hb + 1))
    Hm = min(H, H_hb)
    out = out.at[:, 0].set(q[:, 0])
    out = out.at[:, 1 : Hm + 1].set(q[:, 1 : Hm + 1])
    out = out.at[:, H_hb + 1 : H_hb + 1 + Hm].set(q[:, H + 1 : H + 1 + Hm])
    return out.reshape(-1)
