"""The modal ("normal") form of the quarter car, about the equilibrium or about x = 0.

With q = x - x_ref (x_ref = static equilibrium by default, or 0 for the
paper's expansion) the equations of motion read

    M q'' + C q' + K q + mu1 q1^2 e1 = f(t) + f_g,
    f = (-k2 z - c2 z' - m1 z'', k2 z + c2 z'),

with K = [[kappa + k2, -k2], [-k2, k2]] about the equilibrium (f_g = 0, gravity
cancels exactly) or K = [[k1 + k2, -k2], [-k2, k2]] about x = 0 (f_g = -(m1 g, m2 g)).
The modal coordinates y are defined by q = P y, P the eigenvectors of
A = M^-1 K (which is not symmetric: P^-1 != P^T). Each modal equation reads

    y_i'' + omega_i^2 y_i + sum_j D_ij y_j'
        = G_i1 y1^2 + G_i2 y1 y2 + G_i3 y2^2 + F^z_i z + F^zd_i z' + F^zdd_i z'' + g_i

Eigenvector scaling: the suspension deflection q2 - q1 is -1 ... that is,
column j of P has P_1j - P_2j = -1 for mode 1 (body bounce) and +1 for mode 2
(wheel hop), so the suspension damping acts through (y2' - y1') in both modes
(paper eq 16 form, erratum 5): D = c2 (Q[:,0]/m1 - Q[:,1]/m2) (-1, +1), rank one.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._checks import warn_if_float32
from ._car import QuarterCar
from ._equations import linear_matrices, require_equilibrium
from ._linear import check_about, modal_eigen, tire_stiffness

EIGENVECTOR_SCALING = (
    "columns of P scaled so that the suspension compression q1 - q2 is -1 in mode 1 "
    "(body bounce) and +1 in mode 2 (wheel hop); q = x - x_ref, x_ref the expansion point"
)


def stiffness_matrices(car: QuarterCar, about: str = "equilibrium", kappa=None):
    """(M, C, K) of the linearised system about ``about`` (2x2 arrays, SI units).

    `linear_matrices` at the expansion's tire stiffness (`tire_stiffness`); ``kappa``
    the equilibrium's tangent stiffness if already computed.
    """
    return linear_matrices(car, tire_stiffness(car, about, kappa))


class NormalForm(eqx.Module):
    """Modal form of the quarter car (see module docstring for the equations).

    Attributes (SI units): ``about`` ("equilibrium" or "origin"); ``x_ref`` the
    expansion point (x1, x2) [m]; ``static`` (x1s, x2s, kappa); ``omega`` (2,)
    [rad/s] ascending; ``A`` = M^-1 K [1/s^2]; ``P``, ``P_inv``; ``modal_damping``
    D = P^-1 M^-1 C P [1/s]; ``quadratic`` G (2x3) [1/(m s^2)]: row i = modal
    equation i, columns the right-hand-side coefficients of y1^2, y1 y2, y2^2;
    ``forcing_z`` [1/s^2], ``forcing_zdot`` [1/s], ``forcing_zddot`` [-] and
    ``gravity`` [m/s^2] (each (2,), right-hand side); ``mu1_over_m1``.
    """

    about: str = eqx.field(static=True)
    x_ref: jnp.ndarray
    static: tuple
    omega: jnp.ndarray
    A: jnp.ndarray
    P: jnp.ndarray
    P_inv: jnp.ndarray
    modal_damping: jnp.ndarray
    quadratic: jnp.ndarray
    forcing_z: jnp.ndarray
    forcing_zdot: jnp.ndarray
    forcing_zddot: jnp.ndarray
    gravity: jnp.ndarray

    def modal_acceleration(self, y, ydot, z, zdot, zddot):
        """y'' from the modal equations, for modal state (y, y') and ground (z, z', z'')."""
        G = self.quadratic
        quad = G[:, 0] * y[0] ** 2 + G[:, 1] * y[0] * y[1] + G[:, 2] * y[1] ** 2
        return (
            -(self.omega**2) * y
            - self.modal_damping @ ydot
            + quad
            + self.forcing_z * z
            + self.forcing_zdot * zdot
            + self.forcing_zddot * zddot
            + self.gravity
        )

    def to_physical(self, y):
        """x = x_ref + P y (paper coordinates, [m])."""
        return self.x_ref + self.P @ y

    def to_modal(self, x):
        """y = P^-1 (x - x_ref)."""
        return self.P_inv @ (x - self.x_ref)


def normal_form(car: QuarterCar, about: str = "equilibrium") -> NormalForm:
    """Modal form of ``car`` about the static equilibrium (default) or about x = 0.

    Jittable, vmappable over a batch of cars (``jax.vmap(normal_form)``) and
    differentiable in every parameter. Raises (also under jit) where no static
    equilibrium exists.
    """
    check_about(about)
    warn_if_float32(car.k1)
    return build_normal_form(car, about, require_equilibrium(car))


def build_normal_form(car: QuarterCar, about: str, static) -> NormalForm:
    """`normal_form` from a computed ``static`` = (x1s, x2s, kappa) (pure, no check)."""
    x1s, x2s, kap = static
    M, C, K = stiffness_matrices(car, about, kap)
    lam, P = modal_eigen(M, K)
    detP = P[0, 0] * P[1, 1] - P[0, 1] * P[1, 0]
    Q = jnp.array([[P[1, 1], -P[0, 1]], [-P[1, 0], P[0, 0]]]) / detP
    Minv = jnp.stack([1.0 / car.m1, 1.0 / car.m2])
    A = K * Minv[:, None]
    D = Q @ (C * Minv[:, None]) @ P
    # quadratic term -mu1/m1 (P11 y1 + P12 y2)^2 in physical eq 1, mapped by Q
    b = -car.mu1 / car.m1 * Q[:, 0]
    G = jnp.stack([b * P[0, 0] ** 2, b * 2.0 * P[0, 0] * P[0, 1], b * P[0, 1] ** 2], axis=1)
    Fz = Q @ jnp.stack([-car.k2 / car.m1, car.k2 / car.m2])
    Fzd = Q @ jnp.stack([-car.c2 / car.m1, car.c2 / car.m2])
    Fzdd = -Q[:, 0]
    if about == "equilibrium":
        x_ref = jnp.stack([x1s, x2s])
        grav = jnp.zeros_like(Fz)
    else:
        x_ref = jnp.zeros(2, dtype=Fz.dtype)
        grav = -car.g * (Q[:, 0] + Q[:, 1])
    return NormalForm(
        about=about,
        x_ref=x_ref,
        static=(x1s, x2s, kap),
        omega=jnp.sqrt(lam),
        A=A,
        P=P,
        P_inv=Q,
        modal_damping=D,
        quadratic=G,
        forcing_z=Fz,
        forcing_zdot=Fzd,
        forcing_zddot=Fzdd,
        gravity=grav,
    )
