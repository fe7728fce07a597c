"""VEX, RSL and OSL presets: the seed's shaders' parameters and a self-contained shader each."""
from __future__ import annotations

from ._text import Fitted, comment_safe, fmt, header_lines
from .seed import seed_presets
from .shading import OSL, RSL, VEX, defaults_literal, helpers_source, rho_function, shader_name, shader_params, tangent_argument


def _comment_block(lines, open_="//", ) -> str:
    return "\n".join(f"{open_} {comment_safe(x, 2000)}" for x in lines)


def _seed_notes(f: Fitted):
    out = []
    for sp in seed_presets(f):
        tag = "exact" if sp.exact else f"approximate, error {sp.error:.4g}"
        out.append((sp, tag))
    return out


def _declarations(params, d, sep, meta=lambda p: ""):
    """Shader parameter declarations with the fitted defaults, and the argument list."""
    decl = f"{sep.strip()}\n        ".join(
        f"{d.color if p.kind == 'color' else 'float'} {p.ident} = {defaults_literal(p, d)}{meta(p)}" for p in params)
    return decl, ", ".join(p.ident for p in params)


def _rgb(v):
    return " ".join(fmt(x) for x in v)


# -- VEX ------------------------------------------------------------------------------------------
def vex_files(f: Fitted) -> dict[str, str]:
    name = shader_name(f)
    head = header_lines(f, "Houdini VEX (the seed's VEX_* shaders and a self-contained surface shader)")
    cmd = [_comment_block(head, "#")]
    for sp, tag in _seed_notes(f):
        cmd.append(f"# VEX_{sp.shader}: {tag}. {comment_safe(sp.note)}")
        if sp.shader == "Fresnel":
            cmd.append(f"#   ior eta = {_rgb(sp.params['ior_eta'])}; ior k = {_rgb(sp.params['ior_k'])}; "
                       f"reflectivity = {_rgb(sp.params['reflectivity'])}; edge tint = {_rgb(sp.params['edge_tint'])}")
            continue
        node = f"/shop/{name}_{sp.shader.lower()}"
        parms = " ".join(f"{k} ( {_rgb(v) if isinstance(v, tuple) else fmt(v)} )" for k, v in sp.params.items())
        cmd.append(f"opparm {node} brdf ( 0 ) {parms}")
    params = shader_params(f)
    pragmas = []
    for p in params:
        pragmas.append(f'#pragma label {p.ident} "{comment_safe(p.label, 80).replace(chr(34), chr(39))}"')
        if p.kind == "color":
            pragmas.append(f"#pragma hint {p.ident} color")
        pragmas.append(f"#pragma range {p.ident} {fmt(p.lower)} {fmt(min(p.upper, 1e6))}")
    decl, args = _declarations(params, VEX, "; ")
    vfl = "\n".join([
        _comment_block(head),
        "#include <math.h>", "#include <shading.h>", "",
        helpers_source(f, VEX), "", rho_function(f, VEX), "",
        *pragmas, '#pragma label lmask "Light Mask"', "",
        f"surface {name}(", f"        {decl};", '        string lmask = "")', "{",
        "    vector Nn = normalize(frontface(N, I));",
        "    vector V = normalize(-I);",
        "    vector C = 0;",
        '    illuminance(P, Nn, M_PI_2, LIGHT_DIFFUSE | LIGHT_SPECULAR, "lightmask", lmask) {',
        "        shadow(Cl);",
        "        vector Ln = normalize(L);",
        "        float ci = dot(Nn, Ln);",
        "        if (ci > 0 && dot(Nn, V) > 0)",
        f"            C += Cl * M_PI * fitter_rho(Ln, Nn, V, {tangent_argument(f, VEX)}{args}) * ci;",
        "    }",
        "    Cf = C;",
        "}", ""])
    return {f"{name}.vfl": vfl, f"{name}_seed.cmd": "\n".join(cmd) + "\n"}


# -- RSL ------------------------------------------------------------------------------------------
def _rib_value(p):
    return f"[{_rgb(p.value)}]" if p.kind == "color" else f"[{fmt(p.value[0])}]"


