"""Exact equations of motion (paper eq 3) as a Diffrax vector field, and invariants.

The integrator works in absolute coordinates y = (xb1, x2, vb1, v2), where
xb1 = x1 + z is the absolute wheel position; there only z(t) enters (the tire has
no damper), so a bump's discontinuous z'' never reaches the integrator:

    m1 xb1'' =  k2 (x2 - xb1) + c2 (v2 - vb1) - k1 x1 - mu1 x1^2 - m1 g,  x1 = xb1 - z
    m2 x2''  = -k2 (x2 - xb1) - c2 (v2 - vb1)                         - m2 g
"""

from __future__ import annotations

import jax.numpy as jnp

from ._car import QuarterCar


def accelerations(car: QuarterCar, xb1, x2, vb1, v2, z):
    """Absolute accelerations (xb1'', x2'') [m/s^2] for road height z [m]."""
    x1 = xb1 - z
    fs = car.k2 * (x2 - xb1) + car.c2 * (v2 - vb1)
    ft = car.k1 * x1 + car.mu1 * x1**2
    return (fs - ft) / car.m1 - car.g, -fs / car.m2 - car.g


def vector_field(t, y, args):
    """Diffrax vector field; ``args = (car, road)``, y = (xb1, x2, vb1, v2)."""
    car, road = args
    xb1, x2, vb1, v2 = y[0], y[1], y[2], y[3]
    z, _, _ = road(t)
    a1, a2 = accelerations(car, xb1, x2, vb1, v2, z)
    return jnp.stack([vb1, v2, a1, a2])


def mechanical_energy(car: QuarterCar, xb1, x2, vb1, v2, z):
    """Total mechanical energy [J]: kinetic + tire potential k1 x1^2/2 + mu1 x1^3/3
    + suspension k2 (x2 - xb1)^2/2 + gravity. Conserved for c2 = 0 and constant z."""
    x1 = xb1 - z
    return (
        0.5 * car.m1 * vb1**2
        + 0.5 * car.m2 * v2**2
        + 0.5 * car.k1 * x1**2
        + car.mu1 * x1**3 / 3.0
        + 0.5 * car.k2 * (x2 - xb1) ** 2
        + car.g * (car.m1 * xb1 + car.m2 * x2)
    )


def tire_force(car: QuarterCar, x1):
    """Total tire load -(k1 x1 + mu1 x1^2) [N], compression positive ((m1+m2) g at rest)."""
    return -(car.k1 * x1 + car.mu1 * x1**2)
