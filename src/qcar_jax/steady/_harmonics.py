"""Harmonic coefficients of a periodic steady state, shared by every method.

For z = z0 cos(omega t) a periodic response is reported, for each channel,
measured from the static equilibrium (xi = x - xs), as

    xi(t) = mean + sum_{k=1..H} (cos_k cos(k omega t) + sin_k sin(k omega t)).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np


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


def sweep_header(H: int, prefix: str = "") -> list[str]:
    """Sweep CSV column names of FORMATS.md (without ``omega`` and flags)."""
    cols = []
    for ch in ("x1", "x2"):
        cols.append(f"{prefix}{ch}_mean")
        for k in range(1, H + 1):
            cols += [f"{prefix}{ch}_c{k}", f"{prefix}{ch}_s{k}"]
    return cols


def sweep_columns(h: Harmonics, H: int, prefix: str = "") -> dict[str, np.ndarray]:
    """{column: values} for a batch of `Harmonics` (batch shape (N,)), H harmonics
    (missing harmonics are written as 0)."""
    mean, cos, sin = (np.asarray(a) for a in (h.mean, h.cos, h.sin))
    Hh = cos.shape[-1]
    out = {}
    for i, ch in enumerate(("x1", "x2")):
        out[f"{prefix}{ch}_mean"] = mean[:, i]
        for k in range(1, H + 1):
            c = cos[:, i, k - 1] if k <= Hh else np.zeros(len(mean))
            s = sin[:, i, k - 1] if k <= Hh else np.zeros(len(mean))
            out[f"{prefix}{ch}_c{k}"] = c
            out[f"{prefix}{ch}_s{k}"] = s
    return out
