"""ISO 2631-1 frequency weighting Wk (vertical whole-body vibration) as an analog filter.

ISO 2631-1:1997, Annex A, defines each weighting as a product of four analog
transfer functions of the Laplace variable s (omega_i = 2 pi f_i):

- band limiting, high pass (2nd-order Butterworth, Q1 = 1/sqrt 2):
  Hh(s) = s^2 / (s^2 + omega1 s / Q1 + omega1^2)
- band limiting, low pass (2nd-order Butterworth):
  Hl(s) = omega2^2 / (s^2 + omega2 s / Q1 + omega2^2)
- acceleration-velocity transition:
  Ht(s) = (1 + s/omega3) / (1 + s/(Q4 omega4) + s^2/omega4^2)
- upward step: Hs(s) = (1 + s/(Q5 omega5) + s^2/omega5^2) / (1 + s/(Q6 omega6)
  + s^2/omega6^2) (omega5/omega6)^2
  = (s^2 + omega5 s/Q5 + omega5^2) / (s^2 + omega6 s/Q6 + omega6^2)

with, for Wk: f1 = 0.4 Hz, f2 = 100 Hz, f3 = f4 = 12.5 Hz, Q4 = 0.63,
f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz, Q6 = 0.91. Wk(s) = Hh Hl Ht Hs has
relative degree 3 (strictly proper), gain ~0.5 below 2 Hz and ~1 at 4-10 Hz.

`wk_response` evaluates Wk(i 2 pi f); `wk_state_space` gives a balanced
8-state realisation (a cascade of four scaled second-order sections) for
Lyapunov-equation variances; `wk_filter_samples` weights a uniformly sampled
signal by FFT.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

# ISO 2631-1:1997 Table A.2, weighting Wk.
WK_F1 = 0.4
WK_F2 = 100.0
WK_F3 = 12.5
WK_F4 = 12.5
WK_Q4 = 0.63
WK_F5 = 2.37
WK_Q5 = 0.91
WK_F6 = 3.35
WK_Q6 = 0.91
_Q1 = 1.0 / math.sqrt(2.0)


def _w(f):
    return 2.0 * math.pi * f


def _sections():
    """Four biquads (b2, b1, b0, a1, a0): H = (b2 s^2 + b1 s + b0)/(s^2 + a1 s + a0)."""
    w1, w2, w3, w4, w5, w6 = map(_w, (WK_F1, WK_F2, WK_F3, WK_F4, WK_F5, WK_F6))
    return (
        (1.0, 0.0, 0.0, w1 / _Q1, w1**2),  # Hh
        (0.0, 0.0, w2**2, w2 / _Q1, w2**2),  # Hl
        (0.0, w4**2 / w3, w4**2, w4 / WK_Q4, w4**2),  # Ht
        (1.0, w5 / WK_Q5, w5**2, w6 / WK_Q6, w6**2),  # Hs
    )


def wk_transfer(s):
    """Wk(s) for complex Laplace variable ``s`` [rad/s] (any shape)."""
    h = jnp.ones_like(s)
    for b2, b1, b0, a1, a0 in _sections():
        h = h * (b2 * s**2 + b1 * s + b0) / (s**2 + a1 * s + a0)
    return h


def wk_response(f):
    """Complex Wk(i 2 pi f) at frequency ``f`` [Hz]."""
    f = jnp.asarray(f, dtype=float)
    return wk_transfer(1j * 2.0 * jnp.pi * f)


def wk_gain(f):
    """|Wk(i 2 pi f)| at ``f`` [Hz] (dimensionless)."""
    return jnp.abs(wk_response(f))


def wk_state_space():
    """(A, B, C, D) of Wk: x' = A x + B u, y = C x + D u, 8 states, D = 0.

    Each section is realised in a scaled controllable form with states of the
    same order of magnitude as its input (x1 = omega0^2 q, x2 = omega0 q', where
    q'' + a1 q' + a0 q = u), and the four are connected in series
    (Hh -> Hl -> Ht -> Hs). Returns NumPy-free JAX arrays (float).
    """
    A = jnp.zeros((0, 0))
    B = jnp.zeros((0, 1))
    C = jnp.zeros((1, 0))
    D = jnp.ones((1, 1))
    for b2, b1, b0, a1, a0 in _sections():
        w0 = math.sqrt(a0)
        As = jnp.array([[0.0, w0], [-w0, -a1]])
        Bs = jnp.array([[0.0], [w0]])
        # y = (b0 - b2 a0) q + (b1 - b2 a1) q' + b2 u, with q = x1/w0^2, q' = x2/w0
        Cs = jnp.array([[(b0 - b2 * a0) / w0**2, (b1 - b2 * a1) / w0]])
        Ds = jnp.array([[b2]])
        n = A.shape[0]
        A = jnp.block([[A, jnp.zeros((n, 2))], [Bs @ C, As]])
        B = jnp.concatenate([B, Bs @ D], axis=0)
        C = jnp.concatenate([Ds @ C, Cs], axis=1)
        D = Ds @ D
    return A, B, C, D


def wk_filter_samples(x, dt):
    """Wk-weight a uniformly sampled acceleration ``x`` [m/s^2] (interval ``dt`` [s]).

    Multiplies the DFT by Wk(i 2 pi f) (treats the record as periodic: discard
    ~2 s at either end of a long record if the wrap-around matters).
    """
    x = jnp.asarray(x, dtype=float)
    n = x.shape[-1]
    f = jnp.fft.rfftfreq(n, d=dt)
    return jnp.fft.irfft(jnp.fft.rfft(x) * wk_response(f), n=n)
