"""Fitting: losses, bounds, solvers and the one entry point :func:`fit`."""
from .engine import DEFAULT_LOSS, DEFAULT_MODEL, DEFAULT_SOLVER, fit, fit_batch
from .losses import LOSSES, METRICS
from .result import FitResult, ParameterResult
from .solvers import SOLVERS, SolverOptions

__all__ = ["DEFAULT_LOSS", "DEFAULT_MODEL", "DEFAULT_SOLVER", "FitResult", "LOSSES", "METRICS",
           "ParameterResult", "SOLVERS", "SolverOptions", "fit", "fit_batch"]
