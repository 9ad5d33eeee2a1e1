"""Lazy re-exports for package faces (PEP 562).

A package's ``__init__`` lists its public names by the private module that defines them;
a name is imported on first access. So ``import qcar_jax.cli`` (``qcar --help``,
``qcar presets``) does not import JAX, while ``qcar_jax.simulate`` and
``from qcar_jax import QuarterCar`` work as usual.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping, Sequence


def lazy_exports(
    package: str, exports: Mapping[str, Sequence[str]]
) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:
    """``(__getattr__, __dir__, __all__)`` for ``package`` from {module: names}.

    ``module`` is relative to ``package`` (e.g. ``"._car"``, ``".model._roads"``).
    Each name is imported from its module on first access and cached in the package.
    """
    where = {name: module for module, names in exports.items() for name in names}

    def __getattr__(name: str) -> object:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module, package), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__, sorted(where)
