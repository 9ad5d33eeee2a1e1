"""Linear frequency response of the quarter car (the exact response for mu1 = 0).

About the static equilibrium, with xi = x - xs (MODEL.md),

    M xi'' + C xi' + K xi = f(t),   f = (-k2 z - c2 z' - m1 z'',  k2 z + c2 z'),

K = [[kt + k2, -k2], [-k2, k2]] with kt the tangent tire stiffness kappa (or k1
for the paper's expansion about x = 0). For z = Re(z0 e^{i w t}) the response is
xi = Re(z0 H(w) e^{i w t}), H = Z(w)^-1 f_hat, with the complex dynamic stiffness
Z(w) = K - w^2 M + i w C. Everything here is closed form, elementwise in w (any
array shape), jittable, vmappable and differentiable.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._car import QuarterCar


def tire_stiffness(car: QuarterCar, about: str = "equilibrium"):
    """Tangent tire stiffness of the expansion [N/m]: kappa (``"equilibrium"``) or k1."""
    if about == "equilibrium":
        return car.kappa()
    if about == "origin":
        return car.k1
    raise ValueError(f"about must be 'equilibrium' or 'origin', got {about!r}")


def dynamic_stiffness(car: QuarterCar, w, kt):
    """Entries (Z11, Z12, Z22, det Z) of Z(w) = K - w^2 M + i w C (symmetric, complex).

    ``w`` [rad/s] any shape; ``kt`` the tire stiffness [N/m]. Z12 = -(k2 + i w c2).
    """
    w = jnp.asarray(w, dtype=float)
    b = car.k2 + 1j * w * car.c2
    w2 = w * w
    z11 = kt + b - car.m1 * w2
    z22 = b - car.m2 * w2
    det = z11 * z22 - b * b
    return z11, -b, z22, det


def unit_tire_compliance(car: QuarterCar, w, kt):
    """Z(w)^-1 e1: the response (xi1, xi2) [m/N] to a unit force on the wheel at frequency w.

    For w = 0 this is (1, 1)/kt exactly.
    """
    z11, z12, z22, det = dynamic_stiffness(car, w, kt)
    inv = 1.0 / det
    return z22 * inv, -z12 * inv


def linear_response(car: QuarterCar, omega, *, about: str = "equilibrium"):
    """Complex first-harmonic response per unit road amplitude, shape ``omega.shape + (2,)``.

    For z = z0 cos(omega t) the linear steady state is xi_i(t) = Re(z0 H_i e^{i omega t})
    (i = 0: tire elongation xi1 = x1 - x1s, i = 1: sprung mass xi2 = x2 - x2s), i.e.
    cos coefficient z0 Re(H_i), sin coefficient -z0 Im(H_i). Dimensionless; includes the
    wheel's inertial forcing m1 omega^2 z0 (erratum 2). ``about="origin"`` uses k1 as
    tire stiffness (the paper's linearisation). Exact for mu1 = 0.
    """
    kt = tire_stiffness(car, about)
    omega = jnp.asarray(omega, dtype=float)
    z11, z12, z22, det = dynamic_stiffness(car, omega, kt)
    b = -z12
    f1 = car.m1 * omega * omega - b  # wheel: -k2 z - c2 z' - m1 z''
    f2 = b  # body: k2 z + c2 z'
    inv = 1.0 / det
    h1 = (z22 * f1 + b * f2) * inv
    h2 = (b * f1 + z11 * f2) * inv  # = kt b / det
    return jnp.stack([h1, h2], axis=-1)
