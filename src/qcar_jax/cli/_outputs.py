"""Output paths checked before any computation (one-line errors, exit 2)."""

from __future__ import annotations

from pathlib import Path

from .._errors import QcarInputError
from .._io import output_folder, probe_writable


def check_output_path(path: str | None, option: str = "--out") -> None:
    """Fail early (before any computation) unless ``path`` can be written as a file: its
    folder exists and is writable, and ``path`` is not itself a folder. ``option`` (e.g.
    ``--plot``) names the option in the message. ``None`` and ``-`` (stdout) pass."""
    if path in (None, "-"):
        return
    d = output_folder(path, f"{option} {path!r}")
    probe_writable(d, f"{option} {path!r}: output folder {str(d)!r}")


def check_output_dir(path: str, option: str = "--out-dir") -> None:
    """Fail early unless ``path`` is an existing, writable folder."""
    d = Path(path)
    if not d.is_dir():
        raise QcarInputError(f"{option} {path!r} does not exist or is not a folder")
    probe_writable(d, f"{option} {path!r}")
