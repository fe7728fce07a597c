"""The loader registry: one entry per format, dispatched by content, then by suffix."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..errors import FitterError, InputError
from ..runtime.registry import Registry


@dataclass(frozen=True)
class Format:
    name: str
    description: str
    suffixes: tuple[str, ...]
    read: Callable
    sniff: Callable[[bytes], bool] | None = None
    write: Callable | None = None
    kind: str = "measurement"  # or "optical-constants"
    options: tuple[str, ...] = ()  # option names the reader accepts (see `brdf-fit formats`)


FORMATS: Registry[Format] = Registry("format")


def register(fmt: Format) -> Format:
    FORMATS.register(fmt.name, fmt)
    return fmt


def check_file(path) -> Path:
    p = Path(path)
    if not p.exists():
        raise InputError(p, "no such file")
    if p.is_dir():
        raise InputError(p, "is a directory, not a measurement file")
    if p.stat().st_size == 0:
        raise InputError(p, "file is empty")
    return p


def detect(path) -> Format:
    """The format of ``path``: by its content where a format has a signature, else its suffix."""
    p = check_file(path)
    with open(p, "rb") as f:
        head = f.read(4096)
    for _, fmt in FORMATS.items():
        if fmt.sniff is not None and fmt.sniff(head):
            return fmt
    name = p.name.lower()
    best = None
    for _, fmt in FORMATS.items():
        for suf in fmt.suffixes:
            if name.endswith(suf) and (best is None or len(suf) > best[0]):
                best = (len(suf), fmt)
    if best is None:
        known = ", ".join(f"{f.name} ({' '.join(f.suffixes)})" for _, f in FORMATS.items())
        raise InputError(p, f"unknown file type '{p.suffix or p.name}'; known formats: {known}; "
                            "use --format to choose one")
    return best[1]


def read(path, format: str | None = None, options: dict | None = None):
    fmt = FORMATS[format] if format else detect(path)
    check_file(path)
    options = dict(options or {})
    unknown = set(options) - set(fmt.options)
    if unknown:
        raise FitterError(f"format '{fmt.name}' takes no option {', '.join(sorted(unknown))}"
                          f" (it takes: {', '.join(fmt.options) or 'none'})")
    obj = fmt.read(Path(path), **options)
    if hasattr(obj, "values") and hasattr(obj, "mask"):
        plausible_values(path, obj)
    return obj


MAX_BRDF = 1e10  # 1/sr: a mirror-like MERL peak is about 1e4; beyond this a table is not a BRDF


def plausible_values(path, m) -> None:
    """Refuse what no reflectance is, whatever the format: values beyond ``MAX_BRDF`` (a table of
    1e300 would make every metric infinite), and data with no positive valid value (all zero or
    all negative: nothing to fit).  Some negative values are legitimate noise and stay (``info``
    counts them)."""
    import numpy as np

    v = m.values[m.mask]
    if not v.size:
        return
    big = np.abs(v) > MAX_BRDF
    if big.any():
        i, c = np.argwhere(big)[0]
        row = int(np.flatnonzero(m.mask)[i])
        raise InputError(path, f"sample {row + 1}, channel {m.channels[c]}: {v[i, c]:g} is not a plausible BRDF "
                               f"value (|value| > {MAX_BRDF:g} 1/sr; is the file scaled?)")
    if not (v > 0).any():
        what = "zero" if not (v < 0).any() else "zero or negative"
        raise InputError(path, f"every valid value ({v.size:,} of them) is {what}: nothing to fit")
