"""What the text and image readers share: one number test, one separator sniffer, and one
division of ``BRDF x cos`` by its cosine (with the grazing samples it cannot divide masked)."""
from __future__ import annotations

import numpy as np

GRAZING_COS = 1e-3  # below this cosine a BRDF x cos sample cannot be divided back to a BRDF
SEPARATORS = ("\t", ";", ",")


def is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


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
