"""Renders as the check a user would make: the exported Mitsuba BSDFs against the fit, in Mitsuba.

A unit sphere seen by a perspective camera on +z (28 degree field of view, 40 x 40 pixels, 8 samples
per pixel, ``direct`` integrator with emitter samples only: a BSDF-sampled ray can never reach a
delta light), lit by an environment of three directional lights (``LIGHTS``:
key, fill and a rim light from behind), is rendered with ``scalar_rgb``:

- with the fitted model itself, as a Python BSDF that evaluates the fit's own formula (the
  generated shader code, :func:`fitter.presets.shading.python_rho`) and samples the cosine
  hemisphere;
- with each exported Mitsuba file (``NAME.mitsuba.xml``, ``NAME.principled.xml``), same seed.

The difference stated is the relative RMS of the pixel values over the sphere.  The lights have no
extent and are sampled exactly, and the same seed puts every sample at the same place in its
pixel, so the difference is the BSDFs' alone: an exact preset differs by float32 rounding (1e-7).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

SIZE, SPP = 40, 8
# a small environment of directional lights (name, direction of travel, irradiance): key, fill and
# rim, rendered one at a time and summed; a light with no extent is sampled exactly, so two renders
# differ by pixel jitter only
LIGHTS = (("key", [-1, -1, -1], 3.0), ("fill", [1, -0.3, -1], 0.8), ("rim", [0.2, 1, 0.6], 1.5))
_PLUGIN = "fitter_fitted_model"


@dataclass(frozen=True)
class RenderCheck:
    preset: str  # file name
    difference: float  # relative RMS over the sphere's pixels

    def line(self) -> str:
        return (f"render {self.preset}: relative RMS difference from the fitted model {self.difference:.3g} "
                f"({SIZE}x{SIZE} px, {SPP} spp, three directional lights, same seed; Mitsuba 3 scalar_rgb)")


def _mitsuba():
    try:
        import mitsuba as mi
    except ImportError:
        return None
    mi.set_variant("scalar_rgb")
    return mi


class _Values:
    """The fitted model's values where a render asks for them, evaluated together.

    ``scalar_rgb`` calls a Python BSDF once per shading point, and a NumPy call per point costs
    more than the render itself.  With delta lights only, a render asks for
    the same ``(wi, wo)`` pairs whatever the BSDF (same scene, same seed), so the pairs are known
    before the reference is rendered (:func:`_pairs`: recorded once by a render whose values are
    zero, then kept for the process and in the cache folder); after one vectorised evaluation of
    all of them, the render reads each from a table.  A pair not in the table (a render that asked
    for another) is evaluated on its own, so the image never depends on the trick."""

    def __init__(self, rho):
        self.rho = rho
        self.recording = True
        self.keys: list[tuple] = []
        self.table: dict[tuple, np.ndarray] = {}
        self.misses = 0  # pairs asked for that the table did not hold

    def __call__(self, key: tuple) -> np.ndarray:
        if self.recording:
            self.keys.append(key)
            return np.zeros(3)
        v = self.table.get(key)
        if v is None:
            self.misses += 1
            v = np.broadcast_to(np.ravel(self.rho(np.array([key[3:]]), np.array([key[:3]]))), (3,))
        return v

    def evaluate(self, pairs: np.ndarray) -> None:
        """Tabulate the values at ``pairs`` (rows: wi (view), wo (light) in Mitsuba's terms)."""
        self.recording = False
        if not len(pairs):
            return
        v = np.broadcast_to(np.asarray(self.rho(pairs[:, 3:], pairs[:, :3]), float), (len(pairs), 3))
        self.table = {tuple(row): val for row, val in zip(pairs.tolist(), v, strict=True)}


_PAIRS: dict[str, np.ndarray] = {}


def _scene_key(mi) -> str:
    """What the recorded pairs depend on: Mitsuba's version and the scene (its code and constants)."""
    import hashlib

    from ..runtime.programs import bytecode

    code = [bytecode(f.__code__) for f in (_scene, _render)]
    return hashlib.sha256(repr((mi.__version__, SIZE, SPP, LIGHTS, code)).encode()).hexdigest()[:20]


def _pairs(mi, values: _Values) -> np.ndarray:
    """The unique ``(wi, wo)`` pairs the renders ask for: from this process, from the cache folder
    (``renders/pairs-KEY.npy``, read without pickles), or recorded by one render with ``values``
    (whose BSDF then returns zeros) and kept in both."""
    key = _scene_key(mi)
    if key in _PAIRS:
        return _PAIRS[key]
    from ..runtime.cache import location, prepare

    folder = location()
    if folder is not None and prepare(folder) is not None:
        folder = None  # not the user's own and private: pairs others may write are not the scene's
    path = folder / "renders" / f"pairs-{key}.npy" if folder is not None else None
    pairs = None
    if path is not None and path.is_file():
        try:
            pairs = np.load(path, allow_pickle=False)
            if pairs.ndim != 2 or pairs.shape[1] != 6 or pairs.dtype != np.float64:
                pairs = None
        except (OSError, ValueError):  # a damaged entry: record again
            pairs = None
    if pairs is None:
        _render(mi, {"type": _PLUGIN}, seed=0)
        pairs = np.unique(np.asarray(values.keys, float).reshape(-1, 6), axis=0)
        values.keys = []
        if path is not None:
            import io

            from ..runtime.atomic import write_bytes

            buf = io.BytesIO()
            np.save(buf, pairs, allow_pickle=False)
            try:
                write_bytes(path, buf.getvalue())
            except OSError:  # a read-only cache folder: keep them for this process only
                pass
    _PAIRS[key] = pairs
    return pairs


def _register(mi, values: _Values):
    """Register the fitted model as a Mitsuba BSDF, its values from ``values`` (z-up)."""

    class FittedModel(mi.BSDF):
        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self.m_flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide
            self.m_components = [self.m_flags]

        def eval(self, ctx, si, wo, active=True):
            if si.wi.z <= 0 or wo.z <= 0:
                return mi.Color3f(0.0)
            v = values((si.wi.x, si.wi.y, si.wi.z, wo.x, wo.y, wo.z)) * wo.z
            return mi.Color3f(float(v[0]), float(v[1]), float(v[2]))

        def pdf(self, ctx, si, wo, active=True):
            return mi.warp.square_to_cosine_hemisphere_pdf(wo) if si.wi.z > 0 else 0.0

        def eval_pdf(self, ctx, si, wo, active=True):
            return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

        def sample(self, ctx, si, sample1, sample2, active=True):
            bs = mi.BSDFSample3f()
            bs.wo = mi.warp.square_to_cosine_hemisphere(sample2)
            bs.pdf = mi.warp.square_to_cosine_hemisphere_pdf(bs.wo)
            bs.eta = 1.0
            bs.sampled_type = int(mi.BSDFFlags.DiffuseReflection)
            bs.sampled_component = 0
            if bs.pdf <= 0:
                return bs, mi.Color3f(0.0)
            return bs, self.eval(ctx, si, bs.wo) / bs.pdf

        def to_string(self):
            return "FittedModel[fitter]"

    mi.register_bsdf(_PLUGIN, lambda props: FittedModel(props))


def _scene(mi, bsdf, light):
    name, direction, irradiance = light
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "direct", "bsdf_samples": 0},  # delta lights: no BSDF rays
        "sensor": {"type": "perspective", "fov": 28,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 4.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": SIZE, "height": SIZE, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": SPP}},
        "sphere": {"type": "sphere", "bsdf": bsdf},
        name: {"type": "directional", "direction": direction, "irradiance": {"type": "rgb", "value": irradiance}}})


