"""Shader source for the fitted model, generated for VEX, RSL and OSL from one set of statements.

The statements (scalar helpers for the Fresnel term and the microfacet distributions, and the
``fitter_rho(wi, n, wo, ...)`` function summing the model's terms) are written once; a
:class:`Dialect` renders them in a language.  A Python dialect renders the same statements as
NumPy code, which the tests execute against fitter's own model: what the shaders compute is
checked, not only that they were written.

Shaders shade ``Cf = sum over lights Cl * pi * rho(L, V) * max(N.L, 0)`` (the seed's light units).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ._text import Fitted, fmt, identifier

# -- scalar helpers: (name, [(param, type)], body) with body statements:
#    ("let", var, expr) | ("sel", var, cond, if_true, if_false) | ("ret", expr)
_ANISO_ARGS = [("vx", "float"), ("vy", "float"), ("z", "float"), ("au", "float"), ("av", "float"), ("r", "float")]


def _ANISO_TURN(scale_u: str, scale_v: str) -> list[tuple]:
    """(x, y): (vx, vy) turned by -r, times ``scale_u`` and ``scale_v``."""
    return [("let", "x", f"(cos(r) * vx + sin(r) * vy) * {scale_u}"),
            ("let", "y", f"(cos(r) * vy - sin(r) * vx) * {scale_v}")]


HELPERS = {
    "fresnel": ("fitter_fresnel", [("c0", "float"), ("eta", "float"), ("k", "float")], [
        ("let", "c", "max(c0, 1e-12)"),
        ("let", "c2", "c * c"),
        ("let", "re", "eta * eta - k * k - 1.0 + c2"),
        ("let", "im", "2.0 * eta * k"),
        ("let", "ag2", "sqrt(re * re + im * im)"),
        ("let", "a", "sqrt(max(0.5 * (ag2 + re), 0.0))"),
        ("let", "b2", "max(0.5 * (ag2 - re), 0.0)"),
        ("let", "s", "(1.0 - c2) / c"),
        ("let", "rs", "((a - c) * (a - c) + b2) / ((a + c) * (a + c) + b2)"),
        ("ret", "0.5 * rs * (1.0 + ((a - s) * (a - s) + b2) / ((a + s) * (a + s) + b2))")]),
    "schlick": ("fitter_schlick", [("c0", "float"), ("r0", "float")], [
        ("let", "m", "1.0 - min(max(c0, 0.0), 1.0)"),
        ("ret", "r0 + (1.0 - r0) * m * m * m * m * m")]),
    "d_ggx": ("fitter_d_ggx", [("nh", "float"), ("alpha", "float")], [
        ("let", "a2", "alpha * alpha"),
        ("let", "t", "nh * nh * (a2 - 1.0) + 1.0"),
        ("ret", "a2 / (PI * t * t)")]),
    "d_beckmann": ("fitter_d_beckmann", [("nh", "float"), ("alpha", "float")], [
        ("let", "a2", "alpha * alpha"),
        ("let", "c2", "max(nh * nh, 1e-12)"),
        ("ret", "exp(-(1.0 - c2) / (c2 * a2)) / (PI * a2 * c2 * c2)")]),
    "g1_ggx": ("fitter_g1_ggx", [("cv", "float"), ("alpha", "float")], [
        ("let", "c2", "max(cv * cv, 1e-12)"),
        ("ret", "2.0 / (1.0 + sqrt(1.0 + alpha * alpha * (1.0 - c2) / c2))")]),
    "g1_beckmann": ("fitter_g1_beckmann", [("cv", "float"), ("alpha", "float")], [
        ("let", "c2", "max(cv * cv, 1e-12)"),
        ("let", "b", "1.0 / max(alpha * sqrt((1.0 - c2) / c2), 1e-12)"),
        ("let", "r", "(3.535 * b + 2.181 * b * b) / (1.0 + 2.276 * b + 2.577 * b * b)"),
        ("sel", "g", "b >= 1.6", "1.0", "r"),
        ("ret", "g")]),
    # anisotropic: (x, y) are a vector's components along the shader's tangent and bitangent, z
    # along N; r turns the tangent to alpha_u's axis (the lobes' ``rotation``)
    "d_ggx_aniso": ("fitter_d_ggx_aniso", _ANISO_ARGS, [
        *_ANISO_TURN("1.0 / au", "1.0 / av"),
        ("let", "t", "x * x + y * y + z * z"),
        ("ret", "1.0 / (PI * au * av * t * t)")]),
    "d_beckmann_aniso": ("fitter_d_beckmann_aniso", _ANISO_ARGS, [
        *_ANISO_TURN("1.0 / au", "1.0 / av"),
        ("let", "z2", "max(z * z, 1e-12)"),
        ("ret", "exp(-(x * x + y * y) / z2) / (PI * au * av * z2 * z2)")]),
    "g1_ggx_aniso": ("fitter_g1_ggx_aniso", _ANISO_ARGS, [
        *_ANISO_TURN("au", "av"),
        ("let", "z2", "max(z * z, 1e-12)"),
        ("ret", "2.0 / (1.0 + sqrt(1.0 + (x * x + y * y) / z2))")]),
    "g1_beckmann_aniso": ("fitter_g1_beckmann_aniso", _ANISO_ARGS, [
        *_ANISO_TURN("au", "av"),
        ("let", "z2", "max(z * z, 1e-12)"),
        ("let", "b", "1.0 / max(sqrt((x * x + y * y) / z2), 1e-12)"),
        ("let", "q", "(3.535 * b + 2.181 * b * b) / (1.0 + 2.276 * b + 2.577 * b * b)"),
        ("sel", "g", "b >= 1.6", "1.0", "q"),
        ("ret", "g")]),
    "ward_aniso": ("fitter_ward_aniso", [*_ANISO_ARGS, ("cd", "float")], [
        *_ANISO_TURN("1.0 / au", "1.0 / av"),
        ("let", "c2", "max(z * z, 1e-12)"),
        ("ret", "exp(-(x * x + y * y) / c2) / (4.0 * PI * au * av * max(cd * cd, 1e-12) * c2 * c2)")]),
}


@dataclass(frozen=True)
class Dialect:
    name: str
    vector: str
    color: str
    pi: str
    dot: Callable[[str, str], str]
    make_color: Callable[[str, str, str], str]
    comp: Callable[[str, int], str]
    func_open: Callable[[str, str, list], str]
    let: Callable[[str, str, str], str]
    sel: Callable[[str, str, str, str], str]
    ret: Callable[[str], str]
    close: str
    add: Callable[[str, str], str]
    cross: Callable[[str, str], str]
    tangent: str  # the surface tangent in the language's surface shaders (an anisotropic lobe's frame)

    def expr(self, e: str) -> str:
        return e.replace("PI", self.pi)

    def function(self, name, rtype, params, body) -> str:
        lines = [self.func_open(rtype, name, params)]
        for st in body:
            if st[0] == "let":
                t = st[3] if len(st) > 3 else "float"
                lines.append("    " + self.let({"float": "float", "vector": self.vector, "color": self.color}[t],
                                               st[1], self.expr(st[2])))
            elif st[0] == "sel":
                lines.append("    " + self.sel(st[1], self.expr(st[2]), self.expr(st[3]), self.expr(st[4])))
            elif st[0] == "add":
                lines.append("    " + self.add(st[1], self.expr(st[2])))
            else:
                lines.append("    " + self.ret(self.expr(st[1])))
        lines.append(self.close)
        return "\n".join(lines)


def _c_func(sep):
    def f(rtype, name, params):
        return f"{rtype} {name}({sep.join(f'{t} {p}' for p, t in params)})" + " {"
    return f


VEX = Dialect("vex", "vector", "vector", "M_PI", lambda a, b: f"dot({a}, {b})",
              lambda r, g, b: f"set({r}, {g}, {b})", lambda v, i: f"getcomp({v}, {i})", _c_func("; "),
              lambda t, n, e: f"{t} {n} = {e};", lambda n, c, a, b: f"float {n} = ({c}) ? ({a}) : ({b});",
              lambda e: f"return {e};", "}", lambda n, e: f"{n} += {e};", lambda a, b: f"cross({a}, {b})",
              "normalize(dPds)")
RSL = Dialect("rsl", "vector", "color", "PI", lambda a, b: f"(({a}).({b}))",
              lambda r, g, b: f"color({r}, {g}, {b})", lambda v, i: f"comp({v}, {i})", _c_func("; "),
              lambda t, n, e: f"{t} {n} = {e};", lambda n, c, a, b: f"float {n} = ({c}) ? ({a}) : ({b});",
              lambda e: f"return {e};", "}", lambda n, e: f"{n} += {e};", lambda a, b: f"(({a}) ^ ({b}))",
              "normalize(dPdu)")
OSL = Dialect("osl", "vector", "color", "M_PI", lambda a, b: f"dot({a}, {b})",
              lambda r, g, b: f"color({r}, {g}, {b})", lambda v, i: f"{v}[{i}]", _c_func(", "),
              lambda t, n, e: f"{t} {n} = {e};", lambda n, c, a, b: f"float {n} = ({c}) ? ({a}) : ({b});",
              lambda e: f"return {e};", "}", lambda n, e: f"{n} += {e};", lambda a, b: f"cross({a}, {b})",
              "normalize(dPdu)")
PYTHON = Dialect("python", "vector", "color", "np.pi", lambda a, b: f"np.sum(({a}) * ({b}), axis=-1, keepdims=True)",
                 lambda r, g, b: f"np.concatenate([{r}, {g}, {b}], axis=-1)", lambda v, i: f"{v}[..., {i}:{i + 1}]",
                 lambda rtype, name, params: f"def {name}({', '.join(p for p, _ in params)}):",
                 lambda t, n, e: f"{n} = {e}", lambda n, c, a, b: f"{n} = np.where({c}, {a}, {b})",
                 lambda e: f"return {e}", "", lambda n, e: f"{n} = {n} + ({e})", lambda a, b: f"np.cross({a}, {b})",
                 "tangent")
DIALECTS = {d.name: d for d in (VEX, RSL, OSL, PYTHON)}


# -- the model ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ShaderParam:
    ident: str  # identifier in the shader
    name: str  # fitter's parameter name
    kind: str  # "color" or "float"
    value: tuple  # 3 values for colours, 1 for floats
    lower: float
    upper: float
    label: str


def shader_params(f: Fitted) -> list[ShaderParam]:
    out = []
    for spec in f.model.params:
        v = np.asarray(f.values[spec.name], float)
        ident = spec.name.replace(".", "_")
        if spec.per_channel:
            v3 = tuple(float(x) for x in np.broadcast_to(v, (f.n_channels,))) if f.n_channels == 3 else \
                (float(np.ravel(v)[0]),) * 3
            out.append(ShaderParam(ident, spec.name, "color", v3, spec.lower, spec.upper, spec.doc or spec.name))
        else:
            out.append(ShaderParam(ident, spec.name, "float", (float(v),), spec.lower, spec.upper,
                                   spec.doc or spec.name))
    return out


def _helpers_needed(f: Fitted) -> list[str]:
    need = []
    for t in f.model.terms:
        need += t.lobe.helpers
        if t.fresnel is not None:
            need.append(t.fresnel.helper)
    return list(dict.fromkeys(need))


def rho_function(f: Fitted, d: Dialect) -> str:
    params = shader_params(f)
    kinds = {p.name: p.kind for p in params}
    body = [("let", "ci", d.dot("n", "wi")), ("let", "co", d.dot("n", "wo")),
            ("let", "H", "normalize(wi + wo)" if d.name != "python" else "_normalize(wi + wo)", "vector"),
            ("let", "nh", d.dot("n", "H")), ("let", "cd", d.dot("wi", "H")),
            ("let", "R", "2.0 * ci * n - wi", "vector"), ("let", "vr", d.dot("wo", "R")),
            ("let", "rho", d.make_color("0.0 * ci", "0.0 * ci", "0.0 * ci") if d.name == "python" else
             f"{d.color}(0)" if d.name != "vex" else "set(0.0, 0.0, 0.0)", "color")]
    if f.model.anisotropic:  # the tangent frame: tu made orthogonal to n, and n x tu
        norm = "normalize" if d.name != "python" else "_normalize"
        body += [("let", "tt", f"{norm}(tu - {d.dot('n', 'tu')} * n)", "vector"), ("let", "bt", d.cross("n", "tt"), "vector")]
        body += [("let", f"{v}{a}", d.dot(w, axis)) for v, w in (("i", "wi"), ("o", "wo"), ("h", "H"))
                 for a, axis in (("x", "tt"), ("y", "bt"))]
    for t in f.model.terms:
        ident = lambda name, t=t: (t.prefix + name).replace(".", "_")  # noqa: E731
        if not t.lobe.specular:
            body.append(("add", "rho", f"{ident('kd')} * {t.lobe.shader(ident)}"))
            continue
        width = t.lobe.shape
        assert width is not None  # every specular lobe has a width
        if kinds[t.prefix + width] == "color":  # untied: the lobe per channel
            lobe = d.make_color(*(t.lobe.shader(lambda nm, i=i, ident=ident, width=width:
                                                d.comp(ident(nm), i) if nm == width else ident(nm))
                                  for i in range(3)))
        else:
            lobe = f"({t.lobe.shader(ident)})"
        term = f"{ident('ks')} * {lobe}"
        if t.fresnel is not None:
            fresnel = t.fresnel
            F = d.make_color(*(fresnel.shader(lambda nm, i=i, ident=ident: d.comp(ident(nm), i)) for i in range(3)))
            term = f"{term} * {F}"
        body.append(("add", "rho", term))
    body.append(("ret", "rho"))
    fparams = [("wi", d.vector), ("n", d.vector), ("wo", d.vector)] + \
        ([("tu", d.vector)] if f.model.anisotropic else []) + \
        [(p.ident, d.color if p.kind == "color" else "float") for p in params]
    return d.function("fitter_rho", d.color, fparams, body)


def tangent_argument(f: Fitted, d: Dialect) -> str:
    """What a surface shader passes to ``fitter_rho`` before the parameters: the surface tangent
    where the model is anisotropic, nothing otherwise."""
    return f"{d.tangent}, " if f.model.anisotropic else ""


def helpers_source(f: Fitted, d: Dialect) -> str:
    return "\n\n".join(d.function(*HELPERS[h][:1], "float", HELPERS[h][1], HELPERS[h][2])
                       for h in _helpers_needed(f))


def python_rho(f: Fitted):
    """The generated statements rendered as NumPy and compiled: ``rho(wi, wo) -> (N, 3)``."""
    src = "\n\n".join(s for s in (helpers_source(f, PYTHON), rho_function(f, PYTHON)) if s)
    src = src.replace("pow(", "np.power(").replace("sqrt(", "np.sqrt(").replace("exp(", "np.exp(")
    src = src.replace("max(", "np.maximum(").replace("min(", "np.minimum(")
    src = src.replace("cos(", "np.cos(").replace("sin(", "np.sin(")
    src = src.replace("np.np.", "np.")
    ns = {"np": np, "_normalize": lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)}
    exec(compile(src, "<fitter generated>", "exec"), ns)  # noqa: S102 - our own generated source
    params = shader_params(f)

    def rho(wi, wo, tangent=(1.0, 0.0, 0.0)):
        wi = np.asarray(wi, float)
        wo = np.asarray(wo, float)
        n = np.broadcast_to(np.array([0.0, 0.0, 1.0]), wi.shape)
        args = [np.asarray(p.value) if p.kind == "color" else p.value[0] for p in params]
        frame = [np.broadcast_to(np.asarray(tangent, float), wi.shape)] if f.model.anisotropic else []
        return ns["fitter_rho"](wi, n, wo, *frame, *args)

    return rho, src


def defaults_literal(p: ShaderParam, d: Dialect) -> str:
    if p.kind == "float":
        return fmt(p.value[0])
    r, g, b = (fmt(x) for x in p.value)
    if d.name == "vex":
        return "{" + f"{r}, {g}, {b}" + "}"
    return f"color({r}, {g}, {b})"


def shader_name(f: Fitted) -> str:
    return identifier(f.name)
