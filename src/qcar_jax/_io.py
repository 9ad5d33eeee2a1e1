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
    p, label = Path(path), f"{what} {str(path)!r}"
    if not p.is_file():
        raise QcarInputError(f"{label} does not exist")
    if p.suffix.lower() == ".npz":
        cols, row_offset = read_npz_columns(p, label), 0
    else:
        cols, row_offset = read_csv_columns(p, label), 1
    ignore = set(ignore)
    cols = {k: v for k, v in cols.items() if k not in ignore}
    missing = [k for k in required if k not in cols]
    if missing:
        raise QcarInputError(f"{label}: missing required column(s) {', '.join(missing)}")
    if not allow_other:
        ok = set(required) | set(allowed or ())
        other = sorted(set(cols) - ok)
        if other:
            raise QcarInputError(
                f"{label}: unknown column(s) {', '.join(other)} "
                f"(allowed: {', '.join(sorted(ok))}; use --ignore to skip columns)"
            )
    check_columns(cols, label, row_offset=row_offset)
    n = len(next(iter(cols.values()))) if cols else 0
    if n < min_rows:
        raise QcarInputError(f"{label}: {n} rows, need at least {min_rows}")
    return cols


def read_npz_columns(path: Path, label: str) -> dict[str, np.ndarray]:
    """The 1-D arrays of an .npz file, of one length, as float columns.
    ``label`` (e.g. "log 'a.npz'") starts each error message."""
    try:
        with np.load(path, allow_pickle=False) as f:
            cols = {k: np.asarray(f[k]) for k in f.files}
    except Exception as e:  # noqa: BLE001 - any unreadable npz is a user error
        raise QcarInputError(f"{label} is not a readable .npz: {e}") from e
    for k, v in cols.items():
        if v.ndim != 1:
            raise QcarInputError(f"{label}: array {k!r} must be 1-D")
    lens = {len(v) for v in cols.values()}
    if len(lens) > 1:
        raise QcarInputError(f"{label}: arrays have different lengths")
    try:
        return {k: v.astype(float) for k, v in cols.items()}
    except (TypeError, ValueError) as e:
        raise QcarInputError(f"{label}: non-numeric array ({e})") from e


def _parse_rows(rows: list[str], width: int) -> np.ndarray | None:
    """The rows as a (len(rows), width) float array by NumPy's parser (a 20000-row log
    in 15 ms against 120 ms row by row), or None if any row does not parse as ``width``
    numbers that Python's ``float`` would read the same way."""
    if not rows:
        return np.empty((0, width))
    text = "\n".join(rows)
    if "_" in text:  # float() reads "1_0" as 10, NumPy does not
        return None
    try:
        data = np.loadtxt(io.StringIO(text), delimiter=",", dtype=float, ndmin=2, comments=None)
    except ValueError:
        return None
    return data if data.shape == (len(rows), width) else None


def read_csv_columns(path: Path, label: str) -> dict[str, np.ndarray]:
    """The columns of a CSV file with a header row (blank lines and lines starting
    with ``#`` skipped), as float arrays; rows count from 1 after the header.
    ``label`` starts each error message."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise QcarInputError(f"cannot read {label}: {e}") from e
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise QcarInputError(f"{label} is empty")
    header = [h.strip() for h in lines[0].split(",")]
    if len(set(header)) != len(header):
        raise QcarInputError(f"{label}: duplicate column names in header")
    data = _parse_rows(lines[1:], len(header))
    if data is not None:
        return {h: data[:, i] for i, h in enumerate(header)}
    # the row by row parse, for the message that names the bad row and column
    data = np.empty((len(lines) - 1, len(header)))
    for r, ln in enumerate(lines[1:], start=1):
        fields = ln.split(",")
        if len(fields) != len(header):
            raise QcarInputError(
                f"{label}: row {r} has {len(fields)} fields, header has {len(header)}"
            )
        for c, (name, s) in enumerate(zip(header, fields, strict=True)):
            try:
                data[r - 1, c] = float(s)
            except ValueError:
                raise QcarInputError(
                    f"{label}: row {r}, column {name!r}: {s.strip()!r} is not a number"
                ) from None
    return {h: data[:, i] for i, h in enumerate(header)}


def check_columns(cols: Mapping[str, np.ndarray], label: str, *, row_offset: int = 1) -> None:
    """Every value finite (the error names row and column) and ``t``, if present,
    strictly increasing. ``label`` starts each message; rows count from
    ``row_offset`` (1 for a CSV's first row after the header)."""
    for k, v in cols.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise QcarInputError(
                f"{label}: row {bad[0] + row_offset}, column {k!r} is "
                f"{float(v[bad[0]])} (values must be finite)"
            )
    if "t" in cols:
        dt = np.diff(cols["t"])
        bad = np.flatnonzero(dt <= 0)
        if bad.size:
            r = bad[0] + 1 + row_offset
            kind = "duplicate" if dt[bad[0]] == 0 else "decreasing"
            raise QcarInputError(
                f"{label}: times must be strictly increasing; row {r} has a "
                f"{kind} time t = {float(cols['t'][bad[0] + 1])}"
            )


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: a temporary file in the folder of ``path``,
    then a rename, so an interrupted or failed write leaves the old file or none. The file
    gets the usual permissions (0666 less the umask, e.g. 0644), not the temporary file's
    0600. ``path == "-"`` writes to stdout. `QcarInputError` if ``path`` is a folder, its
    folder does not exist or cannot be written."""
    if str(path) == "-":
        sys.stdout.buffer.write(data)
        sys.stdout.flush()
        return
    p = Path(path)
    d = output_folder(p, f"output {str(p)!r}")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=d)
    except OSError as e:
        raise QcarInputError(f"cannot write {str(p)!r}: {e.strerror}") from e
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o666 & ~current_umask())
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


def output_folder(path: str | Path, what: str) -> Path:
    """The folder a file ``path`` will be written in; `QcarInputError` ("``what`` is a
    folder" / "``what``: output folder ... does not exist") if ``path`` is a folder or its
    folder is missing."""
    p = Path(path)
    if p.is_dir():
        raise QcarInputError(f"{what} is a folder; give a file name")
    d = p.parent if str(p.parent) else Path(".")
    if not d.is_dir():
        raise QcarInputError(f"{what}: output folder {str(d)!r} does not exist")
    return d


def probe_writable(folder: Path, what: str) -> None:
    """`QcarInputError` ("``what`` is not writable: reason") unless a file can be made in
    ``folder`` (tried: permission bits do not tell, e.g. for root or on /proc)."""
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as e:
        raise QcarInputError(f"{what} is not writable: {e.strerror}") from None


def current_umask() -> int:
    """The process's file-mode creation mask (read by setting it and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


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
