"""Optical constants n(lambda), k(lambda) -> per-channel RGB eta, k, done openly.

Two methods, both recorded by name in every result:

``reflectance`` (default)
    The spectral Fresnel reflectance ``R(theta, lambda)`` is computed with the exact formula the
    models use (:func:`fitter.models.fresnel.fresnel_complex`), reduced to the working space
    (``R_c(theta)``, :mod:`fitter.colour`), and each channel's ``eta_c, k_c`` are fitted to its
    curve over 0-89 degrees.  Normal incidence is held exact: on the curve of indices with
    ``F0 = R_c(0)``, ``k = sqrt((r (n+1)^2 - (n-1)^2)/(1-r))``, the one free number ``n`` is chosen
    by least relative squared error over all angles.  A renderer using the result shows the colour
    the spectral material has.
``spectral-nk``
    The n and k spectra themselves are reduced to RGB with the chosen settings.  Fresnel is not
    linear in n and k, so the colour this gives differs from the material's; its error against the
    reduced reflectance is reported.  The RGB weights have negative lobes, so a reduced ``eta``
    can come out negative (copper's red): no index is, so it is clamped to 0.001 and a note says so.
``renderer-table``
    ``spectral-nk`` with the settings renderers use for their built-in conductor tables: CIE 1931
    2 degree observer, the equal-energy illuminant E, no chromatic adaptation, linear sRGB (how
    Mitsuba 3 and Tungsten turn ``Au.eta.spd`` into RGB).  It reproduces those tables.

The reflectance method is the default because it is the one whose output matches what the
material looks like in the chosen space; ``spectral-nk`` is kept for comparison with renderer
tables.  A material with ``k < 1e-3`` everywhere in 360-830 nm is a dielectric: ``k = 0`` and
``eta = (1 + sqrt F0)/(1 - sqrt F0)`` (the seed's inversion).

Out of gamut: a reduced reflectance above 1 (gold in linear sRGB: red F0 = 1.04) or below 0 is not
reachable by any Fresnel term.  It is detected and handled by ``gamut``: ``clip`` (default) changes
only the channels that are out of gamut at some angle, clipping them to at most 90% of the way
from the grey of equal luminance to 1 (in-gamut channels are left exactly as they are); ``map``
desaturates every angle's colour toward its luminance by the one factor that brings all channels
inside, moving every channel; ``error`` refuses.  The Delta E 2000 at normal incidence of *each*
remedy is reported, whichever is applied, and the result is flagged.  Fitting in a wide-gamut space
(``--space ACEScg``, where gold's red is 0.90) needs no mapping.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

from ._version import __version__
from .colour import ColourSettings, delta_e2000, luminance_weights, reducer, rgb_to_xyz, xyz_to_lab
from .errors import FitterError, UnknownNameError
from .io.optical import OpticalConstants
from .models.fresnel import fresnel_complex, nk_to_gulbrandsen
from .runtime.x64 import x64

SCHEMA = "fitter.ior/1"
METHODS = ("reflectance", "spectral-nk", "renderer-table")
GAMUT = ("clip", "map", "error")
ETA_MIN = 1e-3  # no real index is below this; a reduced eta below it is clamped (and said so)
RENDERER_TABLE = ColourSettings("sRGB", "E", "2", "none")
THETA_DEG = np.arange(0.0, 90.0, 1.0)
HEADROOM = 0.9
DIELECTRIC_K = 1e-3
CHANNELS = ("R", "G", "B")


@x64
def fresnel_np(cos_theta, eta, k) -> np.ndarray:
    return np.asarray(fresnel_complex(np.asarray(cos_theta, float), np.asarray(eta, float),
                                      np.asarray(k, float)))


def spectral_reflectance(oc: OpticalConstants, wavelengths_nm, theta_deg=THETA_DEG) -> np.ndarray:
    """``(T, L)`` exact Fresnel reflectance of ``oc`` at each angle and wavelength."""
    n, k = oc.nk(np.asarray(wavelengths_nm, float) / 1000.0)
    c = np.cos(np.radians(theta_deg))[:, None]
    return fresnel_np(c, n[None, :], k[None, :])


def visible_grid(oc: OpticalConstants) -> tuple[np.ndarray, list[str]]:
    """The 1 nm wavelengths of 360-830 nm the data cover (the reducer holds the ends constant)."""
    lo, hi = oc.range_um
    wl = np.arange(360.0, 831.0, 1.0)
    inside = wl[(wl >= lo * 1000 - 1e-9) & (wl <= hi * 1000 + 1e-9)]
    if len(inside) < 2:
        raise FitterError(f"{oc.source}: the data ({lo:g}-{hi:g} um) do not cover the visible range")
    notes = [] if len(inside) == len(wl) else [
        f"optical constants cover {inside[0]:g}-{inside[-1]:g} nm only; held constant beyond"]
    return inside, notes


def _k_on_curve(n, r):
    return np.sqrt(np.maximum((r * (n + 1.0) ** 2 - (n - 1.0) ** 2) / (1.0 - r), 0.0))


def fit_channel(target, cos_theta, dielectric: bool) -> tuple[float, float]:
    """``(eta, k)`` whose Fresnel curve has ``F0 = target[0]`` and least relative error elsewhere."""
    r = float(target[0])
    if not 0.0 < r < 1.0:
        raise FitterError(f"normal-incidence reflectance {r:.4f} is outside (0, 1)")
    sr = np.sqrt(r)
    n_lo, n_hi = (1.0 - sr) / (1.0 + sr), (1.0 + sr) / (1.0 - sr)
    if dielectric:
        return n_hi, 0.0

    def errs(t):  # t in (0, 1) -> n log-uniformly between the ends of the F0 curve
        n = n_lo * (n_hi / n_lo) ** np.asarray(t, float)[..., None]
        f = fresnel_np(cos_theta, n, _k_on_curve(n, r))
        return np.mean(((f - target) / target) ** 2, axis=-1)

    ts = np.linspace(1e-6, 1.0 - 1e-6, 801)
    e = errs(ts)
    i = int(np.argmin(e))
    lo, hi = ts[max(i - 1, 0)], ts[min(i + 1, len(ts) - 1)]
    best = minimize_scalar(lambda t: float(errs(t)), bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-12})
    t = best.x if best.fun <= e[i] else ts[i]
    n = n_lo * (n_hi / n_lo) ** t
    return float(n), float(_k_on_curve(n, r))


def gamut_map(curves, settings: ColourSettings, how: str):
    """``(mapped (T, 3), note)``: curves no Fresnel term can reach (a channel >= 1 or <= 0 at an
    angle below 90 degrees) are brought inside; in-gamut curves come back unchanged, note None.

    ``map`` desaturates toward each angle's luminance ``Y`` by the largest single factor ``s`` that
    keeps every channel in ``[1e-6, Y + HEADROOM (1 - Y)]``: the brightest channel may go at most
    that fraction of the way from the grey of the same luminance to 1.
    """
    if not ((curves >= 1.0) | (curves <= 0.0)).any():
        return curves, None
    if how == "error":
        raise FitterError(f"the reflectance reduced to {settings.space} is out of gamut (channel range "
                          f"{curves.min():.4f}..{curves.max():.4f}); use --gamut map, --gamut clip or a "
                          "wider space (--space ACEScg)")
    y = curves @ luminance_weights(settings)
    if (y >= 1.0).any() or (y <= 0).any():
        raise FitterError("the reflectance's luminance itself is outside (0, 1); no gamut mapping helps")
    cap = (y + HEADROOM * (1.0 - y))[:, None]
    if how == "clip":
        out = ((curves >= 1.0) | (curves <= 0.0)).any(axis=0)  # channels out of gamut at some angle
        clipped = np.where(out[None, :], np.clip(curves, 1e-6, cap), curves)
        names = ", ".join(c for c, o in zip(CHANNELS, out, strict=False) if o)
        return clipped, (f"channel(s) {names} clipped to [1e-6, Y + {HEADROOM:g} (1 - Y)] per angle; the "
                         "others are unchanged")
    d = curves - y[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(d > 0, (cap - y[:, None]) / d, np.inf)
        down = np.where(d < 0, (1e-6 - y[:, None]) / d, np.inf)
    s = float(min(1.0, up.min(), down.min()))
    return y[:, None] + s * d, f"desaturated toward luminance by factor {s:.4f} at every angle"


@dataclass(frozen=True)
class IorResult:
    source: str
    settings: ColourSettings
    method: str
    eta: np.ndarray
    k: np.ndarray
    dielectric: bool
    theta_deg: np.ndarray
    target: np.ndarray  # (T, 3) the curves fitted (after gamut mapping)
    reduced: np.ndarray  # (T, 3) the spectrally reduced curves before mapping
    in_gamut: bool
    remedy: str | None
    gamut_delta_e: float | None
    notes: tuple[str, ...]
    alternative: dict = field(default_factory=dict)
    remedies_delta_e: dict = field(default_factory=dict)  # Delta E 2000 at normal incidence of each remedy

    @property
    def fitted(self) -> np.ndarray:
        return fresnel_np(np.cos(np.radians(self.theta_deg))[:, None], self.eta[None], self.k[None])

    def errors(self, against=None) -> dict:
        ref = self.target if against is None else against
        f = self.fitted
        rel = (f - ref) / ref
        return {"f0_relative_error": [float(x) for x in rel[0]],
                "rms_relative_error": [float(x) for x in np.sqrt(np.mean(rel ** 2, axis=0))],
                "max_abs_error": [float(x) for x in np.abs(f - ref).max(axis=0)]}

    def to_json(self) -> dict:
        r, g = nk_to_gulbrandsen(self.eta, self.k)
        return {"schema": SCHEMA, "source": self.source, "method": self.method,
                "channels": list(CHANNELS), "colour": self.settings.to_dict(),
                "eta": [float(x) for x in self.eta], "k": [float(x) for x in self.k],
                "f0": [float(x) for x in self.fitted[0]],
                "gulbrandsen": {"reflectivity": [float(x) for x in np.asarray(r)],
                                "edge_tint": [float(x) for x in np.asarray(g)]},
                "dielectric": self.dielectric, "in_gamut": self.in_gamut, "gamut_remedy": self.remedy,
                "gamut_delta_e2000_normal": self.gamut_delta_e,
                "gamut_remedies_delta_e2000_normal": self.remedies_delta_e,
                "reduced_f0": [float(x) for x in self.reduced[0]],
                "errors": self.errors(), "notes": list(self.notes), "alternative": self.alternative,
                "formula": "F(theta; eta + i k) exact unpolarised (seed fresnel_kr), per channel",
                "theta_deg": [float(self.theta_deg[0]), float(self.theta_deg[-1]), len(self.theta_deg)],
                "tool": f"brdf-fitter {__version__}"}

    def report(self) -> str:
        e = self.errors()
        lines = [f"{self.source}", f"  method {self.method}; {self.settings.describe()}",
                 "  channel      eta          k         F0    F0 err    RMS err"]
        for c in range(3):
            lines.append(f"  {CHANNELS[c]:<7} {self.eta[c]:>9.5f} {self.k[c]:>10.5f} {self.fitted[0, c]:>10.5f}"
                         f" {100 * e['f0_relative_error'][c]:>8.3f}% {100 * e['rms_relative_error'][c]:>8.3f}%")
        if not self.in_gamut:
            each = ", ".join(f"{k} {v:.2f}" for k, v in self.remedies_delta_e.items())
            lines.append(f"  OUT OF GAMUT in {self.settings.space}: reduced F0 = "
                         f"{', '.join(f'{x:.4f}' for x in self.reduced[0])}; remedy: {self.remedy}; "
                         f"Delta E 2000 at normal incidence = {self.gamut_delta_e:.2f} (each remedy: {each})")
        if self.alternative:
            a = self.alternative
            lines.append(f"  {a['method']}: eta {', '.join(f'{x:.4f}' for x in a['eta'])}; k "
                         f"{', '.join(f'{x:.4f}' for x in a['k'])}; its reflectance RMS error vs the reduced "
                         f"spectrum {', '.join(f'{100 * x:.2f}%' for x in a['errors']['rms_relative_error'])}")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def physical_nk(eta, k, notes: list) -> tuple[np.ndarray, np.ndarray]:
    """Reduced n, k clamped to what a material can have (eta >= 0.001, k >= 0), with a note for
    every clamp: the RGB weights' negative lobes can take a reduced n below zero."""
    eta, k = np.array(eta, float), np.array(k, float)
    for c in range(len(eta)):
        if eta[c] < ETA_MIN:
            notes.append(f"reduced eta[{CHANNELS[c]}] = {eta[c]:.4g} is not a physical index (the RGB weights "
                         f"have negative lobes); clamped to {ETA_MIN:g}")
            eta[c] = ETA_MIN
        if k[c] < 0:
            notes.append(f"reduced k[{CHANNELS[c]}] = {k[c]:.4g} < 0; clamped to 0")
            k[c] = 0.0
    return eta, k


