"""fitter: fit analytic reflectance models to measured BRDF data.

The public API is re-exported here; the modules are private implementation.

Importing fitter changes no process-wide setting: the entry points that compute with JAX (fits,
posteriors, model evaluation, presets, reports) run with 64-bit JAX for the duration of the call
(:mod:`fitter._x64`), since BRDF tables span six orders of magnitude and the normal equations sum a
million terms, which float32 cannot do faithfully.
"""
from ._lazy import attributes
from ._version import __version__
from .errors import FitterError, InputError

# the readers (and NumPy) load on first use, so `brdf-fit --help` is quick
__getattr__ = attributes(__name__, {"load": "io", "load_optical_constants": "io", "save": "io",
                                    "Measurement": "measurement"})

__all__ = ["FitterError", "InputError", "Measurement", "__version__", "load",
           "load_optical_constants", "save"]
