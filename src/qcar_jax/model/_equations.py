"""The equations of motion (paper eq 3), written once: tire law, matrices, forcing, outputs.

Every solver goes through this module for the physics (docs/model.md conventions: SI units,
up positive, x1 = xb1 - z the tire elongation, negative = compression, x2 the absolute
sprung-mass position, both measured from the unstretched springs):

* the tire law: `tire_force` F_t(x1) = -(k1 x1 + mu1 x1^2) [N] (compression positive; the
  force on the wheel is +F_t), its tangent stiffness `tangent_tire_stiffness` -dF_t/dx1 =
  k1 + 2 mu1 x1 [N/m], its potential `tire_potential`, and the same law about the static
  equilibrium in increments (`tire_increment`, `tire_increment_stiffness`), the
  cancellation-free form the steady-state solvers use;
* the linearised matrices `linear_matrices` (M, C, K) about a tire stiffness kt and the
  harmonic road forcing `harmonic_forcing`;
* the nonlinear vector field in absolute coordinates y = (xb1, x2, vb1, v2), where only
  z(t) enters (the tire has no damper), so a bump's discontinuous z'' never reaches the
  integrator:

      m1 xb1'' =  k2 (x2 - xb1) + c2 (v2 - vb1) + F_t(x1) - m1 g,  x1 = xb1 - z
      m2 x2''  = -k2 (x2 - xb1) - c2 (v2 - vb1)           - m2 g

* the energy, and the output channels / coordinate conversions from the absolute state
  (`output_channels`), shared by `simulate` and the fit's log model.

The functions only read the fields of the car (no checks, no host callbacks): they are
pure, jittable, vmappable and differentiable. The public entry points check the car.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from .._checks import check

if TYPE_CHECKING:  # type hints only: _car imports this module
    from ._car import QuarterCar

#: the state channels in paper coordinates (x1, x2 from the unstretched springs; SI units:
#: m, m/s, m/s^2, N): the columns of ``qcar simulate`` after t and z
PAPER_CHANNELS = ("x1", "x2", "v1", "v2", "a1", "a2", "tire_force", "suspension_deflection")
#: channels of `output_channels`: the paper channels and those measured from equilibrium
OUTPUT_CHANNELS = (*PAPER_CHANNELS, "dx1", "dx2", "s")


#: the message of the traced entry-point check (`require_equilibrium`)
NO_EQUILIBRIUM = "no static equilibrium: k1^2 < 4 mu1 (m1+m2) g"


def require_equilibrium(car: QuarterCar):
    """`QuarterCar.static_equilibrium` (x1s, x2s, kappa) with the entry-point check.

    One ``eqx.error_if`` (works under jit and vmap) raising `NO_EQUILIBRIUM` where
    k1^2 < 4 mu1 W. For public entry points that may be traced; call it once per call
    and pass the result down (host code uses `validate` instead).
    """
    return check(car.static_equilibrium(), ~car.equilibrium_exists(), NO_EQUILIBRIUM)


# ---------------------------------------------------------------------------
# the tire law (the single place where the tire force and its stiffness are defined)


#: the contact models (`QuarterCar.contact`): ``"bilateral"`` (the paper's: the tire law
#: acts for every x1, so the tire may pull, default) and ``"unilateral"`` (the tire pushes
#: but cannot pull: no force while the wheel is airborne, x1 > 0)
CONTACTS = ("bilateral", "unilateral")
#: the hint of every warning about tire tension under the bilateral model
LIFT_OFF_HINT = (
    "a real tire would lift off the road there; use the unilateral contact model "
    "(contact='unilateral', --contact unilateral)"
)


def is_unilateral(car) -> bool:
    """True for the unilateral contact model (a static, Python-level property of the car)."""
    return getattr(car, "contact", "bilateral") == "unilateral"


def in_contact(car: QuarterCar, x1):
    """True where the tire touches the road: x1 <= 0 (always True for the bilateral model)."""
    if is_unilateral(car):
        return x1 <= 0
    return jnp.ones(jnp.shape(x1), dtype=bool)


def tire_law(car: QuarterCar, x1):
    """The tire law itself, -(k1 x1 + mu1 x1^2) [N] at elongation x1 [m], for every x1
    whatever the contact model: the contact phase's smooth field, extended past lift-off
    (what an event-located integration uses up to the located switch)."""
    return -(car.k1 * x1 + car.mu1 * x1**2)


def tire_force(car: QuarterCar, x1):
    """Total tire load F_t [N] at tire elongation x1 [m]: -(k1 x1 + mu1 x1^2).

    Compression positive ((m1+m2) g at rest); the force the tire exerts on the wheel is +F_t.
    With ``car.contact == "unilateral"`` the law holds for x1 <= 0 and F_t = 0 while the
    wheel is airborne (x1 > 0, the gap to the road): F_t(min(x1, 0)). The force is
    continuous at x1 = 0; only its derivative jumps there.
    """
    if is_unilateral(car):
        x1 = jnp.minimum(x1, 0.0)
    return tire_law(car, x1)


def tangent_tire_stiffness(car: QuarterCar, x1):
    """Tangent tire stiffness -dF_t/dx1 = k1 + 2 mu1 x1 [N/m] at tire elongation x1 [m]
    (0 in flight, x1 > 0, for the unilateral model).

    At the static equilibrium x1s it equals kappa = sqrt(k1^2 - 4 mu1 W).
    """
    kt = car.k1 + 2.0 * car.mu1 * x1
    if is_unilateral(car):
        kt = jnp.where(x1 <= 0, kt, 0.0)
    return kt


def tire_potential(car: QuarterCar, x1):
    """Tire potential energy k1 x1^2/2 + mu1 x1^3/3 [J] (zero at the unstretched tire, and
    zero in flight for the unilateral model)."""
    if is_unilateral(car):
        x1 = jnp.minimum(x1, 0.0)
    return 0.5 * car.k1 * x1**2 + car.mu1 * x1**3 / 3.0


def tire_increment(kappa, mu1, xi1, gap=None):
    """The tire law about the static equilibrium: F_t(x1s) - F_t(x1s + xi1) = kappa xi1 +
    mu1 xi1^2 [N], the restoring force increment for xi1 = x1 - x1s [m].

    ``kappa`` is the tangent stiffness at x1s (`QuarterCar.static_equilibrium`). Free of the
    cancellation of the static load W; also valid in z0-scaled coordinates (xi1 = z0 u,
    mu1 -> mu1 z0, force / z0). ``gap``: the lift-off increment -x1s (> 0; -x1s / z0 when
    scaled) for the unilateral model, beyond which the tire force is zero, i.e. the
    increment stays at its lift-off value W = F_t(x1s); None for the bilateral model.
    """
    if gap is not None:
        xi1 = jnp.minimum(xi1, gap)
    return kappa * xi1 + mu1 * xi1**2


def tire_increment_stiffness(kappa, mu1, xi1, gap=None):
    """d/dxi1 of `tire_increment`: kappa + 2 mu1 xi1 [N/m] = `tangent_tire_stiffness` at
    x1s + xi1 (in z0-scaled coordinates likewise, with mu1 -> mu1 z0); 0 beyond ``gap``."""
    kt = kappa + 2.0 * mu1 * xi1
    if gap is not None:
        kt = jnp.where(xi1 <= gap, kt, 0.0)
    return kt


# ---------------------------------------------------------------------------
# linearisation and harmonic forcing


def linear_matrices(car: QuarterCar, kt):
    """(M, C, K) of the linearised car about a point of tangent tire stiffness ``kt`` [N/m].

    M = diag(m1, m2) [kg], C = c2 [[1, -1], [-1, 1]] [N s/m], K = [[kt + k2, -k2],
    [-k2, k2]] [N/m] (2x2 arrays), for the coordinates (x1, x2): kt = kappa about the static
    equilibrium, k1 about x = 0. ``car`` needs only the fields m1, m2, k2, c2.
    """
    z = jnp.zeros_like(car.m1)
    M = jnp.array([[car.m1, z], [z, car.m2]])
    C = car.c2 * jnp.array([[1.0, -1.0], [-1.0, 1.0]], dtype=jnp.result_type(car.c2, float))
    K = jnp.array([[kt + car.k2, -car.k2], [-car.k2, car.k2]])
    return M, C, K


def harmonic_forcing(car: QuarterCar, omega):
    """Complex road-forcing amplitudes (f1, f2) [N/m] per unit road amplitude.

    The road enters the equations in (x1, x2) as f = (-k2 z - c2 z' - m1 z'', k2 z + c2 z');
    for z = Re(z0 e^{i omega t}), f = Re(z0 (f1, f2) e^{i omega t}) with
    f1 = m1 omega^2 - k2 - i omega c2 (the wheel's inertial forcing kept, erratum 2) and
    f2 = k2 + i omega c2. The cos / sin coefficients of f / z0 are (Re f, -Im f).
    """
    b = car.k2 + 1j * omega * car.c2
    return car.m1 * omega * omega - b, b


# ---------------------------------------------------------------------------
# nonlinear equations of motion (absolute coordinates)


def accelerations(car: QuarterCar, xb1, x2, vb1, v2, z):
    """Absolute accelerations (xb1'', x2'') [m/s^2] for road height z [m]."""
    fs = car.k2 * (x2 - xb1) + car.c2 * (v2 - vb1)
    return (fs + tire_force(car, xb1 - z)) / car.m1 - car.g, -fs / car.m2 - car.g


def mode_accelerations(car: QuarterCar, xb1, x2, vb1, v2, z, airborne):
    """Absolute accelerations (xb1'', x2'') [m/s^2] in one contact mode, smoothly extended:
    the tire law (`tire_law`) for every x1 in contact (``airborne`` False), no tire force
    in flight (``airborne`` True), whatever the sign of x1 = xb1 - z [m].

    Each mode's field is a polynomial in the state, so a step that an event (x1 = 0)
    ends inside keeps the solver's order up to the located switch; the two fields agree
    at x1 = 0, where the unilateral tire force is continuous."""
    fs = car.k2 * (x2 - xb1) + car.c2 * (v2 - vb1)
    ft = jnp.where(airborne, 0.0, tire_law(car, xb1 - z))
    return (fs + ft) / car.m1 - car.g, -fs / car.m2 - car.g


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
    return (
        0.5 * car.m1 * vb1**2
        + 0.5 * car.m2 * v2**2
        + tire_potential(car, xb1 - z)
        + 0.5 * car.k2 * (x2 - xb1) ** 2
        + car.g * (car.m1 * xb1 + car.m2 * x2)
    )


# ---------------------------------------------------------------------------
# output channels


def output_channels(car: QuarterCar, xb1, x2, vb1, v2, z, channels, *, zdot=None, static=None):
    """Output channels from the absolute state (xb1, x2, vb1, v2) and road height z [m].

    Returns a dict {name: array} (arrays of the state's shape) for ``channels``, a
    sequence of names among `OUTPUT_CHANNELS`: ``x1`` = xb1 - z tire elongation [m],
    ``x2`` [m], ``v1`` = vb1 - z' [m/s] (needs ``zdot``), ``v2`` [m/s], ``a1`` = xb1''
    and ``a2`` = x2'' [m/s^2], ``tire_force`` [N] (compression positive), and from the static
    equilibrium (x1s, x2s): ``dx1`` = x1 - x1s, ``dx2`` = x2 - x2s and ``s`` =
    ``suspension_deflection`` = x2 - xb1 - (x2s - x1s) [m]. ``static`` is the car's
    ``static_equilibrium()`` (computed here if not given).
    """
    if static is None:
        static = car.static_equilibrium()
    x1s, x2s = static[0], static[1]
    x1 = xb1 - z
    if any(c in ("a1", "a2") for c in channels):
        a1, a2 = accelerations(car, xb1, x2, vb1, v2, z)
    out = {}
    for c in channels:
        if c == "x1":
            out[c] = x1
        elif c == "x2":
            out[c] = x2
        elif c == "v1":
            out[c] = vb1 - zdot
        elif c == "v2":
            out[c] = v2
        elif c == "a1":
            out[c] = a1
        elif c == "a2":
            out[c] = a2
        elif c == "tire_force":
            out[c] = tire_force(car, x1)
        elif c == "dx1":
            out[c] = x1 - x1s
        elif c == "dx2":
            out[c] = x2 - x2s
        elif c in ("s", "suspension_deflection"):
            out[c] = x2 - xb1 - (x2s - x1s)
        else:
            raise ValueError(f"unknown channel {c!r}")
    return out
