"""Spectra to colour: CIE XYZ and linear RGB working spaces, by colour-science's data.

A spectral reflectance ``R(lambda)`` becomes a linear RGB reflectance in three steps, all linear:

1. tristimulus integration ``XYZ = sum R S cmf / sum S ybar`` on a 1 nm grid from 360 to 830 nm,
   with the data interpolated linearly onto that grid and held constant beyond its ends (the
   ASTM E308 extrapolation rule), so a perfect reflector has ``Y = 1``;
2. chromatic adaptation (Bradford by default) from the illuminant's white, computed with the same
   observer, to the working space's white;
3. the working space's XYZ -> RGB matrix.  Nothing is gamma-encoded.

Because every step is linear, a reducer is one ``(3, L)`` weight matrix for the data's own
wavelengths, applied to reflectances, BRDF values or Fresnel curves alike.  A flat spectrum ``R``
gives ``(R, R, R)`` in every space.  The settings (space, illuminant, observer, adaptation) travel
with every result and preset.
"""
from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np

from .errors import FitterError, UnknownNameError


@lru_cache(maxsize=1)
def _colour():
    """colour-science, imported on first use (it takes most of a second, and matplotlib with it)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour

    return colour


# working-space names users type -> colour-science colourspace names
SPACES = {"srgb": "sRGB", "linear-srgb": "sRGB", "rec709": "sRGB", "acescg": "ACEScg",
          "display-p3": "Display P3", "p3": "Display P3"}
SPACE_NAMES = {"sRGB": "linear sRGB (Rec.709 primaries, D65)", "ACEScg": "ACEScg (AP1 primaries, ACES white)",
               "Display P3": "linear Display P3 (P3 primaries, D65)"}
OBSERVERS = {"2": "CIE 1931 2 Degree Standard Observer", "10": "CIE 1964 10 Degree Standard Observer"}
COMMON_ILLUMINANTS = ("D65", "D50", "A", "E")  # in colour-science's table: no import to check them
ADAPTATIONS = ("Bradford", "CAT02", "CAT16", "Von Kries", "XYZ Scaling", "none")
GRID_NM = np.arange(360.0, 831.0, 1.0)


def _key(s: str) -> str:
    return s.strip().lower().replace("_", "-").replace(" ", "-")


def space_of(name: str | None) -> str:
    """A user's space name (``srgb``, ``ACEScg``, ``display-p3`` ...) -> colour-science's name."""
    name = name or "sRGB"
    if name in SPACE_NAMES:
        return name
    try:
        return SPACES[_key(name)]
    except KeyError:
        raise UnknownNameError("working space", name, SPACES) from None


@dataclass(frozen=True)
class ColourSettings:
    """How spectra become RGB.  ``observer`` is ``"2"`` or ``"10"`` (degrees)."""

    space: str = "sRGB"
    illuminant: str = "D65"
    observer: str = "2"
    adaptation: str = "Bradford"

    def __post_init__(self):
        object.__setattr__(self, "space", space_of(self.space))
        obs = str(self.observer).replace("deg", "").replace("°", "").strip()
        if obs not in OBSERVERS:
            raise UnknownNameError("observer", str(self.observer), OBSERVERS)
        object.__setattr__(self, "observer", obs)
        if self.illuminant not in COMMON_ILLUMINANTS and self.illuminant not in _colour().SDS_ILLUMINANTS:
            raise UnknownNameError("illuminant", self.illuminant,
                                   [k for k in _colour().SDS_ILLUMINANTS if len(k) <= 6])
        if self.adaptation not in ADAPTATIONS:
            raise UnknownNameError("chromatic adaptation", self.adaptation, ADAPTATIONS)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(space_description=SPACE_NAMES[self.space],
                 observer_name=OBSERVERS[self.observer], encoding="linear (no transfer function)",
                 integration="1 nm, 360-830 nm, linear interpolation, constant extrapolation")
        return d

    def describe(self) -> str:
        return (f"{SPACE_NAMES[self.space]}; illuminant {self.illuminant}, CIE {self.observer} degree "
                f"observer, {self.adaptation} adaptation; linear")


@lru_cache(maxsize=32)
def _grid_weights(settings: ColourSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(W_xyz (3, G), M (3, 3), white_xyz)``: ``XYZ = W_xyz @ R(GRID_NM)``, ``RGB = M @ XYZ``."""
    colour = _colour()
    cmfs = colour.MSDS_CMFS[OBSERVERS[settings.observer]].copy().align(colour.SpectralShape(360, 830, 1))
    ill = colour.SDS_ILLUMINANTS[settings.illuminant].copy().align(colour.SpectralShape(360, 830, 1))
    cmf = np.asarray(cmfs.values, float).T  # (3, G)
    s = np.asarray(ill.values, float)
    w_xyz = cmf * s / np.sum(s * cmf[1])
    white = w_xyz.sum(axis=1)  # XYZ of the perfect reflector under this illuminant, Y = 1
    cs = colour.RGB_COLOURSPACES[settings.space]
    m = np.asarray(cs.matrix_XYZ_to_RGB, float)
    if settings.adaptation != "none":
        dst = colour.xy_to_XYZ(cs.whitepoint)
        cat = colour.adaptation.matrix_chromatic_adaptation_VonKries(white, dst, transform=settings.adaptation)
        m = m @ cat
        # the RGB matrix maps its white to (1, 1, 1) to ~1e-4: make it exact for the perfect reflector
        m = m / (m @ white)[:, None]
    return w_xyz, m, white


