"""Linear frequency response of the quarter car (the exact response for mu1 = 0).

About the static equilibrium, with xi = x - xs (docs/model.md),

    M xi'' + C xi' + K xi = f(t),   f = (-k2 z - c2 z' - m1 z'',  k2 z + c2 z'),

K = [[kt + k2, -k2], [-k2, k2]] with kt the tangent tire stiffness kappa (or k1
for the paper's expansion about x = 0). For z = Re(z0 e^{i w t}) the response is
xi = Re(z0 H(w) e^{i w t}), H = Z(w)^-1 f_hat, with the complex dynamic stiffness
Z(w) = K - w^2 M + i w C (the matrices and forcing of `._equations`). Also here: the
undamped modes (`modal_eigen`) and the state space / transfer functions of the linear car
with the road velocity z' as input (`car_state_space`, `frequency_responses`,
`characteristic_coefficients`). Everything here is closed form, elementwise in w (any
array shape), jittable, vmappable and differentiable; nothing here checks the car (the
public entry points do: `linear_response` carries one check).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from ._equations import harmonic_forcing, require_equilibrium

if TYPE_CHECKING:  # type hints only: _car imports this module
    from ._car import QuarterCar

ABOUT = ("equilibrium", "origin")


def check_about(about: str) -> None:
    """Raise ValueError unless ``about`` is ``"equilibrium"`` or ``"origin"``."""
    if about not in ABOUT:
        raise ValueError(f"about must be 'equilibrium' or 'origin', got {about!r}")


def tire_stiffness(car: QuarterCar, about: str = "equilibrium", kappa=None):
    """Tangent tire stiffness of the expansion [N/m]: kappa (``"equilibrium"``) or k1.

    ``kappa``: the equilibrium's tangent stiffness if already computed (pure: NaN where
    no static equilibrium exists).
    """
    check_about(about)
    if about == "origin":
        return car.k1
    return car.static_equilibrium()[2] if kappa is None else kappa


def modal_eigen(M, K):
    """Eigenvalues (ascending, omega_j^2) and scaled eigenvectors P of A = M^-1 K.

    Closed form, cancellation-free, differentiable. For A = [[a11, a12], [a21,
    a22]] with a21 < 0, the vector (lambda - a22, a21) solves (A - lambda) v = 0
    and has v1 - v2 = lambda, which makes the deflection scaling exact (the
    suspension compression q1 - q2 is -1 in mode 1 and +1 in mode 2).
    """
    m1, m2 = M[0, 0], M[1, 1]
    a11, a12 = K[0, 0] / m1, K[0, 1] / m1
    a21, a22 = K[1, 0] / m2, K[1, 1] / m2
    tr = a11 + a22
    det = a11 * a22 - a12 * a21
    sq = jnp.sqrt((a11 - a22) ** 2 + 4.0 * a12 * a21)  # Delta > 0 always (erratum 4)
    lam2 = 0.5 * (tr + sq)
    lam1 = det / lam2
    P = jnp.array(
        [
            [(a22 - lam1) / lam1, (lam2 - a22) / lam2],
            [-a21 / lam1, a21 / lam2],
        ]
    )
    return jnp.stack([lam1, lam2]), P


def dynamic_stiffness(car: QuarterCar, w, kt):
    """Entries (Z11, Z12, Z22, det Z) of Z(w) = K - w^2 M + i w C (symmetric, complex).

    ``w`` [rad/s] any shape; ``kt`` the tire stiffness [N/m]. Z12 = -(k2 + i w c2).
    """
    w = jnp.asarray(w, dtype=float)
    _, b = harmonic_forcing(car, w)  # the suspension's k2 + i w c2 = -Z12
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


def harmonic_response(car: QuarterCar, omega, kt):
    """Complex response (h1, h2) per unit road amplitude: Z(omega)^-1 f_hat (pure).

    ``kt`` the tire stiffness [N/m]; f_hat from `harmonic_forcing`. See `linear_response`.
    """
    omega = jnp.asarray(omega, dtype=float)
    z11, z12, z22, det = dynamic_stiffness(car, omega, kt)
    f1, f2 = harmonic_forcing(car, omega)  # f2 = -Z12
    inv = 1.0 / det
    h1 = (z22 * f1 + f2 * f2) * inv
    h2 = (f2 * f1 + z11 * f2) * inv  # = kt b / det
    return h1, h2


def linear_response(car: QuarterCar, omega, *, about: str = "equilibrium"):
    """Complex first-harmonic response per unit road amplitude, shape ``omega.shape + (2,)``.

    For z = z0 cos(omega t) the linear steady state is xi_i(t) = Re(z0 H_i e^{i omega t})
    (i = 0: tire elongation xi1 = x1 - x1s, i = 1: sprung mass xi2 = x2 - x2s), i.e.
    cos coefficient z0 Re(H_i), sin coefficient -z0 Im(H_i). Dimensionless; includes the
    wheel's inertial forcing m1 omega^2 z0 (erratum 2). ``about="origin"`` uses k1 as
    tire stiffness (the paper's linearisation). Exact for mu1 = 0.
    """
    check_about(about)
    kt = car.k1 if about == "origin" else require_equilibrium(car)[2]
    return jnp.stack(harmonic_response(car, omega, kt), axis=-1)


# ---------------------------------------------------------------------------
# state space and transfer functions, road velocity z' as input


def car_state_space(car: QuarterCar, kappa=None):
    """(A, B, B_force, C) of the linearised car about the static equilibrium.

    State (xi1, d, vb1, v2): xi1 = x1 - x1s, d = x2 - xb1 - (x2s - x1s) the working
    space, vb1, v2 absolute velocities; ``kappa`` the tire stiffness [N/m] (default
    the equilibrium's, pure: NaN where none exists).

    B: road velocity input; B_force: a force [N] on the wheel; C rows: a2 [m/s^2],
    d [m], xi1 [m].
    """
    kappa = tire_stiffness(car, "equilibrium", kappa)
    m1, m2, k2, c2 = car.m1, car.m2, car.k2, car.c2
    z = jnp.zeros_like(m1)
    o = jnp.ones_like(m1)
    A = jnp.array(
        [
            [z, z, o, z],
            [z, z, -o, o],
            [-kappa / m1, k2 / m1, -c2 / m1, c2 / m1],
            [z, -k2 / m2, c2 / m2, -c2 / m2],
        ]
    )
    B = jnp.array([-1.0, 0.0, 0.0, 0.0])
    Bf = jnp.stack([z, z, 1.0 / m1, z])
    C = jnp.array([[z, -k2 / m2, c2 / m2, -c2 / m2], [z, o, z, z], [o, z, z, z]])
    return A, B, Bf, C


def frequency_responses(car: QuarterCar, s, kappa=None):
    """Closed-form responses per unit road velocity at Laplace variable ``s``.

    Returns (H_a2, H_d, H_xi1, G): body acceleration, working space d = x2 -
    xb1 - (x2s - x1s), tire elongation per unit z' [s^-1... as SI], and G the
    tire elongation per unit wheel force [m/N].
    """
    kappa = tire_stiffness(car, "equilibrium", kappa)
    m1, m2, k2, c2 = car.m1, car.m2, car.k2, car.c2
    M = m1 + m2
    ks = k2 + c2 * s
    det = m1 * m2 * s**4 + M * c2 * s**3 + (M * k2 + kappa * m2) * s**2 + kappa * c2 * s
    det = det + kappa * k2
    h_a2 = kappa * ks * s / det
    h_d = -kappa * m2 * s / det
    h_x1 = -s * (m1 * m2 * s**2 + M * ks) / det
    g = (m2 * s**2 + ks) / det
    return h_a2, h_d, h_x1, g


def characteristic_coefficients(car: QuarterCar, kappa):
    """Coefficients (s^4 .. s^0) of det(s) = m1 m2 s^4 + M c2 s^3 + (M k2 + kappa m2) s^2
    + kappa c2 s + kappa k2, M = m1 + m2: the denominator of `frequency_responses`
    (= det(s^2 M + s C + K) at tire stiffness kappa [N/m], `linear_matrices`)."""
    m1, m2, k2, c2 = car.m1, car.m2, car.k2, car.c2
    M = m1 + m2
    return jnp.stack([m1 * m2, M * c2, M * k2 + kappa * m2, kappa * c2, kappa * k2])
