"""fitter: fit analytic reflectance models to measured BRDF data.

The public API is re-exported here; the modules are private implementation.

Importing fitter turns on JAX's 64-bit mode (``jax_enable_x64``): BRDF tables span six orders of
magnitude and the normal equations sum a million terms, which float32 cannot do faithfully.
"""
import jax as _jax

_jax.config.update("jax_enable_x64", True)

from ._version import __version__
from .errors import FitterError, InputError
from .io import load, load_optical_constants, save
from .measurement import Measurement

__all__ = ["FitterError", "InputError", "Measurement", "__version__", "load",
           "load_optical_constants", "save"]
