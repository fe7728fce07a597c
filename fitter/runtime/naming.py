"""Safe output names: whatever a user or a file calls a material, outputs stay in their folder."""
from __future__ import annotations

import re
from pathlib import Path

from ..errors import FitterError

_BAD = re.compile(r"[^A-Za-z0-9._-]+")
_IDENT = re.compile(r"[^A-Za-z0-9_]+")


def identifier(name: str, prefix: str = "fitter_", max_len: int = 64) -> str:
    """A shader/identifier-safe name: ``[A-Za-z_][A-Za-z0-9_]*``, at most ``max_len`` long.  The
    presets' files are named by it, so two names with one identifier (``a-b``, ``a_b``) would
    write one preset file: a batch refuses such a pair (:func:`fitter.batch.tasks.plan`)."""
    s = _IDENT.sub("_", str(name)).strip("_") or "material"
    return (prefix + s)[:max_len]


def safe_name(name: str, fallback: str = "fit", max_len: int = 100) -> str:
    """A file-name stem with only ``[A-Za-z0-9._-]``, no leading dot, at most ``max_len`` long."""
    s = _BAD.sub("_", str(name)).strip("._") or fallback
    s = re.sub(r"\.{2,}", ".", s)
    return s[:max_len]


def confined(directory, filename: str) -> Path:
    """``directory / filename``, refusing anything that would land outside ``directory``."""
    base = Path(directory).resolve()
    target = (base / filename).resolve()
    if target.parent != base:
        raise FitterError(f"output name '{filename}' would write outside {base}")
    return target


def inside(directory, path) -> Path | None:
    """``path`` resolved, when it names a regular file inside ``directory`` (links resolved first);
    else None.  For paths read back from a file a user or another program may have edited (a
    batch manifest's thumbnail): only the run's own outputs are used."""
    try:
        base = Path(directory).resolve()
        target = (base / path).resolve()  # a relative path is relative to the folder
    except (OSError, RuntimeError, ValueError, TypeError):
        return None
    return target if target.is_relative_to(base) and target.is_file() else None


def writable_folder(directory, option: str = "--out") -> Path:
    """``directory``, created if need be, after checking that files can be written there: asked
    before any work, so a fit is never computed only to fail at its last step."""
    import os
    import tempfile

    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise FitterError(f"{option} {d}: is a file, not a folder")
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=d):
            pass
    except OSError as e:
        raise FitterError(f"{option} {d}: cannot write there ({e.strerror or e})") from None
    if not os.access(d, os.W_OK | os.X_OK):
        raise FitterError(f"{option} {d}: cannot write there (permission denied)")
    return d


def stem_of(path) -> str:
    name = Path(path).name
    for suf in (".binary.gz", ".fit.json"):
        if name.endswith(suf):
            return name[: -len(suf)]
    return Path(name).stem