def reduce_optical_constants(oc: OpticalConstants, settings: ColourSettings | None = None,
                             method: str = "reflectance", gamut: str = "clip",
                             theta_deg=THETA_DEG) -> IorResult:
    settings = settings or ColourSettings()
    if method not in METHODS:
        raise UnknownNameError("ior method", method, METHODS)
    if gamut not in GAMUT:
        raise UnknownNameError("gamut remedy", gamut, GAMUT)
    theta = np.asarray(theta_deg, float)
    wl, notes = visible_grid(oc)
    if method == "renderer-table":
        if settings != RENDERER_TABLE and settings != ColourSettings():
            notes.append(f"renderer-table uses {RENDERER_TABLE.describe()}; the colour settings given were "
                         "ignored")
        settings = RENDERER_TABLE
    red = reducer(wl, settings)
    n, k = oc.nk(wl / 1000.0)
    dielectric = bool(np.max(k) < DIELECTRIC_K)
    if dielectric:
        notes.append(f"dielectric: k < {DIELECTRIC_K:g} over {wl[0]:g}-{wl[-1]:g} nm (max {np.max(k):.2e}); k = 0")
    reduced = red.rgb(spectral_reflectance(oc, wl, theta))  # (T, 3)
    cos = np.cos(np.radians(theta))
    nk_notes: list = []
    nk_eta, nk_k = physical_nk(red.rgb(n), (np.zeros(3) if dielectric else red.rgb(k)), nk_notes)
    nk_method = "renderer-table" if method == "renderer-table" else "spectral-nk"

    def nk_result(eta, kk, target, **kw):
        return IorResult(oc.source, settings, nk_method, np.asarray(eta), np.asarray(kk), dielectric,
                         theta, target, reduced, **kw)

    target, remedy = gamut_map(reduced, settings, gamut)
    in_gamut = remedy is None
    de = None
    each = {}
    if not in_gamut:
        def cost(mapped):
            lab = [xyz_to_lab(rgb_to_xyz(c, settings), settings) for c in (reduced[0], mapped[0])]
            return float(delta_e2000(*lab))

        de = cost(target)
        for how in ("clip", "map"):
            each[how] = de if how == gamut else cost(gamut_map(reduced, settings, how)[0])
    if method in ("spectral-nk", "renderer-table"):
        out = nk_result(nk_eta, nk_k, target, in_gamut=in_gamut, remedy=remedy, gamut_delta_e=de,
                        notes=tuple(notes + nk_notes), remedies_delta_e=each)
        return out
    eta = np.empty(3)
    kk = np.empty(3)
    for c in range(3):
        eta[c], kk[c] = fit_channel(target[:, c], cos, dielectric)
    alt = nk_result(nk_eta, nk_k, target, in_gamut=in_gamut, remedy=remedy, gamut_delta_e=de, notes=())
    alternative = {"method": "spectral-nk", "eta": [float(x) for x in nk_eta], "k": [float(x) for x in nk_k],
                   "errors": alt.errors(), "notes": nk_notes}
    return IorResult(oc.source, settings, "reflectance", eta, kk, dielectric, theta, target, reduced,
                     in_gamut, remedy, de, tuple(notes), alternative, each)
