"""Fitting: losses, bounds, solvers and the one entry point :func:`fit`.

The package itself is callable as that entry point, so ``import fitter; fitter.fit(m)`` works
whether ``fitter.fit`` is found as this package (once imported) or as the function."""
import sys
import types
from typing import TYPE_CHECKING

from ..runtime.lazy import attributes

if TYPE_CHECKING:  # what the lazy names are, for type checkers and editors
    from .engine import DEFAULT_LOSS, DEFAULT_MODEL, DEFAULT_SOLVER, fit
    from .losses import LOSSES, METRICS
    from .result import FitResult, ParameterResult
    from .solvers import SOLVERS, SolverOptions

__getattr__ = attributes(__name__, {
    **dict.fromkeys(("DEFAULT_LOSS", "DEFAULT_MODEL", "DEFAULT_SOLVER", "fit"), "engine"),
    "LOSSES": "losses", "METRICS": "losses", "FitResult": "result", "ParameterResult": "result",
    "SOLVERS": "solvers", "SolverOptions": "solvers"})

__all__ = ["DEFAULT_LOSS", "DEFAULT_MODEL", "DEFAULT_SOLVER", "FitResult", "LOSSES", "METRICS",
           "ParameterResult", "SOLVERS", "SolverOptions", "fit"]


class _Callable(types.ModuleType):
    def __call__(self, *args, **kwargs):
        from .engine import fit

        return fit(*args, **kwargs)


sys.modules[__name__].__class__ = _Callable
