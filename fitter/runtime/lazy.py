"""PEP 562 lazy attributes for package ``__init__`` modules: a package re-exports its public names
without importing the modules behind them (and JAX, SciPy or matplotlib with those) until a name
is used, so ``brdf-fit --help``, ``info`` and ``batch --schema`` start in a fraction of a second."""
from __future__ import annotations

import importlib


def attributes(package: str, names: dict[str, str]):
    """``__getattr__`` for ``package``: ``names`` maps each public name to its submodule."""

    def __getattr__(name):
        if name in names:
            return getattr(importlib.import_module(f".{names[name]}", package), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
