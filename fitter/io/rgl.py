"""The RGL-EPFL material database's ``.bsdf`` files (Dupuy and Jakob 2018, "An Adaptive
Parameterization for Efficient Material Acquisition and Rendering"), read and written; the files
Mitsuba 3's ``measured`` plugin renders.

A file is a tensor file (:mod:`fitter.io.tensorfile`) with these fields (float32 unless said):

``theta_i``, ``phi_i``
    the incident directions' elevations and azimuths (radians) at which the material was
    measured; at most 2 azimuths means isotropic, otherwise their span is a symmetry reduction
    (2 pi / span: 1, 2 or 4, as Mitsuba 3 reads it).
``ndf`` ``(n_phi, n_theta)``, ``sigma`` ``(n_phi, n_theta)``
    the microfacet distribution D(m) and the projected area sigma(w) = integral D(m) <w.m> dm,
    bilinear over ``u = (sqrt(2 theta / pi), (phi + pi) / 2 pi)``.
``vndf`` ``(phi_i, theta_i, ny, nx)``, ``luminance`` ``(phi_i, theta_i, n, n)``
    per incident direction, the visible-normal distribution as a warp of ``[0, 1]^2`` onto the
    half vector's ``u`` (azimuth relative to phi_i when isotropic) and the luminance the sampler
    follows.
``spectra`` ``(phi_i, theta_i, wavelengths, n, n)`` + ``wavelengths`` (nm), or ``rgb``
``(phi_i, theta_i, 3, n, n)``
    the measured values on the warp's unit square.
``jacobian`` (uint8 ``[1]``), ``description`` (UTF-8 bytes).

A pair (wi, wo) is evaluated as the reference readers do (brdf-loader's ``powitacq.inl`` and
``powitacq_rgb.inl``, Mitsuba 3's ``measured.cpp``): the half vector's ``u`` is mapped back
through the VNDF warp (:class:`fitter.io.warp.Warp2D`), the values are looked up there (bilinear,
linear in the incident angles and the wavelength), and times ``ndf(u_m) / (4 sigma(u_i))``
where ``jacobian`` is set.  The result is ``rho cos theta_o`` (Mitsuba's BSDF ``eval``); the
measurement holds rho.  RGB values below zero (out-of-gamut spectra) are read as zero, as
``powitacq_rgb`` does.

What the :class:`~fitter.Measurement` holds (reader option ``layout``):

``stored`` (default)
    every stored value at its own direction pair: the node of the unit square warped to its half
    vector, reflected about it (the pairs the acquisition measured).  Pairs whose outgoing
    direction lies below 0.57 degrees above the horizon are masked (rho = value / cos theta_o is
    not defined there).  Each pair carries the solid angle it stands for.
``merl`` / ``utia``
    the reader's evaluation at MERL's bin centres (isotropic) or at the UTIA grid's angles.

Reader option ``values``: ``auto`` (rgb where the file has it, else spectra), ``rgb`` or
``spectra``; spectra are reduced to RGB by the same colour pipeline as every spectral file.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .. import geometry
from ..errors import InputError
from ..measurement import Grid, Measurement, Meta
from . import tensorfile
from ._registry import Format, register
from .warp import Warp2D

MIN_COS_O = 0.01  # stored pairs below this outgoing cosine are masked: rho = value / cos there
LAYOUTS = ("stored", "merl", "utia")
BROAD = 0.25  # share of a written NDF that is a cosine lobe, so the tables' nodes also reach the tails


def u2theta(u):
    return np.square(u) * (np.pi / 2)


def theta2u(theta):
    return np.sqrt(np.maximum(theta, 0.0) * (2 / np.pi))


def u2phi(u):
    return (2 * u - 1) * np.pi


def phi2u(phi):
    return (phi + np.pi) / (2 * np.pi)


def elevation(d):
    """``acos(d.z)``, computed as Mitsuba does (stable near the pole)."""
    dist = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + (d[:, 2] - 1) ** 2)
    return 2 * np.arcsin(np.clip(0.5 * dist, -1.0, 1.0))


@dataclass(frozen=True)
class Material:
    """A loaded ``.bsdf``: its tables as the reference readers build them."""

    theta_i: np.ndarray
    phi_i: np.ndarray
    ndf: Warp2D
    sigma: Warp2D
    vndf: Warp2D
    values: Warp2D  # raw, channels last: (phi_i, theta_i, n, n, channels)
    channels: tuple[str, ...]
    wavelengths_nm: tuple[float, ...] | None
    jacobian: bool
    description: str
    clamp_negative: bool
    reduction: int = 1
    shape: tuple[int, ...] = field(default=())

    @property
    def isotropic(self) -> bool:
        return len(self.phi_i) <= 2

    def _fold(self, wi, wo):
        """Mitsuba 3's symmetry reduction: both directions mirrored so wi lies in the stored wedge."""
        if self.isotropic or self.reduction < 2:
            return wi, wo
        sy = wi[:, 1]
        sx = wi[:, 0] if self.reduction == 4 else sy
        flip = np.stack([np.where(sx >= 0, -1.0, 1.0), np.where(sy >= 0, -1.0, 1.0), np.ones_like(sy)], -1)
        return wi * flip, wo * flip

    def eval_cos(self, wi, wo) -> np.ndarray:
        """``(N, C)``: rho cos theta_o at each pair, as the reference readers compute it (0 below the horizon)."""
        wi, wo = self._fold(np.asarray(wi, float).reshape(-1, 3), np.asarray(wo, float).reshape(-1, 3))
        up = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        out = np.zeros((len(wi), len(self.channels)))
        if not up.any():
            return out
        wi, wo = wi[up], wo[up]
        m = geometry.normalize(wi + wo)
        theta_i, phi_i = elevation(wi), np.arctan2(wi[:, 1], wi[:, 0])
        theta_m, phi_m = elevation(m), np.arctan2(m[:, 1], m[:, 0])
        u_i = np.stack([theta2u(theta_i), phi2u(phi_i)], -1)
        v = phi2u(phi_m - phi_i if self.isotropic else phi_m)
        u_m = np.stack([theta2u(theta_m), v - np.floor(v)], -1)
        params = np.stack([phi_i, theta_i], -1)
        sample, _ = self.vndf.invert(u_m, params)
        vals = self.values.eval(sample, params)
        if self.clamp_negative:
            vals = np.maximum(vals, 0.0)
        if self.jacobian:
            vals = vals * (self.ndf.eval(u_m) / (4 * self.sigma.eval(u_i)))[:, None]
        out[up] = vals
        return out

    def eval(self, wi, wo) -> np.ndarray:
        """``(N, C)`` rho (1/sr): :meth:`eval_cos` over cos theta_o."""
        wo = np.asarray(wo, float).reshape(-1, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(wo[:, 2:3] > 0, self.eval_cos(wi, wo) / wo[:, 2:3], 0.0)

    def stored_pairs(self):
        """``(wi, wo, rho cos theta_o, solid angle)`` of every stored value, in the file's order."""
        n_p, n_t, ny, nx = len(self.phi_i), len(self.theta_i), self.shape[2], self.shape[3]
        ip, it, iy, ix = (a.ravel() for a in np.meshgrid(np.arange(n_p), np.arange(n_t), np.arange(ny),
                                                         np.arange(nx), indexing="ij"))
        phi_i, theta_i = self.phi_i[ip], self.theta_i[it]
        params = np.stack([phi_i, theta_i], -1)
        s = np.stack([ix / (nx - 1), iy / (ny - 1)], -1)
        u_m, pdf = self.vndf.sample(s, params)
        theta_m = u2theta(u_m[:, 0])
        phi_m = u2phi(u_m[:, 1]) + (phi_i if self.isotropic else 0.0)
        wi = geometry.spherical_to_vector(theta_i, phi_i)
        m = geometry.spherical_to_vector(theta_m, phi_m)
        cos_im = np.sum(wi * m, -1)
        wo = 2 * cos_im[:, None] * m - wi
        # d omega_o = 4 <wi.m> d omega_m; d omega_m = 2 pi^2 u sin(theta_m) du; du = ds / pdf
        with np.errstate(divide="ignore", invalid="ignore"):
            solid = np.nan_to_num(8 * np.pi ** 2 * np.abs(cos_im) * u_m[:, 0] * np.sin(theta_m) / pdf)
        return wi, wo, self.eval_cos(wi, wo), solid


# -- reading --------------------------------------------------------------------------------
_REQUIRED = {"theta_i": 1, "phi_i": 1, "ndf": 2, "sigma": 2, "vndf": 4, "luminance": 4, "jacobian": 1,
             "description": 1}


def _check_layout(path: Path, header: dict, which: str) -> str:
    """Every field the readers need, of the rank, dtype and shape they need, before any data is read."""
    need = dict(_REQUIRED)
    if which == "auto":
        which = "rgb" if "rgb" in header else "spectra"
    need[which] = 5
    if which == "spectra":
        need["wavelengths"] = 1
    for name, ndim in need.items():
        if name not in header:
            raise InputError(path, f"not an RGL material: field '{name}' is missing "
                                   f"(the file has: {', '.join(header) or 'no fields'})")
        dtype, shape, _ = header[name]
        want = np.dtype("u1") if name in ("jacobian", "description") else np.dtype("<f4")
        if len(shape) != ndim or dtype != want:
            raise InputError(path, f"expected a rank-{ndim} {want.name} array, got rank {len(shape)} {dtype.name}",
                             field=name)
    n_p, n_t = header["phi_i"][1][0], header["theta_i"][1][0]
    vals = header[which][1]
    n_c = header["wavelengths"][1][0] if which == "spectra" else 3
    expect = {"vndf": (n_p, n_t) + header["vndf"][1][2:], "luminance": (n_p, n_t, vals[3], vals[3]),
              which: (n_p, n_t, n_c, vals[3], vals[3]), "jacobian": (1,)}
    for name, shape in expect.items():
        if header[name][1] != shape:
            raise InputError(path, f"shape {header[name][1]} disagrees with the others (expected {shape}: phi_i "
                                   f"{n_p}, theta_i {n_t})", field=name)
    for name in ("ndf", "sigma", "vndf", "luminance"):
        if min(header[name][1][-2:]) < 2:
            raise InputError(path, f"a table of {header[name][1]} has fewer than 2 x 2 nodes", field=name)
    if min(n_p, n_t) < 1:
        raise InputError(path, "no incident directions", field="theta_i" if n_t < 1 else "phi_i")
    return which


def _check_finite(path: Path, fields: dict) -> None:
    for name, a in fields.items():
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            i = tuple(int(j) for j in np.argwhere(~np.isfinite(a))[0])
            raise InputError(path, f"non-finite value {a[i]} at index {list(i)}", field=name)
    for name in ("theta_i", "phi_i", "wavelengths"):
        a = fields.get(name)
        if a is not None and len(a) > 1 and np.any(np.diff(a) <= 0):
            raise InputError(path, "values are not increasing", field=name)


def load_material(path: Path, values: str = "auto") -> Material:
    """A ``.bsdf`` file as the reference readers hold it (checked: one line for any damage)."""
    if values not in ("auto", "rgb", "spectra"):
        raise InputError(path, f"option values={values}: expected auto, rgb or spectra")
    header = tensorfile.read_header(path)
    which = _check_layout(path, header, values)
    f = tensorfile.read_fields(path, set(_REQUIRED) | {which, "wavelengths"})
    _check_finite(path, f)
    theta_i, phi_i = f["theta_i"].astype(float), f["phi_i"].astype(float)
    reduction = 1
    if len(phi_i) > 2:
        reduction = int(np.rint(2 * np.pi / (phi_i[-1] - phi_i[0])))
        if reduction not in (1, 2, 4):
            raise InputError(path, f"azimuths span {np.degrees(phi_i[-1] - phi_i[0]):g} deg: symmetry reduction "
                                   f"{reduction} (Mitsuba knows 1, 2 and 4)", field="phi_i")
    try:
        vndf = Warp2D(f["vndf"], (phi_i, theta_i))
    except ValueError as e:
        raise InputError(path, str(e), field="vndf") from None
    raw = np.moveaxis(f[which], 2, -1)  # channels last: one lookup gives every channel
    wl = tuple(float(w) for w in f["wavelengths"]) if which == "spectra" else None
    channels = ("R", "G", "B") if which == "rgb" else tuple(f"{w:g}nm" for w in (wl or ()))
    return Material(theta_i, phi_i, Warp2D(f["ndf"], distribution=False), Warp2D(f["sigma"], distribution=False),
                    vndf, Warp2D(raw, (phi_i, theta_i), distribution=False, channels=True), channels, wl, bool(f["jacobian"][0]),
                    bytes(f["description"]).decode("utf-8", "replace"), which == "rgb", reduction,
                    f["vndf"].shape[:2] + f[which].shape[3:])


def read_rgl(path: Path, layout: str = "stored", values: str = "auto") -> Measurement:
    if layout not in LAYOUTS:
        raise InputError(path, f"option layout={layout}: expected one of {', '.join(LAYOUTS)}")
    mat = load_material(path, values)
    kind = "isotropic" if mat.isotropic else f"anisotropic (symmetry reduction {mat.reduction})"
    notes = [f"RGL material '{mat.description}': {kind}, {len(mat.theta_i)} x {len(mat.phi_i)} incident "
             f"directions (theta_i x phi_i), {mat.shape[2]} x {mat.shape[3]} values each"]
    extra = {"description": mat.description, "isotropic": mat.isotropic, "layout": layout}
    solid, grid = None, None
    if layout == "stored":
        wi, wo, cos_vals, solid = mat.stored_pairs()
        keep = wo[:, 2] >= MIN_COS_O
        with np.errstate(divide="ignore", invalid="ignore"):
            vals = np.where(keep[:, None], cos_vals / np.maximum(wo[:, 2:3], MIN_COS_O), 0.0)
        notes.append(f"the stored values at their own direction pairs; {int((~keep).sum())} of {keep.size} "
                     f"pairs whose outgoing direction is within {np.degrees(np.arcsin(MIN_COS_O)):.2f} deg of the "
                     "horizon are masked")
    else:
        wi, wo, grid, solid = _layout_directions(layout)
        keep = np.ones(len(wi), bool)
        vals = mat.eval(wi, wo)
        notes.append(f"evaluated at the {layout.upper()} layout's {len(wi):,} direction pairs with the reference "
                     "readers' interpolation" + (" (an isotropic layout: the anisotropy is cut at phi_h = 0)"
                                                 if layout == "merl" and not mat.isotropic else ""))
    meta = Meta(source=str(path), format="rgl", grid=grid, stored_cosine="cos_o",
                colour_space="linear-srgb" if mat.wavelengths_nm is None else None,
                wavelengths_nm=mat.wavelengths_nm, notes=tuple(notes), extra=MappingProxyType(extra))
    return Measurement(wi, wo, vals, mat.channels, keep, meta, solid_angle=solid)


def _layout_directions(layout: str):
    if layout == "merl":
        from . import merl

        flat = np.arange(merl.N_BINS, dtype=np.int32)
        wi, wo = merl.grid_directions(flat)
        keep = np.flatnonzero((wi[:, 2] > 0) & (wo[:, 2] > 0)).astype(np.int32)
        grid = Grid("merl_th_td_pd", ("theta_h", "theta_d", "phi_d"), merl.SHAPE, merl.bin_centres(), keep)
        return wi[keep], wo[keep], grid, merl.grid_solid_angles(keep)
    from . import utia

    wi, wo = utia.grid_directions()
    return wi, wo, None, None


# -- writing ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Resolution:
    """Table sizes of a written file: incident elevations (and azimuths when anisotropic), the NDF
    and VNDF tables, the values' square, and the wavelength step of the spectra."""

    theta_i: int = 16
    phi_i: int = 13
    ndf: int = 64
    vndf: int = 64
    values: int = 32
    step_nm: float = 5.0
    max_theta_i_deg: float = 87.5


def write_function(path, f, *, isotropic: bool = True, description: str = "tabulated by fitter",
                   resolution: Resolution | None = None, luminance_weights=(0.2126, 0.7152, 0.0722)) -> Path:
    """Tabulate ``f(wi, wo) -> (N, 3)`` linear sRGB rho (1/sr) into an RGL ``.bsdf`` that Mitsuba 3's
    ``measured`` plugin and both brdf-loader readers load: ``spectra`` (Mallett and Yuksel's
    linear basis, 380-780 nm) and ``rgb`` hold the same values.

    The NDF is the model's own retroreflection, D(m) proportional to Y(rho(m, m)) cos^2 theta_m
    (for a microfacet lobe, D times its shadowing), normalised so that the projected area at
    normal incidence is 1; any positive D gives the same evaluation, a D near the lobe's gives
    tables that are smooth on the unit square.  The values are ``rho cos theta_o 4 sigma / D``
    (``jacobian`` set) at each node of the warped unit square."""
    from ..colour import upsampling_basis

    r = resolution or Resolution()
    lum = np.asarray(luminance_weights, float)
    theta_i = np.radians(np.linspace(0.0, r.max_theta_i_deg, r.theta_i))
    phi_i = np.zeros(1) if isotropic else np.linspace(-np.pi, np.pi, r.phi_i)
    ndf = _ndf_table(f, lum, r.ndf, isotropic)
    ndf_w = Warp2D(ndf, distribution=False)
    sigma = _sigma_table(ndf_w, r.ndf, isotropic)
    vndf = _vndf_table(ndf_w, theta_i, phi_i, r.vndf, isotropic)
    rgb, luminance = _value_tables(f, lum, ndf_w, Warp2D(sigma, distribution=False), Warp2D(vndf, (phi_i, theta_i)),
                                   theta_i, phi_i, r.values, isotropic)
    wl = np.arange(380.0, 780.0 + r.step_nm / 2, r.step_nm)
    spectra = np.einsum("ptcyx,lc->ptlyx", rgb, upsampling_basis(wl))
    f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
    return tensorfile.write_fields(path, {
        "theta_i": f32(theta_i), "phi_i": f32(phi_i), "ndf": f32(ndf), "sigma": f32(sigma), "vndf": f32(vndf),
        "luminance": f32(luminance), "spectra": f32(spectra), "wavelengths": f32(wl), "rgb": f32(rgb),
        "jacobian": np.ones(1, np.uint8), "description": description})


def _unit_grid(n_x: int, n_y: int):
    ux, uy = np.meshgrid(np.linspace(0, 1, n_x), np.linspace(0, 1, n_y))
    return ux, uy, u2theta(ux), u2phi(uy)


def _ndf_table(f, lum, n: int, isotropic: bool) -> np.ndarray:
    ux, _, theta, phi = _unit_grid(n, n)
    theta = np.minimum(theta, np.radians(89.5))  # the retroreflection at the horizon itself is not defined
    if isotropic:
        m = geometry.spherical_to_vector(theta[0], np.zeros(n))
        d = np.broadcast_to(_luminance(f(m, m), lum) * np.cos(theta[0]) ** 2, (n, n))
    else:
        m = geometry.spherical_to_vector(theta.ravel(), phi.ravel())
        d = (_luminance(f(m, m), lum) * m[:, 2] ** 2).reshape(n, n)
    d = _normalised(np.maximum(np.nan_to_num(d), 1e-6 * np.nanmax(d) + 1e-12), ux, theta)
    return (1 - BROAD) * d + BROAD * _normalised(np.cos(theta), ux, theta)


def _normalised(d, ux, theta):
    """``d`` scaled so that integral D cos(theta) d omega = 1, with d omega = 2 pi^2 u sin(theta) du dv."""
    w = d * np.cos(theta) * 2 * np.pi ** 2 * ux * np.sin(theta)
    return d / np.trapezoid(np.trapezoid(w, ux[0], axis=1), np.linspace(0, 1, ux.shape[0]))


def _luminance(values, lum) -> np.ndarray:
    return np.abs(np.nan_to_num(np.asarray(values, float))) @ lum


def _sigma_table(ndf: Warp2D, n: int, isotropic: bool, quad: int = 96) -> np.ndarray:
    """sigma(w) = integral D(m) <w.m> d omega_m by the midpoint rule on the unit square."""
    q = (np.arange(quad) + 0.5) / quad
    qx, qy = (a.ravel() for a in np.meshgrid(q, q))
    theta_m = u2theta(qx)
    m = geometry.spherical_to_vector(theta_m, u2phi(qy))
    weight = ndf.eval(np.stack([qx, qy], -1)) * 2 * np.pi ** 2 * qx * np.sin(theta_m) / quad ** 2
    _, _, theta, phi = _unit_grid(n, n)
    w = geometry.spherical_to_vector(theta[0] if isotropic else theta.ravel(), np.zeros(n) if isotropic else phi.ravel())
    out = np.concatenate([np.maximum(w[a:a + 256] @ m.T, 0.0) @ weight for a in range(0, len(w), 256)])
    return np.broadcast_to(out, (n, n)).copy() if isotropic else out.reshape(n, n)


def _vndf_table(ndf: Warp2D, theta_i, phi_i, n: int, isotropic: bool) -> np.ndarray:
    """D(m) <wi.m> in the unit square's measure (2 pi^2 u sin theta_m) per incident direction."""
    ux, uy, theta_m, phi_rel = _unit_grid(n, n)
    d = ndf.eval(np.stack([ux.ravel(), uy.ravel()], -1)).reshape(n, n)
    out = np.empty((len(phi_i), len(theta_i), n, n))
    for p, ph in enumerate(phi_i):
        m = geometry.spherical_to_vector(theta_m, phi_rel + (ph if isotropic else 0.0))
        for t, th in enumerate(theta_i):
            wi = geometry.spherical_to_vector(th, ph)
            out[p, t] = d * np.maximum(m @ wi, 0.0) * 2 * np.pi ** 2 * ux * np.sin(theta_m)
    return out + 1e-9 * out.max(axis=(2, 3), keepdims=True)


def _value_tables(f, lum, ndf: Warp2D, sigma: Warp2D, vndf: Warp2D, theta_i, phi_i, n: int, isotropic: bool):
    """The ``rgb`` table (rho cos theta_o 4 sigma / D at each warped node) and its luminance."""
    n_p, n_t = len(phi_i), len(theta_i)
    ip, it, iy, ix = (a.ravel() for a in np.meshgrid(np.arange(n_p), np.arange(n_t), np.arange(n), np.arange(n),
                                                     indexing="ij"))
    ph, th = phi_i[ip], theta_i[it]
    u_m, _ = vndf.sample(np.stack([ix / (n - 1), iy / (n - 1)], -1), np.stack([ph, th], -1))
    m = geometry.spherical_to_vector(u2theta(u_m[:, 0]), u2phi(u_m[:, 1]) + (ph if isotropic else 0.0))
    wi = geometry.spherical_to_vector(th, ph)
    wo = 2 * np.sum(wi * m, -1)[:, None] * m - wi
    up = wo[:, 2] > 0
    rho = np.zeros((len(wi), 3))
    rho[up] = np.asarray(f(wi[up], wo[up]), float)
    u_i = np.stack([theta2u(th), phi2u(ph)], -1)
    scale = np.where(up, np.maximum(wo[:, 2], 0.0) * 4 * sigma.eval(u_i) / ndf.eval(u_m), 0.0)
    rgb = (rho * scale[:, None]).reshape(n_p, n_t, n, n, 3)
    y = np.maximum(rgb @ lum, 0.0)
    luminance = y + 1e-6 * y.max(axis=(2, 3), keepdims=True) + 1e-12
    return np.moveaxis(rgb, -1, 2), luminance


def write_rgl(measurement: Measurement, path) -> Path:
    """A MERL-gridded measurement tabulated into a ``.bsdf`` (each pair looked up in its bin, as MERL's
    own code does; bins without data read as zero)."""
    from . import merl

    grid = measurement.meta.grid
    if grid is None or grid.parameterisation != "merl_th_td_pd":
        raise InputError(path, "only a MERL table or a fitted model can be tabulated as .bsdf "
                               "(brdf-fit convert NAME.fit.json OUT.bsdf)")
    table = merl.dense_table(measurement)
    return write_function(path, lambda wi, wo: np.nan_to_num(merl.lookup(table, wi, wo)),
                          description=f"MERL table {Path(measurement.meta.source).name}, tabulated by fitter")


register(Format("rgl", "RGL-EPFL material database / Mitsuba 3 'measured' tensor file (read/write)", (".bsdf",),
                read_rgl, tensorfile.sniff, write_rgl, options=("layout", "values")))
