"""The library's error type for bad user input (no JAX import: the CLI loads it first)."""

from __future__ import annotations


class QcarInputError(ValueError):
    """A user-supplied value is invalid (bad parameter, road spec, file, option).

    The CLI turns it into one ``error: ...`` line on stderr and exit status 2.
    """
