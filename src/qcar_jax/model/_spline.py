"""The natural cubic spline: one second-derivative solve, one evaluation.

Used by measured road profiles (`Sampled`) and by the fit, which evaluates the
spline through a log's ground height at every Runge-Kutta stage time. Knots
``t`` [s] strictly increasing (any spacing), values ``z`` [m]; ``m`` are the
spline's second derivatives at the knots [m/s^2], zero at both ends (natural
end conditions). On the interval [t_i, t_i+1] of width h, with fractional
positions a = (t_i+1 - t)/h and b = (t - t_i)/h (a + b = 1):

    z(t)   = a z_i + b z_i+1 + ((a^3 - a) m_i + (b^3 - b) m_i+1) h^2 / 6
    z'(t)  = (z_i+1 - z_i)/h + ((1 - 3 a^2) m_i + (3 b^2 - 1) m_i+1) h / 6
    z''(t) = a m_i + b m_i+1

Everything is a pure JAX function, differentiable in ``z`` (the solve is a
JAX tridiagonal solve), so a traced ground height may be fitted.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


@jax.jit  # one compiled program per shape, also when called eagerly
def natural_spline_second_derivatives(t, z, n_valid=None):
    """Second derivatives ``m`` (N,) at the knots of the natural cubic spline
    through the samples (t, z), each of shape (N,).

    ``n_valid``: the spline passes through the first ``n_valid`` samples only
    (logs padded to a common length); the knots beyond get m = 0 and do not
    couple to the real ones. ``None`` (default) means all N. It may be traced.
    """
    n = t.shape[0]
    if n < 3:
        return jnp.zeros_like(z)
    if n_valid is None:
        n_valid = n
    h = jnp.diff(t)
    dz = jnp.diff(z)
    i = jnp.arange(1, n - 1)  # the interior knots, one tridiagonal row each
    active = i < n_valid - 1
    rhs = jnp.where(active, 6 * (dz[1:] / h[1:] - dz[:-1] / h[:-1]), 0.0)
    d = jnp.where(active, 2 * (h[:-1] + h[1:]), 1.0)
    dl = jnp.where(active & (i > 1), h[:-1], 0.0)
    du = jnp.where(active & (i < n - 2), h[1:], 0.0)
    inner = jax.lax.linalg.tridiagonal_solve(dl, d, du, rhs[:, None])[:, 0]
    zero = jnp.zeros(1, z.dtype)
    return jnp.concatenate([zero, inner, zero])


def interval_index(t, ts):
    """Index i of the interval [t_i, t_i+1] holding each time ``ts``, clipped to
    the first and the last interval (the end cubics extrapolate)."""
    return jnp.clip(jnp.searchsorted(t, ts, side="right") - 1, 0, t.shape[0] - 2)


def cubic_value(z0, z1, m0, m1, h, a, b):
    """Spline value on an interval of width ``h`` with end values z0, z1 and end
    second derivatives m0, m1, at fractional positions a, b (a + b = 1)."""
    return a * z0 + b * z1 + ((a**3 - a) * m0 + (b**3 - b) * m1) * h**2 / 6


@jax.jit  # one compiled program per shape, also when called eagerly
def evaluate(t, z, m, ts):
    """(z, z', z'') of the spline with knots ``t``, values ``z`` and second
    derivatives ``m`` at the times ``ts`` (any shape; outside [t_0, t_end] the end
    cubic is extrapolated). Units: those of z per s^0, s^1, s^2."""
    i = interval_index(t, ts)
    t0, t1 = t[i], t[i + 1]
    h = t1 - t0
    a, b = (t1 - ts) / h, (ts - t0) / h
    z0, z1, m0, m1 = z[i], z[i + 1], m[i], m[i + 1]
    value = cubic_value(z0, z1, m0, m1, h, a, b)
    slope = (z1 - z0) / h + ((1 - 3 * a**2) * m0 + (3 * b**2 - 1) * m1) * h / 6
    curvature = a * m0 + b * m1
    return value, slope, curvature


def values_at_fractions(t, z, m, b):
    """Spline values at the fractional positions ``b`` (K,) in [0, 1] of every
    interval: an (N-1, K) array, row i at t_i + b (t_i+1 - t_i)."""
    h = jnp.diff(t)[:, None]
    return cubic_value(z[:-1, None], z[1:, None], m[:-1, None], m[1:, None], h, 1.0 - b, b)


def values_at_fractions_transpose(t, b, S):
    """The transpose of `values_at_fractions` in (z, m): (z_bar, m_bar), each (..., N),
    for cotangents ``S`` (..., N-1, K) of its values: sums over the fractions and shifts
    by one knot (JAX's transpose of the gathers ran 4x slower on a 20000-sample log)."""
    h2 = jnp.diff(t) ** 2 / 6
    a = 1.0 - b

    def pad(x, lo, hi):
        return jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(lo, hi)])

    za, zb = jnp.sum(S * a, axis=-1), jnp.sum(S * b, axis=-1)
    ma, mb = jnp.sum(S * (a**3 - a), axis=-1) * h2, jnp.sum(S * (b**3 - b), axis=-1) * h2
    return pad(za, 0, 1) + pad(zb, 1, 0), pad(ma, 0, 1) + pad(mb, 1, 0)
