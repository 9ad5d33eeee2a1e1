"""Batched, sharded programs of the sweeps, and the host side of their calls.

`exact_sweep` (`._sweep`) and its unilateral-contact shooting (`._contact_sweep`) both run
one per-point function vmapped over fixed-size batches of rows, sharded over a 1-D device
mesh, and move the results to the host as NumPy arrays; this module holds that once.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from .. import _executables as executables
from ..model._car import QuarterCar

__all__ = [
    "BatchedProgram",
    "assign_rows",
    "batched_program",
    "call_padded",
    "row_point",
    "to_host",
]

_CACHE: dict = {}


def row_point(row, contact: str = "bilateral"):
    """(car, omega, z0) of one row of a sweep batch: the seven parameters (`PARAM_NAMES`
    order), omega [rad/s], z0 [m]."""
    return QuarterCar(*(row[i] for i in range(7)), contact=contact), row[7], row[8]


class BatchedProgram:
    """A sweep's batched program: ``jit(shard_map(...))``, or through the on-disk
    executable cache when the CLI enabled it (`qcar_jax._executables`, no tracing in a
    warm process). ``rows``: how many rows this process will run through it in all; a
    short run is compiled for compile time where the CLI asked for it
    (`qcar_jax._executables.quick_compile`)."""

    def __init__(self, key: Hashable, fn: Callable):
        self.key, self.fn = key, fn
        self._jitted: dict = {}

    def __call__(self, *args, rows: int | None = None):
        quick = executables.quick_compile(args[0].shape[0] if rows is None else rows)
        extra = executables.QUICK_OPTIONS if quick else None
        if executables.enabled():
            return executables.call(("batched", self.key), self.fn, args, extra)
        jitted = self._jitted.get(quick)
        if jitted is None:
            options = executables.options(extra)
            jitted = self._jitted[quick] = jax.jit(self.fn, compiler_options=options)
        return jitted(*args)


def batched_program(
    key: Hashable, make: Callable[[], Callable], mesh: jax.sharding.Mesh, *, per_row: bool = True
) -> BatchedProgram:
    """``jit(shard_map(vmap(make())))`` over the mesh's one axis, built once per (``key``,
    devices) and cached for the process (``make`` is called only on a miss).
    ``per_row=False``: ``make()`` is already a function of a batch of rows (each device's
    block), used as it is."""
    axis = mesh.axis_names[0]
    full = (key, tuple(d.id for d in mesh.devices.flat), per_row)
    fn = _CACHE.get(full)
    if fn is None:
        one = jax.vmap(make()) if per_row else make()
        sharded = jax.shard_map(
            one, mesh=mesh, in_specs=P(axis), out_specs=P(axis), check_vma=False
        )
        fn = BatchedProgram(full, sharded)
        _CACHE[full] = fn
    return fn


def to_host(x) -> np.ndarray:
    """A (possibly multi-process) array as one NumPy array on every process."""
    if getattr(x, "is_fully_addressable", True):
        return np.asarray(x)
    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def call_padded(fn: BatchedProgram, mesh: jax.sharding.Mesh, args: Sequence, size: int, rows=None):
    """``fn`` on NumPy ``args`` (k rows each) padded to ``size`` rows with the last row
    (which converges like it; discarded), sharded over ``mesh``; NumPy outputs cut to the
    k rows given. ``rows``: the rows ``fn`` runs in all (default ``size``: this call)."""
    k = np.asarray(args[0]).shape[0]
    sharding = NamedSharding(mesh, P(mesh.axis_names[0]))
    xs = []
    for a in args:
        a = np.asarray(a)
        a = np.concatenate([a, np.repeat(a[-1:], size - k, axis=0)], 0)
        xs.append(jax.make_array_from_callback(a.shape, sharding, lambda i, a=a: a[i]))
    return jax.tree.map(lambda a: to_host(a)[:k], fn(*xs, rows=size if rows is None else rows))


def assign_rows(a, idx, b) -> np.ndarray:
    """A copy of ``a`` with rows ``idx`` replaced by ``b``."""
    a = np.array(a, copy=True)
    a[idx] = b
    return a
