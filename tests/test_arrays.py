"""The host-to-device converter of the setup code (`qcar_jax._arrays.to_device`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import monitoring

from qcar_jax._arrays import as_float_array, to_device

_RECORD: list = []
_ON = [False]


def _listener(name, *args, **kwargs):
    if _ON[0]:
        _RECORD.append(name)


monitoring.register_event_duration_secs_listener(_listener)


def test_to_device_places_host_data_without_compiling():
    """Host data (NumPy arrays of shapes no program has seen, lists, Python and NumPy
    numbers) is placed with no tracing or compilation event: ``jnp.asarray`` of host data
    compiles a conversion program per shape and dtype in JAX 0.10, about 40 of them in a
    fit's setup. Values equal NumPy's; the dtype is JAX's canonical one, strongly typed
    (a Python float gives float64, not a weak type, so the jitted programs that take it
    see one signature); JAX arrays and tracers pass through."""
    host = [
        np.arange(13.0) + 0.25,
        np.ones((3, 11)),
        [1.5, 2.5, 3.5, 4.5, 5.5],
        2.0,
        3,
        True,
        np.float64(0.125),
    ]
    _RECORD.clear()
    _ON[0] = True
    try:
        placed = [to_device(x) for x in host] + [as_float_array(np.arange(17.0))]
        jax.block_until_ready(placed)
    finally:
        _ON[0] = False
    assert not [e for e in _RECORD if "compile" in e or "trace" in e], _RECORD
    for x, y in zip(host, placed, strict=False):
        a = np.asarray(x)
        assert isinstance(y, jax.Array) and not y.weak_type
        assert y.dtype == jax.dtypes.canonicalize_dtype(a.dtype)
        np.testing.assert_array_equal(np.asarray(y), a)
    assert placed[-1].dtype == jnp.float64 and not placed[-1].weak_type
    assert to_device(2.0, float).dtype == jnp.float64
    x = jnp.arange(3.0)
    assert to_device(x) is x or bool(jnp.all(to_device(x) == x))
    # inside a trace it is jnp.asarray of the tracer
    out = jax.jit(lambda v: to_device(v, float) * 2.0)(jnp.arange(4))
    np.testing.assert_array_equal(np.asarray(out), 2.0 * np.arange(4))
