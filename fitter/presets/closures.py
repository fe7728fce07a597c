"""The closure/node form of a fit: microfacet conductor + Lambert, exact or fitted to the model.

Renderers' standard closures (OSL/MaterialX ``conductor_bsdf``, Mitsuba 3 ``roughconductor``)
express ``kd/pi + ks * GGX-or-Beckmann * F(eta, k)`` exactly.  Other fits (Phong, Blinn-Phong,
Schlick, two lobes) are approximated by fitting ``lambert+ggx*fresnel`` to the fitted model over
the hemisphere (see :mod:`.approx`), and the error is stated.  A Lambert fit is exact with the
conductor lobe at weight 0 (fitting one to a Lambert model took seconds and could only find 0).

An anisotropic fit keeps its anisotropy: the closures' two roughnesses are alpha_u (along the
tangent) and alpha_v, and the tangent is the surface's, turned by the fit's ``rotation`` about
the normal (OSL and MaterialX build it from the surface tangent; Mitsuba 3's ``roughconductor``
takes the shape's own ``dp/du``, so its header says how far to turn the texture coordinates).
An anisotropic fit the closures cannot express exactly is approximated by ``ggx-aniso``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._text import Fitted, fmt
from .approx import approximate


@dataclass(frozen=True)
class ClosureForm:
    exact: bool
    error: float
    note: str
    distribution: str
    kd: np.ndarray | None
    ks: np.ndarray
    alpha: float  # along the tangent where the fit is anisotropic
    eta: np.ndarray
    k: np.ndarray
    osl: str
    alpha_v: float | None = None  # across the tangent, where the fit is anisotropic
    rotation: float = 0.0  # the tangent's angle from the measurement frame's x axis, radians in [-pi/2, pi/2)

    @property
    def anisotropic(self) -> bool:
        return self.alpha_v is not None


def _widths(t, v) -> dict:
    """A lobe's closure widths: alpha, or alpha_u, alpha_v and the rotation (its period pi folded)."""
    if not t.lobe.anisotropic:
        return {"alpha": float(v[t.prefix + "alpha"])}
    r = (float(v[t.prefix + "rotation"]) + np.pi / 2) % np.pi - np.pi / 2
    return {"alpha": float(v[t.prefix + "alpha_u"]), "alpha_v": float(v[t.prefix + "alpha_v"]), "rotation": r}


def _expressible(f: Fitted) -> bool:
    spec = [t for t in f.model.terms if t.lobe.specular]
    return (len(spec) == 1 and spec[0].lobe.closure is not None and spec[0].fresnel is not None
            and spec[0].fresnel.index
            and not any(f.model.param(p.name).per_channel for p in spec[0].own_params()
                        if p.name.removeprefix(spec[0].prefix) in ("alpha", "alpha_u", "alpha_v", "rotation")))


def osl_tangent(angle: str) -> str:
    """OSL: the surface tangent (dPdu made orthogonal to N) turned by ``angle`` (an expression, radians) about N."""
    t = "normalize(dPdu - dot(dPdu, N) * N)"
    return f"(cos({angle}) * {t} + sin({angle}) * cross(N, {t}))"


def closure_form(f: Fitted, distributions=("ggx", "beckmann")) -> ClosureForm:
    C = f.n_channels
    diffuse = any(not t.lobe.specular for t in f.model.terms)
    widths: dict = {}  # the lobe's closure widths (alpha; alpha_v and rotation where anisotropic)
    if not any(t.lobe.specular for t in f.model.terms):  # diffuse only: the lobe has zero weight
        form = dict(exact=True, error=0.0, note="exact: the fit is Lambert alone (the conductor lobe has weight 0)",
                    distribution=distributions[0], kd=np.asarray(f.values["kd"]), ks=np.zeros(C), alpha=0.5,
                    eta=np.full(C, 1.5), k=np.zeros(C))
    elif _expressible(f) and [t for t in f.model.terms if t.lobe.specular][0].lobe.closure in distributions:
        t = [t for t in f.model.terms if t.lobe.specular][0]
        v = f.values
        k = v["k"] if t.fresnel is not None and t.fresnel.extinction else np.zeros(C)
        form = dict(exact=True, error=0.0, note=f"exact: the fit is a{'n anisotropic' if t.lobe.anisotropic else ''} "
                    f"{t.lobe.closure} conductor lobe" + (" plus Lambert" if diffuse else ""),
                    distribution=t.lobe.closure, kd=v.get("kd"), ks=np.asarray(v["ks"]), eta=np.asarray(v["eta"]),
                    k=np.asarray(k), **(widths := _widths(t, v)))
    else:
        aniso = f.model.anisotropic
        target = ("lambert+" if diffuse else "") + f"{distributions[0]}{'-aniso' if aniso else ''}*fresnel"
        model, v, err = approximate(f, target)
        t = [t for t in model.terms if t.lobe.specular][0]
        form = dict(exact=False, error=err, note=f"approximate: {target} fitted to the {f.result.model} fit "
                    "over the hemisphere (the target has no closure for the fitted lobe)",
                    distribution=distributions[0], kd=v.get("kd"), ks=np.asarray(v["ks"]),
                    eta=np.asarray(v["eta"]), k=np.asarray(v["k"]), **(widths := _widths(t, v)))
    if "alpha_v" in widths:
        form["note"] = (f"{form['note']}; anisotropic: alpha_u {fmt(widths['alpha'], 4)} along the tangent, alpha_v "
                        f"{fmt(widths['alpha_v'], 4)} across it, the tangent turned by "
                        f"{np.degrees(widths['rotation']):.4f} deg about the normal from the measurement's phi = 0 axis")
    rgb = lambda a: "color(" + ", ".join(fmt(x) for x in np.broadcast_to(np.asarray(a, float), (3,))) + ")"  # noqa
    a_u = form["alpha"]
    a_v = form.get("alpha_v", a_u)
    tangent = osl_tangent(fmt(form["rotation"])) if "alpha_v" in form else "vector(0)"
    osl = (f'{rgb(form["ks"])} * conductor_bsdf(N, {tangent}, {fmt(a_u)}, {fmt(a_v)}, '
           f'{rgb(form["eta"])}, {rgb(form["k"])}, "{form["distribution"]}")')
    if form["kd"] is not None:
        osl = f"{rgb(form['kd'])} * diffuse(N) + {osl}"
    return ClosureForm(osl=osl, **form)  # pyright: ignore[reportArgumentType]  (form's keys are the fields)
