"""Reflectance models: lobes, Fresnel terms and distributions, composed by a spec string."""
from .albedo import Plausibility, directional_albedo, plausibility
from .fresnel import (
                      FRESNEL,
                      fresnel_complex,
                      fresnel_dielectric,
                      gulbrandsen_to_nk,
                      nk_to_gulbrandsen,
                      r0_from_eta,
                      schlick,
)
from .lobes import BLINN_SCALE, Features, features
from .microfacet import BECKMANN, DISTRIBUTIONS, GGX
from .model import LOBE_REGISTRY, Model, parse_model
from .params import ParamSpec

__all__ = ["BECKMANN", "BLINN_SCALE", "DISTRIBUTIONS", "FRESNEL", "Features", "GGX", "LOBE_REGISTRY",
           "Model", "ParamSpec", "Plausibility", "directional_albedo", "features", "fresnel_complex",
           "fresnel_dielectric", "gulbrandsen_to_nk", "nk_to_gulbrandsen", "parse_model",
           "plausibility", "r0_from_eta", "schlick"]
