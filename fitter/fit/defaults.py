"""What a fit does when nobody says otherwise: the default model, loss, solver and noise model,
and the noise forms there are.  :mod:`fitter.settings` (the CLI's and the batch YAML's one settings
model) and the fit itself both read them here, below both, so the fit never imports the settings."""

DEFAULT_MODEL = "lambert+ggx*fresnel"
DEFAULT_LOSS = "l2"
DEFAULT_SOLVER = "lm"
DEFAULT_NOISE = "auto"
NOISE = ("auto", "proportional", "additive", "sigma", "none")
