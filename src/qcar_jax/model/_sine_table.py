"""A sum of sinusoids tabulated once, evaluated by quintic Hermite interpolation.

A random road realised as z(t) = sum_i a_i cos(w_i t + phi_i) (`ISO8608`, 1000 lines by
default) costs two transcendental functions per line at every Runge-Kutta stage: on an
x86_64 core about 75 us per evaluation, 90 % of a simulation's time. Tabulated once per
simulated span, an evaluation is a table lookup and a degree-5 polynomial.

**The table** holds z, z', z'' at the knots t_k = t0 + k h, exact to rounding: in blocks
of B knots, z(t_b + j h) = Re sum_i c_bi e_ij with c_bi = a_i exp(i(w_i t_b + phi_i)) and
e_ij = exp(i w_i j h), one real matrix product (NumPy/BLAS, host side) for the three
channels; the trigonometric functions are evaluated once per block and line, not per
knot.

**Between knots** the quintic Hermite interpolant of (z, z', z'') at both ends: z, z', z''
continuous, error at most z^(6) h^6 / 46080 in z. The knot spacing is
h = `STEP_FACTOR` / w_max (w_max the highest line, 2 pi n_max v). Measured on a 1000-line
class D road at 20 m/s (w_max = 355 rad/s, h = 2e-4 s) at 4000 random times, as fractions
of each channel's largest value: z 7e-14 (rounding), z' 3.5e-11, z'' 5e-9 (spacing factor
0.2: 3e-11, 6e-9, 4e-7; 0.1: 5e-13, 2e-10, 2e-8). The equations of motion use z only; z'
enters the output v1. 60 s of road: 304 000 knots, 7 MB, built in 0.4 s on one x86_64
core.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

#: knot spacing h = STEP_FACTOR / w_max: z exact to rounding, z' to ~4e-11 of its largest
#: value (module docstring)
STEP_FACTOR = 0.07
#: knots per block of the tabulating matrix product (fewer trigonometric calls per knot)
BLOCK = 256


def tabulate_sines(amplitude, omega, phase, t0: float, h: float, n: int) -> np.ndarray:
    """(3, n) array of z, z', z'' [m, m/s, m/s^2] of sum_i a_i cos(w_i t + phi_i) at the
    knots t0 + k h, k = 0..n-1, exact to rounding (blocked matrix product; host NumPy)."""
    a, w, ph = (np.asarray(x, dtype=float) for x in (amplitude, omega, phase))
    nb = -(-n // BLOCK)
    theta = np.outer(t0 + h * BLOCK * np.arange(nb), w) + ph
    c, s = np.cos(theta), np.sin(theta)
    e = np.outer(w * h, np.arange(BLOCK))
    er, ei = np.cos(e), np.sin(e)
    # z = Re sum a e^{i th}, z' = Re sum i w a e^{i th}, z'' = Re sum -w^2 a e^{i th}
    cr = np.concatenate([a * c, -w * a * s, -(w**2) * a * c])
    ci = np.concatenate([a * s, w * a * c, -(w**2) * a * s])
    out = cr @ er - ci @ ei
    return out.reshape(3, nb * BLOCK)[:, :n]


@jax.jit
def quintic_hermite(values, t0, h, t):
    """(z, z', z'') at time ``t`` [s] of the quintic Hermite interpolant of the table
    ``values`` (3, n) = z, z', z'' at the knots t0 + k h (index clamped to the span).
    Jitted: an integrator traces the road at every stage and event; as a nested jit it is
    traced and lowered once (0.8 s of a 60 s simulation's 2.3 s of tracing otherwise)."""
    n = values.shape[1]
    x = (t - t0) / h
    i = jnp.clip(jnp.floor(x), 0, n - 2).astype(jnp.int32)
    s = x - i
    z0, d0, e0 = values[0, i], values[1, i] * h, values[2, i] * h * h
    z1, d1, e1 = values[0, i + 1], values[1, i + 1] * h, values[2, i + 1] * h * h
    # quintic Hermite basis on s in [0, 1] and its first two derivatives
    s2 = s * s
    s3 = s2 * s
    h0 = 1 - s3 * (10 - 15 * s + 6 * s2)
    h1 = s - s3 * (6 - 8 * s + 3 * s2)
    h2 = 0.5 * s2 * (1 - 3 * s + 3 * s2 - s3)
    h4 = -s3 * (4 - 7 * s + 3 * s2)
    h5 = 0.5 * s3 * (1 - 2 * s + s2)
    dh0 = -30 * s2 * (1 - 2 * s + s2)
    dh1 = 1 - s2 * (18 - 32 * s + 15 * s2)
    dh2 = 0.5 * s * (2 - 9 * s + 12 * s2 - 5 * s3)
    dh4 = -s2 * (12 - 28 * s + 15 * s2)
    dh5 = 0.5 * s2 * (3 - 8 * s + 5 * s2)
    ddh0 = -60 * s * (1 - 3 * s + 2 * s2)
    ddh1 = -s * (36 - 96 * s + 60 * s2)
    ddh2 = 0.5 * (2 - 18 * s + 36 * s2 - 20 * s3)
    ddh4 = -s * (24 - 84 * s + 60 * s2)
    ddh5 = 0.5 * s * (6 - 24 * s + 20 * s2)
    dz = z1 - z0  # h3 = 1 - h0: z0 h0 + z1 h3 = z0 + dz (1 - h0)
    z = z0 + dz * (1 - h0) + d0 * h1 + e0 * h2 + d1 * h4 + e1 * h5
    zd = (-dz * dh0 + d0 * dh1 + e0 * dh2 + d1 * dh4 + e1 * dh5) / h
    zdd = (-dz * ddh0 + d0 * ddh1 + e0 * ddh2 + d1 * ddh4 + e1 * ddh5) / (h * h)
    return z, zd, zdd
