"""Sweeps across processes: each process solves its share, every process gets all.

`distributed_exact_sweep` and `distributed_asymptotic_sweep` take the same
arguments as `exact_sweep` and `asymptotic_sweep` and return the same result,
computed by all processes of a ``jax.distributed`` run together
(`qcar_jax._distributed.initialize_distributed`): the flattened batch of (vehicle, z0, omega)
points is cut into one contiguous block per process (`qcar_jax._distributed.share`,
equal lengths, the last padded with copies of the last point), each process
solves its block on its own devices (``jax.local_devices()``: no collective inside
the solve, so processes never wait on each other mid-sweep), and one all-gather
(`qcar_jax._distributed.gather_rows`) gives every process the whole sweep, in
order. Each point is computed exactly as in a single-process sweep, so the
results agree with it to rounding (the same compiled per-point program; only the
batch it sits in differs). With one process these are `exact_sweep` and
`asymptotic_sweep` on the local devices.
"""

from __future__ import annotations

import jax
import numpy as np

from .._distributed import gather_rows, local_rows
from .._errors import QcarInputError
from ..model._car import QuarterCar
from ._asymptotic import asymptotic_sweep
from ._result import SteadyState
from ._sweep import exact_sweep, sweep_mesh


def _flat_batch(car: QuarterCar, omegas, z0):
    """(shape, car with flattened array fields, omegas, z0) broadcast together."""
    om = np.asarray(omegas, dtype=float)
    zz = np.asarray(z0, dtype=float)
    leaves = [np.asarray(a) for a in jax.tree.leaves(car)]
    shape = np.broadcast_shapes(om.shape, zz.shape, *(a.shape for a in leaves))
    flat = lambda a: np.broadcast_to(np.asarray(a, dtype=float), shape).reshape(-1)
    return shape, jax.tree.map(flat, car), flat(om), flat(zz)


def distributed_exact_sweep(car: QuarterCar, omegas, z0, **options) -> SteadyState:
    """`exact_sweep` of the broadcast batch of (``car``, ``omegas``, ``z0``), shared
    among the processes of a ``jax.distributed`` run; every process returns the
    whole result (NumPy arrays of the broadcast shape). ``options``: those of
    `exact_sweep` except ``mesh`` (each process uses its local devices).

    Every process must call it with the same inputs (each computes only its block).
    """
    if "mesh" in options:
        raise QcarInputError("distributed_exact_sweep uses each process's local devices")
    shape, flat_car, om, zz = _flat_batch(car, omegas, z0)
    n = om.size
    mine = lambda a: local_rows(a, n)
    part = exact_sweep(
        jax.tree.map(mine, flat_car),
        mine(om),
        mine(zz),
        mesh=sweep_mesh(jax.local_devices()),
        **options,
    )
    whole = gather_rows(part, n)
    return jax.tree.map(lambda a: a.reshape(shape + a.shape[1:]), whole)


def distributed_asymptotic_sweep(car: QuarterCar, omegas, z0, **options) -> SteadyState:
    """`asymptotic_sweep` of the 1-D frequencies ``omegas`` [rad/s] (``z0`` [m]
    scalar or of the same length), shared among the processes of a
    ``jax.distributed`` run; every process returns the whole result (NumPy arrays
    with a leading axis of len(omegas)). ``options``: those of `asymptotic_sweep`.

    Every process must call it with the same inputs (each computes only its block).
    """
    om = np.asarray(omegas, dtype=float)
    if om.ndim != 1:
        raise QcarInputError(f"omegas must be a 1-D array, got shape {om.shape}")
    n = om.size
    zz = np.asarray(z0, dtype=float)
    z_mine = local_rows(np.broadcast_to(zz, om.shape), n) if zz.ndim else zz
    part = asymptotic_sweep(car, local_rows(om, n), z_mine, **options)
    return gather_rows(part, n)


__all__ = ["distributed_asymptotic_sweep", "distributed_exact_sweep"]
