"""Parameter uncertainty: the Laplace estimate is in every fit result; emcee posteriors here."""
from .posterior import Posterior, attach, check_data, sample_posterior, stratified_subsample

__all__ = ["Posterior", "attach", "check_data", "sample_posterior", "stratified_subsample"]
