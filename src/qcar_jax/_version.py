"""The package version, read once from the installed distribution's metadata."""

from __future__ import annotations

from importlib import metadata


def installed_version(distribution: str = "qcar_jax") -> str:
    """Version of the installed ``distribution`` (pyproject.toml's ``version``), or
    ``"0+unknown"`` when it is not installed (a source tree put on sys.path)."""
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "0+unknown"


__version__ = installed_version()
