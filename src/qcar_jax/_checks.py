"""Value checks on traced data and the float32 warning (JAX-side companions of `_errors`)."""

from __future__ import annotations

import warnings

import equinox as eqx
import jax.numpy as jnp


def check(x, pred, msg: str):
    """Attach a runtime check to ``x`` (works under jit and vmap; see ``eqx.error_if``).

    The returned value must be used, otherwise the check is removed.
    """
    return eqx.error_if(x, pred, msg)


_warned_f32 = False


def warn_if_float32(*xs) -> None:
    """Warn (once per process) when physics is about to run in float32.

    Called at trace time. The tire deflection is ~1e-2 m while the quantities
    of interest (mean shifts, higher harmonics, gradients) are 1e-6 of that:
    float32 rounding (1e-7 relative) ruins them. Enable float64 with
    ``jax.config.update("jax_enable_x64", True)`` before creating arrays.
    """
    global _warned_f32
    if _warned_f32:
        return
    for x in xs:
        dt = getattr(x, "dtype", None)
        if dt is not None and jnp.issubdtype(dt, jnp.floating) and jnp.finfo(dt).bits < 64:
            _warned_f32 = True
            warnings.warn(
                "qcar_jax is running in float32: results (higher harmonics, mean shifts, "
                "gradients, fits) lose most of their digits. Enable float64 with "
                "jax.config.update('jax_enable_x64', True) at program start.",
                stacklevel=3,
            )
            return