def rsl_files(f: Fitted) -> dict[str, str]:
    name = shader_name(f)
    head = header_lines(f, "RenderMan Shading Language (the seed's RSL_* shaders and a self-contained shader)")
    params = shader_params(f)
    decl, args = _declarations(params, RSL, "; ")
    sl = "\n".join([
        _comment_block(head), "",
        helpers_source(f, RSL), "", rho_function(f, RSL), "",
        f"surface {name}(", f"        {decl};", '        string lmask = "")', "{",
        "    normal Nn = normalize(faceforward(normalize(N), I));",
        "    vector V = normalize(-I);",
        "    color C = 0;",
        '    illuminance((lmask == "" ? "-_" : lmask), P, Nn, PI / 2) {',
        "        vector Ln = normalize(L);",
        "        float ci = Ln.Nn;",
        "        if (ci > 0 && V.Nn > 0)",
        f"            C += Cl * PI * fitter_rho(Ln, Nn, V, {tangent_argument(f, RSL)}{args}) * ci;",
        "    }",
        "    Oi = Os;",
        "    Ci = Oi * C;",
        "}", ""])
    surface = f'Surface "{name}" ' + " ".join(
        f'"{"color" if p.kind == "color" else "float"} {p.ident}" {_rib_value(p)}' for p in params)
    rib = [_comment_block(head, "#"), f"# the self-contained shader {name}.sl:", surface]
    for sp, tag in _seed_notes(f):
        rib.append(f"# RSL_{sp.shader}: {tag}. {comment_safe(sp.note)}")
        if sp.shader == "Fresnel":
            rib.append(f"#   ior eta = {_rgb(sp.params['ior_eta'])}; ior k = {_rgb(sp.params['ior_k'])}")
            continue
        kinds = {"Kd": "float", "Kph": "float", "shine": "float", "rough": "float", "Cdiff": "color", "Cph": "color"}
        vals = " ".join(f'"{kinds[k]} {k}" [{_rgb(v) if isinstance(v, tuple) else fmt(v)}]' for k, v in sp.params.items())
        rib.append(f'Surface "RSL_{sp.shader}" {vals}')
    return {f"{name}.sl": sl, f"{name}.rib": "\n".join(rib) + "\n"}


# -- OSL ------------------------------------------------------------------------------------------
def osl_files(f: Fitted) -> dict[str, str]:
    from .closures import closure_form

    name = shader_name(f)
    form = closure_form(f)
    head = header_lines(f, "Open Shading Language", form.note, form.error)
    params = shader_params(f)
    meta = lambda p: (f'[[ string label = "{comment_safe(p.label, 80).replace(chr(34), chr(39))}", '  # noqa: E731
                      f'float min = {fmt(p.lower)}, float max = {fmt(min(p.upper, 1e6))} ]]')
    decl, _ = _declarations(params, OSL, ", ", lambda p: " " + meta(p))
    osl = "\n".join([
        _comment_block(head),
        "// fitter_rho() below computes the fitted model exactly (1/sr) for renderers and tools that",
        "// evaluate OSL functions; the shader's closure output is the form OSL closures can express.",
        "", "#include <stdosl.h>", "",
        helpers_source(f, OSL), "", rho_function(f, OSL), "",
        f"shader {name}(", f"        {decl},", "        output closure color BSDF = 0)", "{",
        f"    BSDF = {_exact_closure(f) if form.exact else form.osl};", "}", ""])
    return {f"{name}.osl": osl}


def _exact_closure(f: Fitted) -> str:
    """The closure in terms of the shader's own parameters (when it is exact)."""
    from .closures import osl_tangent

    specular = [t for t in f.model.terms if t.lobe.specular]
    if not specular:
        return "kd * diffuse(N)"
    t = specular[0]
    k = "k" if t.fresnel is not None and t.fresnel.extinction else "color(0)"
    frame = f"{osl_tangent('rotation')}, alpha_u, alpha_v" if t.lobe.anisotropic else "vector(0), alpha, alpha"
    spec = f'ks * conductor_bsdf(N, {frame}, eta, {k}, "{t.lobe.closure}")'
    return f"kd * diffuse(N) + {spec}" if any(not x.lobe.specular for x in f.model.terms) else spec