def _render(mi, bsdf, seed: int) -> np.ndarray:
    """The sum of one render per light (with several emitters Mitsuba picks one at random per
    sample, which made the image noisy; one at a time, each is sampled exactly)."""
    return np.sum([np.asarray(mi.render(_scene(mi, bsdf, light), seed=seed), float) for light in LIGHTS], axis=0)


def _mask() -> np.ndarray:
    """The sphere's pixels (its silhouette shrunk by one pixel, so edge pixels do not count)."""
    t = np.tan(np.radians(14.0))
    x = (np.arange(SIZE) + 0.5) / SIZE * 2 - 1
    X, Y = np.meshgrid(x * t, x * t)
    # a ray through (X, Y, -1) from z = 4.5 hits the unit sphere where its distance to the origin < 1
    d = np.abs(4.5) * np.sqrt(X * X + Y * Y) / np.sqrt(1 + X * X + Y * Y)
    return d < 1.0 - 2.0 / SIZE


def relative_rms(a: np.ndarray, b: np.ndarray) -> float:
    m = _mask()
    return float(np.sqrt(((a[m] - b[m]) ** 2).sum() / max((b[m] ** 2).sum(), 1e-300)))


def _bsdf_from_xml(mi, path: Path):
    return mi.load_string(Path(path).read_text())


def compare(result, preset_paths, out_png) -> tuple[Path | None, list[RenderCheck]]:
    """Render the fit and each Mitsuba preset among ``preset_paths``; ``(png, checks)``, or
    ``(None, [])`` when there is no Mitsuba preset or no Mitsuba."""
    xmls = [Path(p) for p in preset_paths if str(p).endswith((".mitsuba.xml", ".principled.xml"))]
    mi = _mitsuba() if xmls else None
    if mi is None:
        return None, []
    from ..presets.shading import python_rho

    bsdfs = []
    for path in xmls:
        try:
            bsdfs.append((path, _bsdf_from_xml(mi, path)))
        except (OSError, RuntimeError):  # not a Mitsuba file after all (a user's own, a stale one)
            continue
    if not bsdfs:
        return None, []
    rho, _ = python_rho(result.fitted())
    values = _Values(rho)
    _register(mi, values)
    values.evaluate(_pairs(mi, values))
    reference = _render(mi, {"type": _PLUGIN}, seed=0)
    images, checks = [reference], []
    for path, bsdf in bsdfs:
        a = _render(mi, bsdf, seed=0)
        images.append(a)
        checks.append(RenderCheck(path.name, relative_rms(a, reference)))
    from .figures import srgb_encode, write_png

    # one exposure for all (the fit's 99th-percentile pixel -> 0.8), sRGB-encoded, 3x enlarged
    exposure = 0.8 / max(float(np.percentile(reference[_mask()], 99)), 1e-12)
    gap = np.ones((SIZE, 4, 3))
    strip = np.concatenate([x for img in images for x in (srgb_encode(img * exposure), gap)][:-1], axis=1)
    return write_png(Path(out_png), np.kron(strip, np.ones((3, 3, 1)))), checks
