"""File input/output: tables (CSV or .npz) in, atomic writes out."""

from __future__ import annotations

import io
import json
import os
import sys
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ._errors import QcarInputError


def read_table(
    path: str | Path,
    *,
    required: Sequence[str] = (),
    allowed: Iterable[str] | None = None,
    ignore: Iterable[str] = (),
    allow_other: bool = False,
    what: str = "file",
    min_rows: int = 2,
) -> dict[str, np.ndarray]:
    """Read a CSV with a header row, or an .npz, into {column: float array}.

    Checks: the file exists and parses, ``required`` columns are present, no
    column outside ``required | allowed | ignore`` unless ``allow_other``,
    every value finite (the error names row and column; CSV rows count from 1
    after the header), at least ``min_rows`` rows, and ``t`` (if present)
    strictly increasing. Columns in ``ignore`` are dropped.
    """
    p = Path(path)
    if not p.is_file():
        raise QcarInputError(f"{what} {str(path)!r} does not exist")
    cols: dict[str, np.ndarray]
    if p.suffix.lower() == ".npz":
        try:
            with np.load(p, allow_pickle=False) as f:
                cols = {k: np.asarray(f[k]) for k in f.files}
        except Exception as e:  # noqa: BLE001 - any unreadable npz is a user error
            raise QcarInputError(f"{what} {str(path)!r} is not a readable .npz: {e}") from e
        for k, v in cols.items():
            if v.ndim != 1:
                raise QcarInputError(f"{what} {str(path)!r}: array {k!r} must be 1-D")
        lens = {len(v) for v in cols.values()}
        if len(lens) > 1:
            raise QcarInputError(f"{what} {str(path)!r}: arrays have different lengths")
        try:
            cols = {k: v.astype(float) for k, v in cols.items()}
        except (TypeError, ValueError) as e:
            raise QcarInputError(f"{what} {str(path)!r}: non-numeric array ({e})") from e
        row_offset = 0
    else:
        try:
            text = p.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise QcarInputError(f"cannot read {what} {str(path)!r}: {e}") from e
        lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        if not lines:
            raise QcarInputError(f"{what} {str(path)!r} is empty")
        header = [h.strip() for h in lines[0].split(",")]
        if len(set(header)) != len(header):
            raise QcarInputError(f"{what} {str(path)!r}: duplicate column names in header")
        data = np.empty((len(lines) - 1, len(header)))
        for r, ln in enumerate(lines[1:], start=1):
            fields = ln.split(",")
            if len(fields) != len(header):
                raise QcarInputError(
                    f"{what} {str(path)!r}: row {r} has {len(fields)} fields, header has "
                    f"{len(header)}"
                )
            for c, (name, s) in enumerate(zip(header, fields, strict=True)):
                try:
                    data[r - 1, c] = float(s)
                except ValueError:
                    raise QcarInputError(
                        f"{what} {str(path)!r}: row {r}, column {name!r}: {s.strip()!r} is not "
                        "a number"
                    ) from None
        cols = {h: data[:, i] for i, h in enumerate(header)}
        row_offset = 1
    ignore = set(ignore)
    cols = {k: v for k, v in cols.items() if k not in ignore}
    missing = [k for k in required if k not in cols]
    if missing:
        raise QcarInputError(
            f"{what} {str(path)!r}: missing required column(s) {', '.join(missing)}"
        )
    if not allow_other:
        ok = set(required) | set(allowed or ())
        other = sorted(set(cols) - ok)
        if other:
            raise QcarInputError(
                f"{what} {str(path)!r}: unknown column(s) {', '.join(other)} "
                f"(allowed: {', '.join(sorted(ok))}; use --ignore to skip columns)"
            )
    check_columns(cols, f"{what} {str(path)!r}", row_offset=row_offset)
    n = len(next(iter(cols.values()))) if cols else 0
    if n < min_rows:
        raise QcarInputError(f"{what} {str(path)!r}: {n} rows, need at least {min_rows}")
    return cols


def check_columns(cols: Mapping[str, np.ndarray], label: str, *, row_offset: int = 1) -> None:
    """Every value finite (the error names row and column) and ``t``, if present,
    strictly increasing. ``label`` starts each message; rows count from
    ``row_offset`` (1 for a CSV's first row after the header)."""
    for k, v in cols.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise QcarInputError(
                f"{label}: row {bad[0] + row_offset}, column {k!r} is "
                f"{v[bad[0]]!r} (values must be finite)"
            )
    if "t" in cols:
        dt = np.diff(cols["t"])
        bad = np.flatnonzero(dt <= 0)
        if bad.size:
            r = bad[0] + 1 + row_offset
            kind = "duplicate" if dt[bad[0]] == 0 else "decreasing"
            raise QcarInputError(
                f"{label}: times must be strictly increasing; row {r} has a "
                f"{kind} time t = {cols['t'][bad[0] + 1]!r}"
            )


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then
    rename). ``path == "-"`` writes to stdout."""
    if str(path) == "-":
        sys.stdout.buffer.write(data)
        sys.stdout.flush()
        return
    p = Path(path)
    d = p.parent if str(p.parent) else Path(".")
    if not d.is_dir():
        raise QcarInputError(f"output folder {str(d)!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def csv_text(header: Sequence[str], columns: Mapping[str, np.ndarray] | np.ndarray) -> str:
    """CSV text from a header and either a 2-D array (rows) or {name: column}."""
    if isinstance(columns, Mapping):
        arr = np.column_stack([np.asarray(columns[h], dtype=float) for h in header])
    else:
        arr = np.asarray(columns, dtype=float)
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, arr, delimiter=",", fmt="%.17g")
    return buf.getvalue()


def write_csv(path, header, columns) -> None:
    """Atomically write a CSV (``-`` for stdout)."""
    atomic_write_text(path, csv_text(header, columns))


def write_json(path, obj) -> None:
    """Atomically write pretty JSON (``-`` for stdout). NaN/inf become null."""
    atomic_write_text(path, json.dumps(_jsonable(obj), indent=2, allow_nan=False) + "\n")


def _jsonable(o):
    if isinstance(o, Mapping):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if hasattr(o, "shape") and hasattr(o, "dtype"):
        a = np.asarray(o)
        if a.dtype == bool:
            return a.tolist()
        return _jsonable(a.astype(float).tolist()) if a.ndim else _jsonable(float(a))
    if isinstance(o, float):
        return o if np.isfinite(o) else None
    if isinstance(o, (np.floating,)):
        return _jsonable(float(o))
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


def save_figure(fig, path) -> None:
    """Save a matplotlib figure atomically (format from the file suffix)."""
    buf = io.BytesIO()
    suffix = Path(path).suffix.lstrip(".") or "png"
    fig.savefig(buf, format=suffix, dpi=120, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
