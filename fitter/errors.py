"""User-facing errors.

Every error that bad input can cause is a :class:`FitterError`: the CLI prints its one-line
message and exits with code 2, never a traceback.  Messages name the file, and where it
applies the line and the field, so the user can go straight to the problem.
"""
from __future__ import annotations

import difflib
from collections.abc import Iterable


class FitterError(Exception):
    """An error caused by the user's input, reported as one line."""

    exit_code = 2


class InputError(FitterError):
    """A file that cannot be read as what it claims to be."""

    def __init__(self, path, message: str, *, line: int | None = None, field: str | None = None):
        self.path, self.line, self.field = str(path), line, field
        where = self.path
        if line is not None:
            where += f":{line}"
        if field is not None:
            where += f": field '{field}'"
        super().__init__(f"{where}: {message}")


class UnknownNameError(FitterError):
    """An unknown registry key; the message lists the known names and the nearest one."""

    def __init__(self, kind: str, name: str, known: Iterable[str]):
        known = sorted(known)
        close = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        super().__init__(f"unknown {kind} '{name}'{hint} (known: {', '.join(known)})")
        self.name, self.known, self.suggestion = name, known, (close[0] if close else None)


def suggest(name: str, known: Iterable[str]) -> str | None:
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.5)
    return close[0] if close else None
