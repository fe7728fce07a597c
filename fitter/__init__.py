"""fitter: fit analytic reflectance models to measured BRDF data.

The public API is re-exported here; the modules are private implementation.
"""
from ._version import __version__
from .errors import FitterError, InputError
from .io import load, load_optical_constants, save
from .measurement import Measurement

__all__ = ["FitterError", "InputError", "Measurement", "__version__", "load",
           "load_optical_constants", "save"]
