"""Harmonic coefficients of a periodic steady state, shared by every method.

For z = z0 cos(omega t) a periodic response is reported, for each channel,
measured from the static equilibrium (xi = x - xs), as

    xi(t) = mean + sum_{k=1..H} (cos_k cos(k omega t) + sin_k sin(k omega t)).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp


class Harmonics(eqx.Module):
    """Mean and harmonic coefficients of x1 and x2 (from equilibrium), [m].

    Shapes (batch dims ``...`` first): ``mean (..., 2)``, ``cos (..., 2, H)``,
    ``sin (..., 2, H)``; channel axis 0 = x1 (tire elongation), 1 = x2 (sprung mass).
    """

    mean: jnp.ndarray
    cos: jnp.ndarray
    sin: jnp.ndarray

    @property
    def n_harmonics(self) -> int:
        return self.cos.shape[-1]

    def amplitude(self, k: int = 1):
        """Amplitude sqrt(c_k^2 + s_k^2) of harmonic k, shape (..., 2)."""
        return jnp.hypot(self.cos[..., k - 1], self.sin[..., k - 1])

    def evaluate(self, omega, t):
        """xi(t) (..., 2) at scalar time t [s] for frequency omega [rad/s]."""
        k = jnp.arange(1, self.n_harmonics + 1)
        ph = k * jnp.asarray(omega)[..., None, None] * t
        return self.mean + jnp.sum(self.cos * jnp.cos(ph) + self.sin * jnp.sin(ph), axis=-1)


class ChannelHarmonics(eqx.Module):
    """Mean and harmonics of one scalar channel: c(t) = mean + sum_k (cos_k cos k w t +
    sin_k sin k w t). Shapes ``mean (...)``, ``cos (..., H)``, ``sin (..., H)``."""

    mean: jnp.ndarray
    cos: jnp.ndarray
    sin: jnp.ndarray

    def amplitude(self, k: int = 1):
        """Amplitude sqrt(c_k^2 + s_k^2) of harmonic k, shape (...)."""
        return jnp.hypot(self.cos[..., k - 1], self.sin[..., k - 1])

    def evaluate(self, omega, t):
        """The channel at scalar time t [s] for frequency omega [rad/s], shape (...)."""
        k = jnp.arange(1, self.cos.shape[-1] + 1)
        ph = k * jnp.asarray(omega)[..., None] * t
        return self.mean + jnp.sum(self.cos * jnp.cos(ph) + self.sin * jnp.sin(ph), axis=-1)


def pad_harmonics(h: Harmonics, H: int) -> Harmonics:
    """``h`` with exactly H harmonics: truncated, or padded with zero coefficients."""
    Hh = h.cos.shape[-1]
    if Hh >= H:
        return Harmonics(mean=h.mean, cos=h.cos[..., :H], sin=h.sin[..., :H])
    pad = [(0, 0)] * (h.cos.ndim - 1) + [(0, H - Hh)]
    return Harmonics(mean=h.mean, cos=jnp.pad(h.cos, pad), sin=jnp.pad(h.sin, pad))
