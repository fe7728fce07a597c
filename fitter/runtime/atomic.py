"""Atomic file writes: a result is either absent or complete, never partial; and a file's hash."""
from __future__ import annotations

import contextlib
import hashlib
import os
import re
import socket
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path, suffix: str = ""):
    """Yield a temporary path beside ``path``; on success fsync it and rename it into place.

    The temporary name starts with ``.`` and ends with ``.tmp`` so that it never looks like a
    result, and names its writer (``~HOST-PID~``) so that a cleanup removes only the temporaries
    of writers that are gone (:func:`stale`).  On error the temporary file is removed and ``path``
    is untouched.
    """
    path = Path(path)
    if path.is_dir():
        from ..errors import FitterError

        raise FitterError(f"{path} is a folder: give the name of a file to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    # the name's first 100 characters: a valid 250-character name must not make a temporary
    # name beyond the filesystem's 255 (NAME_MAX)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:100]}.~{owner()}~", suffix=f"{suffix}.tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a result gets what any new file would
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        with contextlib.suppress(OSError):
            dfd = os.open(path.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def owner() -> str:
    """This writer, as temporary names carry it: ``HOST-PID`` (host without ``~`` or ``/``)."""
    host = socket.gethostname().replace("~", "_").replace("/", "_") or "localhost"
    return f"{host}-{os.getpid()}"


_OWNER = re.compile(r"~([^~/]+)-(\d+)~")
FOREIGN_AGE = 24 * 3600.0  # seconds after which another host's temporary counts as abandoned


def stale(tmp: Path, now: float | None = None) -> bool:
    """Whether the temporary ``tmp`` was left by a writer that is gone: a process of this host that
    no longer runs, another host's file older than a day, or an unnamed (older fitter's) one older
    than an hour.  A live writer's file is never stale, so two runs cannot delete each other's."""
    import time

    now = time.time() if now is None else now
    try:
        age = now - tmp.stat().st_mtime
    except OSError:
        return False
    m = _OWNER.search(tmp.name)
    if m is None:
        return age > 3600.0
    host, pid = m.group(1), int(m.group(2))
    if host != owner().rsplit("-", 1)[0]:
        return age > FOREIGN_AGE
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # another user's live process
        return False
    return False


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_bytes(path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def file_sha256(path, chunk: int = 1 << 22) -> str:
    """The file's sha256, as ``sha256sum`` prints it (read in blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()
