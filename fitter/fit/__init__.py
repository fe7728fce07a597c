"""Fitting: losses, bounds, solvers and the one entry point :func:`fit`."""
from .._lazy import attributes

__getattr__ = attributes(__name__, {
    **dict.fromkeys(("DEFAULT_LOSS", "DEFAULT_MODEL", "DEFAULT_SOLVER", "fit", "fit_batch"), "engine"),
    "LOSSES": "losses", "METRICS": "losses", "FitResult": "result", "ParameterResult": "result",
    "SOLVERS": "solvers", "SolverOptions": "solvers"})

__all__ = ["DEFAULT_LOSS", "DEFAULT_MODEL", "DEFAULT_SOLVER", "FitResult", "LOSSES", "METRICS",
           "ParameterResult", "SOLVERS", "SolverOptions", "fit", "fit_batch"]
