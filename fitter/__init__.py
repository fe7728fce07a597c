"""fitter: fit analytic reflectance models to measured BRDF data.

The public API is re-exported here; the modules are private implementation.

Importing fitter changes no process-wide setting: the entry points that compute with JAX (fits,
posteriors, model evaluation, presets, reports) run with 64-bit JAX for the duration of the call
(:mod:`fitter.runtime.x64`), since BRDF tables span six orders of magnitude and the normal equations sum a
million terms, which float32 cannot do faithfully.
"""
import sys
from typing import TYPE_CHECKING

from ._version import __version__
from .errors import FitterError, InputError
from .runtime.lazy import attributes

if TYPE_CHECKING:  # what the lazy names are, for type checkers and editors
    from .fit import FitResult, fit
    from .io import load, load_optical_constants, save
    from .measurement import Measurement
    from .models import parse_model
    from .presets import export
    from .report import build_report, plot
    from .uncertainty import sample_posterior

# the entry points load on first use (and JAX, NumPy, matplotlib with them), so `brdf-fit --help`
# is quick; ``fitter.fit(m)`` works whether ``fitter.fit`` is this function or the subpackage
__getattr__ = attributes(__name__, {"load": "io", "load_optical_constants": "io", "save": "io",
                                    "Measurement": "measurement", "fit": "fit", "FitResult": "fit",
                                    "parse_model": "models", "export": "presets", "build_report": "report", "plot": "report",
                                    "sample_posterior": "uncertainty"})

__all__ = ["FitResult", "FitterError", "InputError", "Measurement", "__version__", "build_report", "export", "fit",
           "load", "load_optical_constants", "parse_model", "plot", "sample_posterior", "save"]


def _result_html(result) -> str:
    from .report.html import result_view

    return result_view(result)


def show_results_as_html(ipython_module=None) -> bool:
    """In IPython or Jupyter, display a ``FitResult`` as the report's parameter table, verdict and
    goodness of fit (the rendering lives in :mod:`fitter.report`, above the fit).  Called on import;
    registers by type name, so nothing is imported until a result is shown.  True if registered."""
    ipython = ipython_module or sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None else None
    if shell is None:
        return False
    shell.display_formatter.formatters["text/html"].for_type_by_name("fitter.fit.result", "FitResult", _result_html)
    return True


show_results_as_html()
