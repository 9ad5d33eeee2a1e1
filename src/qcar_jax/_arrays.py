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
    if _is_host(x):  # placed without a compiled conversion (`to_device`)
        return jax.device_put(np.asarray(x, dtype=jax.dtypes.canonicalize_dtype(float)))
    return jnp.asarray(x, dtype=float)


def _is_host(x) -> bool:
    """Host data only: numbers, NumPy arrays, and lists or tuples of them (a list holding
    a JAX array or a tracer goes through ``jnp.asarray``)."""
    if isinstance(x, (list, tuple)):
        return all(_is_host(v) for v in x)
    return isinstance(x, (int, float, bool, np.ndarray, np.generic))


def to_device(x, dtype=None) -> jax.Array:
    """Host data (a NumPy array, a Python or NumPy number, a list of numbers) as a JAX
    array, by a transfer: ``jnp.asarray`` of host data compiles a small conversion
    program per shape and dtype (10-50 ms each in a fresh process, even from JAX's
    persistent cache), which adds up in the host-side setup of a fit. JAX arrays and
    tracers go through ``jnp.asarray``. The result is strongly typed (a Python float
    gives float64, not a weak type), with JAX's canonical dtype."""
    if not _is_host(x):
        return jnp.asarray(x, dtype=dtype)
    a = np.asarray(x, dtype=dtype)
    return jax.device_put(a.astype(jax.dtypes.canonicalize_dtype(a.dtype), copy=False))


def is_concrete(tree) -> bool:
    """No leaf of ``tree`` is a JAX tracer: its numbers can be read on the host (outside
    jit, vmap and grad in them)."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))
