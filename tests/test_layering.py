"""The package's layers, read from its source: no module imports another that (through any chain)
imports it back, and no layer reaches up.  Every import counts, a function's own included, since a
deferred import is still a dependency (it only moves the cost)."""
import ast
from pathlib import Path

import fitter

PACKAGE = Path(fitter.__file__).parent

# lowest first; a module may import its own layer or any below it
LAYERS = [
    {"_version", "errors", "runtime"},
    {"geometry", "colour", "measurement"},
    {"io"},
    {"models"},
    {"synthetic", "fit", "ior"},
    {"presets", "uncertainty", "spectral"},
    {"report"},
    {"settings"},
    {"workflow"},
    {"batch"},
    {"cli", "fitter"},  # the command line and the package's face see everything
]


def _modules() -> dict[str, Path]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        parts = ["fitter", *p.relative_to(PACKAGE).with_suffix("").parts]
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _imports(mods: dict[str, Path]) -> dict[str, set[str]]:
    def known(name):
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name

    edges = {}
    for m, p in mods.items():
        pkg = m if p.name == "__init__.py" else m.rpartition(".")[0]
        out = set()
        for node in ast.walk(ast.parse(p.read_text(), str(p))):
            if isinstance(node, ast.Import):
                out |= {known(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                out |= {known(f"{base}.{a.name}") if f"{base}.{a.name}" in mods else known(base) for a in node.names}
        edges[m] = {t for t in out if t and t.startswith("fitter") and t != m}
    return edges


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return found


def _layer(module: str) -> int:
    top = module.split(".")[1] if "." in module else "fitter"
    return next(i for i, names in enumerate(LAYERS) if top in names)


def test_the_checks_find_a_cycle_and_an_upward_import():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _layer("fitter.fit.engine") > _layer("fitter.models.model") > _layer("fitter.runtime.cache")
    edges = _imports(_modules())  # the graph is read at all: a relative, a deferred and an absolute import
    assert "fitter.models.model" in edges["fitter.fit.engine"]
    assert "fitter.report.html" in edges["fitter"] and "fitter.runtime.x64" in edges["fitter.report"]


def test_no_module_imports_itself_back():
    assert _cycles(_imports(_modules())) == []


def test_every_import_goes_down_or_sideways_and_every_package_has_a_layer():
    mods = _modules()
    up = [(a, b) for a, targets in _imports(mods).items() for b in targets if _layer(b) > _layer(a)]
    assert up == []
    assert {m.split(".")[1] if "." in m else "fitter" for m in mods} <= set().union(*LAYERS)


def test_no_two_modules_share_a_name():
    stems = {}
    for m in _modules():  # packages too: a package and a module of one name read as one thing
        stems.setdefault(m.rpartition(".")[2], []).append(m)
    assert {s: ms for s, ms in stems.items() if len(ms) > 1} == {}
