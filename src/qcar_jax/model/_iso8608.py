"""The ISO 8608 road spectrum, owned here once: class table, Gd(n), checks.

Displacement PSD of a road class (one-sided, spatial frequency n in cycles/m):

    Gd(n) = Gd(n0) (n / n0)^-2,   n0 = 0.1 cycles/m,

with Gd(n0) = 16e-6 * 4^k m^3 for the k-th class A..H. Driven over at speed v
[m/s], the temporal displacement PSD is Gz(f) = Gd(f/v)/v [m^2/Hz] and the road
velocity is white: one-sided PSD 4 pi^2 Gd(n0) n0^2 v = 2 W, with
W = 2 pi^2 Gd(n0) n0^2 v [m^2/s] its two-sided intensity. Power of the band
[n_a, n_b]: Gd(n0) n0^2 (1/n_a - 1/n_b) [m^2].

The sum-of-sinusoids realisation (`ISO8608`) and the spectrum description used
by the frequency-domain ride metrics (`RoadSpectrum`) both build on these
functions (model/_roads.py).
"""

from __future__ import annotations

import math
import numbers

import jax.numpy as jnp
import numpy as np

from .._errors import QcarInputError

ISO8608_CLASSES = "ABCDEFGH"
ISO8608_N0 = 0.1  # reference spatial frequency [cycles/m]
ISO8608_N_MIN = 0.011  # default band [cycles/m]
ISO8608_N_MAX = 2.83


def iso8608_gd0(road_class: str) -> float:
    """Geometric-mean displacement PSD Gd(n0) [m^3] of an ISO 8608 class A..H:
    16e-6 * 4^k for the k-th class (A: 16e-6, B: 64e-6, C: 256e-6, ...)."""
    c = str(road_class).upper()
    if len(c) != 1 or c not in ISO8608_CLASSES:
        raise QcarInputError(f"unknown ISO 8608 road class {road_class!r}; use one of A-H")
    return 16e-6 * 4 ** ISO8608_CLASSES.index(c)


def check_speed_band(speed, n_min, n_max) -> None:
    """Raise `QcarInputError` unless ``speed`` [m/s] is a positive finite real
    number and 0 < n_min < n_max < inf [cycles/m]. Host-side (concrete values),
    once at each public constructor (`ISO8608.make`, `RoadSpectrum.iso8608`)."""
    if not (isinstance(speed, numbers.Real) and math.isfinite(speed) and speed > 0):
        raise QcarInputError(f"road speed = {speed!r} must be positive and finite")
    if not (0 < n_min < n_max and math.isfinite(n_max)):
        raise QcarInputError(
            f"road band must satisfy 0 < n_min < n_max (cycles/m), got n_min={n_min}, n_max={n_max}"
        )


def displacement_psd_spatial(gd0, n):
    """Gd(n) = gd0 (n/n0)^-2 [m^3], one-sided, n in cycles/m."""
    return gd0 * (n / ISO8608_N0) ** -2


def displacement_psd_temporal(gd0, speed, f):
    """Gz(f) = Gd(f/v)/v [m^2/Hz], one-sided, f in Hz, at speed v [m/s]."""
    return displacement_psd_spatial(gd0, f / speed) / speed


def white_velocity_intensity(gd0, speed):
    """W = 2 pi^2 Gd(n0) n0^2 v [m^2/s]: two-sided intensity of the road velocity."""
    return 2 * jnp.pi**2 * gd0 * ISO8608_N0**2 * speed


def band_power(gd0, n_lo, n_hi):
    """Displacement variance of the band [n_lo, n_hi] cycles/m: the integral of
    Gd(n) over it, Gd(n0) n0^2 (1/n_lo - 1/n_hi) [m^2] (NumPy or JAX arrays)."""
    return gd0 * ISO8608_N0**2 * (1 / n_lo - 1 / n_hi)


def sub_band_lines(n_min: float, n_max: float, components: int):
    """``components`` log-spaced sub-bands of [n_min, n_max]: their geometric
    centres n_i [cycles/m] and edges (NumPy arrays of length K and K + 1)."""
    edges = np.geomspace(n_min, n_max, components + 1)
    return np.sqrt(edges[:-1] * edges[1:]), edges


def band_of_lines(n) -> tuple[float, float]:
    """The band [n_min, n_max] cycles/m that line frequencies ``n`` sample: their
    sub-bands' outer edges, for log-spaced lines at geometric centres (as
    `sub_band_lines` makes them) or evenly spaced lines at midpoints."""
    n = np.asarray(n, dtype=float)
    if n.ndim != 1 or len(n) < 2 or not np.all(np.diff(n) > 0):
        raise QcarInputError("ISO8608 road: need at least two increasing line frequencies")
    r = n[1:] / n[:-1]
    d = np.diff(n)
    if np.allclose(r, r[0], rtol=1e-9, atol=0):  # log-spaced sub-bands, geometric centres
        return n[0] / np.sqrt(r[0]), n[-1] * np.sqrt(r[0])
    if np.allclose(d, d[0], rtol=1e-9, atol=0):  # evenly spaced, midpoints
        return n[0] - d[0] / 2, n[-1] + d[0] / 2
    raise QcarInputError("ISO8608 road: line frequencies are neither log- nor evenly spaced")
