"""Array conventions shared by every layer: the one float-array converter.

Parameters and road data are stored as JAX arrays of the default float dtype
(float64 once ``jax_enable_x64`` is on, as the CLI and the tests do), so that
new values never recompile a jitted function (`equinox.filter_jit` treats
Python floats as static).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def as_float_array(x) -> jax.Array:
    """``x`` as a JAX array of the default float dtype.

    The dtype is given explicitly, so the result is strongly typed (not weak):
    a Python float and an array of the same value share one jit cache entry.
    Use as ``eqx.field(converter=as_float_array)`` and at public boundaries.
    """
    if isinstance(x, (int, float)):  # a host number: placed without a compiled conversion
        return jax.device_put(np.asarray(x, dtype=jax.dtypes.canonicalize_dtype(float)))
    return jnp.asarray(x, dtype=float)


def is_concrete(tree) -> bool:
    """No leaf of ``tree`` is a JAX tracer: its numbers can be read on the host (outside
    jit, vmap and grad in them)."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))
