"""Runs across processes (``jax.distributed``): start-up, shares of a batch, gathers.

Infrastructure (no layer imported): `initialize_distributed` starts ``jax.distributed`` (CPU
collectives by Gloo, so that several processes on one machine or on several
hosts exchange results); `share` gives each process a contiguous block of a
batch of n rows (all blocks of one length m = ceil(n / processes), the last
padded with copies of the batch's last row, so that every process runs the same
compiled program); `gather_rows` all-gathers the per-process blocks of a PyTree
of arrays in process order and drops the padding, so every process ends with the
whole batch; `gather_objects` does the same for picklable Python objects (a list
per process). With one process every function is the identity (no collective
runs). The sweeps and fleet fits built on them:
`qcar_jax.steady._distributed` and `qcar_jax.identify._fleet.fit_fleet_distributed`
(docs/distributed.md).
"""

from __future__ import annotations

import os
import pickle

import jax
import numpy as np
from jax.experimental import multihost_utils

from ._errors import QcarInputError

ENV = ("QCAR_COORDINATOR", "QCAR_NUM_PROCESSES", "QCAR_PROCESS_ID")
"""Environment variables read by `initialize_distributed` for arguments not given."""


def _env_int(name: str):
    v = os.environ.get(name)
    if v is None or v == "":
        return None
    try:
        return int(v)
    except ValueError:
        raise QcarInputError(f"{name}={v!r} is not an integer") from None


def initialize_distributed(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    *,
    local_device_ids=None,
    timeout_s: int = 300,
) -> None:
    """Start ``jax.distributed`` for this process (call once, first thing, before
    any other JAX work; float64 can be enabled before or after).

    Args:
        coordinator_address: ``"host:port"`` of process 0 (every process gives the
            same); default ``$QCAR_COORDINATOR``. With none given at all, JAX's own
            cluster detection (SLURM, Open MPI, ...) is tried.
        num_processes: how many processes (default ``$QCAR_NUM_PROCESSES``).
        process_id: this process, 0 .. num_processes - 1 (default ``$QCAR_PROCESS_ID``).
        local_device_ids: devices of this process (e.g. one GPU each).
        timeout_s: how long to wait for every process to join [s].

    On CPU the collectives are Gloo's (``jax_cpu_collectives_implementation``, the
    default of recent JAX; set here where it is unset). A process that cannot
    reach the coordinator within ``timeout_s`` fails with JAX's error.
    """
    coordinator_address = coordinator_address or os.environ.get(ENV[0]) or None
    num_processes = _env_int(ENV[1]) if num_processes is None else int(num_processes)
    process_id = _env_int(ENV[2]) if process_id is None else int(process_id)
    if num_processes is not None and num_processes < 1:
        raise QcarInputError(f"num_processes = {num_processes} must be >= 1")
    if process_id is not None and num_processes is not None:
        if not 0 <= process_id < num_processes:
            raise QcarInputError(f"process_id = {process_id} must be in 0 .. {num_processes - 1}")
    if jax.config.values.get("jax_cpu_collectives_implementation") in (None, "", "none"):
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=coordinator_address,
        num_processes=num_processes,
        process_id=process_id,
        local_device_ids=local_device_ids,
        initialization_timeout=int(timeout_s),
    )


def share(n: int, index: int | None = None, count: int | None = None) -> tuple[int, int, int]:
    """This process's block of a batch of ``n`` rows: (start, stop, m) with the
    rows start .. stop - 1 its own and m = ceil(n / count) the common block length
    (stop - start < m for the last blocks; they are padded to m). ``index`` and
    ``count`` default to ``jax.process_index()`` and ``jax.process_count()``."""
    index = jax.process_index() if index is None else int(index)
    count = jax.process_count() if count is None else int(count)
    n = int(n)
    if n < 1:
        raise QcarInputError("nothing to share: the batch is empty")
    m = -(-n // count)
    start = min(index * m, n)
    return start, min(start + m, n), m


def local_rows(x, n: int, index: int | None = None, count: int | None = None) -> np.ndarray:
    """This process's block (length m of `share`) of the first axis of ``x``
    (n rows), padded with copies of row n - 1."""
    x = np.asarray(x)
    start, stop, m = share(n, index, count)
    idx = np.minimum(np.arange(start, start + m), n - 1)
    return x[idx]


def gather_rows(tree, n: int):
    """Every process's block (leading axis m of `share`) of each array of
    ``tree``, concatenated in process order and cut to the ``n`` rows of the
    batch: the whole batch, on every process (host NumPy arrays; one
    ``process_allgather``). Every process must call it with the same structure."""
    tree = jax.tree.map(np.asarray, tree)
    if jax.process_count() == 1:
        return jax.tree.map(lambda a: a[:n], tree)
    out = multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree.map(lambda a: np.asarray(a)[:n], out)


def gather_objects(items: list) -> list:
    """The lists ``items`` of every process (picklable objects), concatenated in
    process order, on every process (pickled to bytes, padded to the longest,
    all-gathered). For trusted peers only: the bytes are unpickled."""
    if jax.process_count() == 1:
        return list(items)
    blob = np.frombuffer(pickle.dumps(list(items)), dtype=np.uint8)
    sizes = multihost_utils.process_allgather(np.asarray([blob.size], dtype=np.int64))
    sizes = np.asarray(sizes).reshape(-1)
    buf = np.zeros(int(sizes.max()), dtype=np.uint8)
    buf[: blob.size] = blob
    every = np.asarray(multihost_utils.process_allgather(buf))
    out: list = []
    for k, size in enumerate(sizes):
        out.extend(pickle.loads(every[k, : int(size)].tobytes()))
    return out


__all__ = ["gather_objects", "gather_rows", "initialize_distributed", "local_rows", "share"]