def interpolation_matrix(wavelengths_nm) -> np.ndarray:
    """``(G, L)`` matrix taking values at ``wavelengths_nm`` to GRID_NM (linear, constant ends)."""
    wl = np.asarray(wavelengths_nm, float)
    if wl.ndim != 1 or len(wl) < 2 or np.any(np.diff(wl) <= 0):
        raise FitterError("spectral data need at least two increasing wavelengths")
    eye = np.eye(len(wl))
    return np.stack([np.interp(GRID_NM, wl, eye[j]) for j in range(len(wl))], axis=1)


@dataclass(frozen=True)
class Reducer:
    """Linear maps from values at the data's wavelengths to XYZ and to working-space RGB."""

    settings: ColourSettings
    wavelengths_nm: tuple[float, ...]
    xyz_weights: np.ndarray  # (3, L)
    rgb_weights: np.ndarray  # (3, L)
    white_xyz: np.ndarray
    notes: tuple[str, ...]

    def xyz(self, values) -> np.ndarray:
        """``(..., L)`` -> ``(..., 3)`` XYZ (a perfect reflector has Y = 1)."""
        return np.asarray(values, float) @ self.xyz_weights.T

    def rgb(self, values) -> np.ndarray:
        """``(..., L)`` -> ``(..., 3)`` linear RGB in the working space."""
        return np.asarray(values, float) @ self.rgb_weights.T


def reducer(wavelengths_nm, settings: ColourSettings | None = None) -> Reducer:
    settings = settings or ColourSettings()
    wl = np.asarray(wavelengths_nm, float)
    interp = interpolation_matrix(wl)
    w_xyz, m, white = _grid_weights(settings)
    notes = []
    if wl[0] > 360 or wl[-1] < 830:
        notes.append(f"data cover {wl[0]:g}-{wl[-1]:g} nm; held constant to 360-830 nm for integration")
    return Reducer(settings, tuple(float(x) for x in wl), w_xyz @ interp, m @ w_xyz @ interp, white, tuple(notes))


def xyz_to_lab(xyz, settings: ColourSettings) -> np.ndarray:
    """CIE L*a*b* relative to the illuminant's white (XYZ scaled so that white has Y = 1)."""
    colour = _colour()
    _, _, white = _grid_weights(settings)
    return np.asarray(colour.XYZ_to_Lab(np.asarray(xyz, float), colour.XYZ_to_xy(white)))


def delta_e2000(lab1, lab2) -> np.ndarray:
    return np.asarray(_colour().delta_E(lab1, lab2, method="CIE 2000"))


def rgb_to_xyz(rgb, settings: ColourSettings) -> np.ndarray:
    """Inverse of the RGB step: working-space RGB -> XYZ (white has Y = 1)."""
    return np.asarray(rgb, float) @ np.linalg.inv(_grid_weights(settings)[1]).T


def luminance_weights(settings: ColourSettings) -> np.ndarray:
    """RGB -> Y (relative luminance) in the working space, as adapted here."""
    return np.linalg.inv(_grid_weights(settings)[1])[1]


def dominant_wavelengths(settings: ColourSettings) -> np.ndarray:
    """Dominant wavelength (nm) of each primary of the working space, against its white."""
    colour = _colour()
    cs = colour.RGB_COLOURSPACES[settings.space]
    cmfs = colour.MSDS_CMFS[OBSERVERS[settings.observer]]
    out = []
    for xy in cs.primaries:
        wl, _, _ = colour.dominant_wavelength(xy, cs.whitepoint, cmfs)
        out.append(float(np.abs(wl)))
    return np.asarray(out)


def upsampling_basis(wavelengths_nm) -> np.ndarray:
    """``(L, 3)``: linear sRGB -> a spectrum at ``wavelengths_nm``, by Mallett and Yuksel's 2019 basis
    ("Spectral Primary Decomposition for Rendering with sRGB Reflectance"): three non-negative
    spectra whose sum is flat, so the map is linear (a BRDF value scales with its RGB), keeps
    non-negative colours non-negative, and reduces back to the same RGB under D65 (tested)."""
    basis = _colour().recovery.MSDS_BASIS_FUNCTIONS_sRGB_MALLETT2019
    wl = np.asarray(wavelengths_nm, float)
    table = np.asarray(basis.values, float)
    return np.stack([np.interp(wl, np.asarray(basis.wavelengths, float), table[:, j]) for j in range(3)], axis=1)
