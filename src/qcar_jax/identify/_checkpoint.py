"""Checkpoints of a fit: the iterate saved atomically as .npz, and resumed.

A checkpoint holds ``params`` (the fitted parameters' values [SI], in ``fit``
order), ``u`` (all unknowns), the continuation ``stage``, the ``iteration``
count and a ``fingerprint`` of the fitted names and the logs (times, z,
channels), so that a checkpoint of another fit is refused.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import numpy as np

from .._errors import QcarInputError
from .._io import atomic_write_bytes
from ._problem import Problem


def fingerprint(fit, logs) -> str:
    """Hash of the fitted names and the logs' times, z and channels."""
    h = hashlib.sha256()
    h.update(",".join(fit).encode())
    for lg in logs:
        h.update(np.asarray(lg.t).tobytes())
        h.update(np.asarray(lg.z).tobytes())
        h.update(",".join(lg.channels).encode())
    return h.hexdigest()[:32]


def save_checkpoint(path, prob: Problem, u, fit, logs, stage, iteration) -> None:
    """Write the iterate ``u`` of ``prob`` to ``path`` atomically."""
    car, _ = prob.unpack(u)
    params = np.array([float(getattr(car, n)) for n in fit])
    buf = io.BytesIO()
    np.savez(
        buf,
        params=params,
        u=np.asarray(u),
        stage=stage,
        iteration=iteration,
        fingerprint=np.array(fingerprint(fit, logs)),
    )
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path, fit, logs) -> dict | None:
    """{params, u, stage, iteration} from ``path`` (None if there is no such
    file); `QcarInputError` if unreadable or from a different fit."""
    if not Path(path).is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as f:
            d = {k: np.asarray(f[k]) for k in f.files}
    except Exception as e:  # noqa: BLE001
        raise QcarInputError(f"checkpoint {str(path)!r} is not readable: {e}") from e
    if str(d.get("fingerprint", "")) != fingerprint(fit, logs):
        raise QcarInputError(
            f"checkpoint {str(path)!r} is from a different fit (other logs or --fit); "
            "remove it or drop --resume"
        )
    return {
        "params": d["params"],
        "u": d["u"],
        "stage": int(d["stage"]),
        "iteration": int(d["iteration"]),
    }
