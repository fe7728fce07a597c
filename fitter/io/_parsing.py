"""What the text and image readers share: one number test, one separator sniffer, and one
division of ``BRDF x cos`` by its cosine (with the grazing samples it cannot divide masked)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

GRAZING_COS = 1e-3  # below this cosine a BRDF x cos sample cannot be divided back to a BRDF
HORIZON_COS = 1e-9  # at or below this cosine a direction is on the horizon: cos(90 deg) is 6e-17, not 0


def above_horizon(wi, wo):
    """True where both directions are above the horizon (theta < 90 deg by more than rounding)."""
    return (wi[..., 2] > HORIZON_COS) & (wo[..., 2] > HORIZON_COS)
SEPARATORS = ("\t", ";", ",")


def is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def check_number_text(path, line: str, lineno: int, cells=None, header=None) -> None:
    """Refuse number spellings that Python's ``float`` accepts and a data file never means: digit
    separators (``1_000``) and non-ASCII digits; named by line (and column, when known)."""
    from ..errors import InputError

    if "_" not in line and line.isascii():
        return
    bad = next((j for j, c in enumerate(cells or [line]) if "_" in c or not c.isascii()), 0)
    cell = (cells or [line])[bad].strip()
    raise InputError(path, f"'{cell}' is not a plain number (digit separators and non-ASCII digits are "
                           "not read)", line=lineno, field=header[bad] if header and bad < len(header) else None)


def sniff_separator(line: str) -> str | None:
    """The cell separator of a header or data line: tab, semicolon or comma (in that order of
    preference), else None (runs of spaces)."""
    for sep in SEPARATORS:
        if sep in line:
            return sep
    return None


def divide_cosine(values, cos, mask, sigma=None):
    """``(values / cos, sigma / cos, mask without grazing samples, number masked)`` for data stored
    as ``BRDF x cos``; samples with ``cos < GRAZING_COS`` are masked rather than divided."""
    cos = np.asarray(cos, float)
    grazing = cos < GRAZING_COS
    c = np.where(grazing, 1.0, cos)[:, None]
    values = np.asarray(values, float) / c
    sigma = None if sigma is None else np.asarray(sigma, float) / c
    return values, sigma, np.asarray(mask, bool) & ~grazing, int((grazing & np.asarray(mask, bool)).sum())


MAX_YAML_NODES = 200_000  # a refractiveindex.info file has a few dozen; a job file a few hundred


def safe_yaml(path, text: str | None = None):
    """``(data, node)`` of a YAML file read with the safe loader, after checking that expanding
    its aliases stays below ``MAX_YAML_NODES`` nodes (an alias bomb is a few lines that expand to
    billions); any problem is one :class:`InputError` line."""
    import yaml

    from ..errors import InputError

    if text is None:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except UnicodeDecodeError as e:
            raise InputError(path, f"not UTF-8 text (byte {e.start})") from None
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        raise InputError(path, f"invalid YAML: {getattr(e, 'problem', None) or e}",
                         line=mark.line + 1 if mark else None) from None
    if node is not None and _expanded_size(node, {}) > MAX_YAML_NODES:
        raise InputError(path, f"YAML expands to more than {MAX_YAML_NODES:,} nodes through its aliases; "
                               "refusing to build it")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:  # constructor errors (bad tags ...)
        mark = getattr(e, "problem_mark", None)
        raise InputError(path, f"invalid YAML: {getattr(e, 'problem', None) or e}",
                         line=mark.line + 1 if mark else None) from None
    return data, node


def _expanded_size(node, memo) -> int:
    """Nodes the node graph expands to (aliases counted at every use), memoised by node."""
    key = id(node)
    if key in memo:
        return memo[key]
    memo[key] = MAX_YAML_NODES + 1  # a cycle counts as too large
    children = []
    if isinstance(node.value, list):
        for item in node.value:
            children.extend(item if isinstance(item, tuple) else (item,))
    total = 1
    for c in children:
        total += _expanded_size(c, memo)
        if total > MAX_YAML_NODES:
            break
    memo[key] = total
    return total


def option_float(path, name: str, value) -> float:
    """A reader option or header attribute that must be a number, or one line naming it."""
    from ..errors import InputError

    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(path, f"option {name} must be a number, got '{value}'", field=name) from None
    if not np.isfinite(x):
        raise InputError(path, f"option {name} must be a finite number, got '{value}'", field=name)
    return x
