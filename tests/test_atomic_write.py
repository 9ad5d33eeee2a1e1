"""An interrupt in the middle of a write leaves the old file (or none), never a partial
one, and no temporary file behind."""

import os

import numpy as np
import pytest

from qcar_jax import _io

OLD = b"t,z\n0,0\n1,0\n"
NEW = b"t,z\n" + b"".join(b"%d,%d\n" % (i, i * i) for i in range(20_000))


class _HalfWriter:
    """A file object that writes half of what it is given, flushes it to disk, then
    raises KeyboardInterrupt (Ctrl-C in the middle of the write)."""

    def __init__(self, f, seen):
        self._f, self._seen = f, seen

    def write(self, data):
        data = bytes(data)
        self._f.write(data[: len(data) // 2])
        self._f.flush()
        self._seen["partial"] = {p.name: p.stat().st_size for p in self._seen["dir"].iterdir()}
        raise KeyboardInterrupt

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()
        return False


def _interrupt_midway(monkeypatch, folder):
    seen = {"dir": folder}
    real = os.fdopen
    monkeypatch.setattr(os, "fdopen", lambda *a, **k: _HalfWriter(real(*a, **k), seen))
    return seen


@pytest.mark.parametrize("existing", [True, False], ids=["old file", "no file"])
def test_interrupt_in_the_middle_of_the_write(tmp_path, monkeypatch, existing):
    target = tmp_path / "out.csv"
    if existing:
        target.write_bytes(OLD)
    seen = _interrupt_midway(monkeypatch, tmp_path)
    with pytest.raises(KeyboardInterrupt):
        _io.atomic_write_bytes(target, NEW)
    monkeypatch.undo()
    # the interrupt really came midway: half the new bytes were on disk beside the target
    partial = {k: v for k, v in seen["partial"].items() if k != target.name}
    assert list(partial.values()) == [len(NEW) // 2], seen["partial"]
    if existing:
        assert target.read_bytes() == OLD
    else:
        assert not target.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ([target.name] if existing else [])
    # and the next, uninterrupted write goes through whole
    _io.atomic_write_bytes(target, NEW)
    assert target.read_bytes() == NEW and [p.name for p in tmp_path.iterdir()] == [target.name]


def test_interrupt_between_write_and_rename(tmp_path, monkeypatch):
    target = tmp_path / "out.csv"
    target.write_bytes(OLD)

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    monkeypatch.setattr(os, "rename", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _io.atomic_write_bytes(target, NEW)
    monkeypatch.undo()
    assert target.read_bytes() == OLD
    assert [p.name for p in tmp_path.iterdir()] == [target.name]


class _Exploding:
    """An array-like whose conversion to numbers is interrupted."""

    shape, dtype = (3,), np.dtype(float)

    def __array__(self, dtype=None, copy=None):
        raise KeyboardInterrupt


def test_interrupt_while_serialising(tmp_path):
    target = tmp_path / "fit.json"
    target.write_bytes(OLD)
    with pytest.raises(KeyboardInterrupt):
        _io.write_json(target, {"params": {"k1": 1.0}, "stderr": _Exploding()})
    assert target.read_bytes() == OLD
    csv = tmp_path / "sim.csv"
    csv.write_bytes(OLD)
    with pytest.raises(KeyboardInterrupt):
        _io.write_csv(csv, ["t", "z"], {"t": np.arange(3.0), "z": _Exploding()})
    assert csv.read_bytes() == OLD
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.json", "sim.csv"]
