"""The closure/node form of a fit: microfacet conductor + Lambert, exact or fitted to the model.

Renderers' standard closures (OSL/MaterialX ``conductor_bsdf``, Mitsuba 3 ``roughconductor``)
express ``kd/pi + ks * GGX-or-Beckmann * F(eta, k)`` exactly.  Other fits (Phong, Blinn-Phong,
Schlick, two lobes) are approximated by fitting ``lambert+ggx*fresnel`` to the fitted model over
the hemisphere (see :mod:`.approx`), and the error is stated.  A Lambert fit is exact with the
conductor lobe at weight 0 (fitting one to a Lambert model took seconds and could only find 0).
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
    alpha: float
    eta: np.ndarray
    k: np.ndarray
    osl: str


def _expressible(f: Fitted) -> bool:
    spec = [t for t in f.model.terms if t.lobe.specular]
    return (len(spec) == 1 and spec[0].lobe.closure is not None and spec[0].fresnel is not None
            and spec[0].fresnel.index
            and not f.model.param("alpha").per_channel)


def closure_form(f: Fitted, distributions=("ggx", "beckmann")) -> ClosureForm:
    C = f.n_channels
    diffuse = any(not t.lobe.specular for t in f.model.terms)
    if not any(t.lobe.specular for t in f.model.terms):  # diffuse only: the lobe has zero weight
        form = dict(exact=True, error=0.0, note="exact: the fit is Lambert alone (the conductor lobe has weight 0)",
                    distribution=distributions[0], kd=np.asarray(f.values["kd"]), ks=np.zeros(C), alpha=0.5,
                    eta=np.full(C, 1.5), k=np.zeros(C))
    elif _expressible(f) and [t for t in f.model.terms if t.lobe.specular][0].lobe.closure in distributions:
        t = [t for t in f.model.terms if t.lobe.specular][0]
        v = f.values
        k = v["k"] if t.fresnel is not None and t.fresnel.extinction else np.zeros(C)
        form = dict(exact=True, error=0.0, note=f"exact: the fit is a {t.lobe.closure} conductor lobe"
                    + (" plus Lambert" if diffuse else ""), distribution=t.lobe.closure,
                    kd=v.get("kd"), ks=np.asarray(v["ks"]), alpha=float(v["alpha"]), eta=np.asarray(v["eta"]),
                    k=np.asarray(k))
    else:
        target = ("lambert+" if diffuse else "") + f"{distributions[0]}*fresnel"
        model, v, err = approximate(f, target)
        form = dict(exact=False, error=err, note=f"approximate: {target} fitted to the {f.result.model} fit "
                    "over the hemisphere (the target has no closure for the fitted lobe)",
                    distribution=distributions[0], kd=v.get("kd"), ks=np.asarray(v["ks"]),
                    alpha=float(v["alpha"]), eta=np.asarray(v["eta"]), k=np.asarray(v["k"]))
    rgb = lambda a: "color(" + ", ".join(fmt(x) for x in np.broadcast_to(np.asarray(a, float), (3,))) + ")"  # noqa
    osl = (f'{rgb(form["ks"])} * conductor_bsdf(N, vector(0), {fmt(form["alpha"])}, {fmt(form["alpha"])}, '
           f'{rgb(form["eta"])}, {rgb(form["k"])}, "{form["distribution"]}")')
    if form["kd"] is not None:
        osl = f"{rgb(form['kd'])} * diffuse(N) + {osl}"
    return ClosureForm(osl=osl, **form)  # pyright: ignore[reportArgumentType]  (form's keys are the fields)
