"""Mitsuba's tensor file: the container of the RGL material database's ``.bsdf`` files.

Layout (Mitsuba 3's ``TensorFile`` and its Python reader ``mitsuba/python/tensor_io.py``; all
little-endian): the magic ``tensor_file\\0`` (12 bytes), the version ``1 0`` (two uint8), the field
count (uint32), then per field its name (uint16 length, UTF-8 bytes), ndim (uint16), dtype (uint8,
Mitsuba's ``Struct::Type``: 1 uint8 ... 10 float32, 11 float64), data offset (uint64) and shape
(ndim uint64); each field's data sits at its offset, C order.

The reader checks the whole header against the file's size before it allocates anything: a
field whose data runs past the end of the file, an unknown dtype or a header that ends early is
refused with the field's name.
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..runtime.atomic import atomic_path

MAGIC = b"tensor_file\0"
DTYPES = {1: "u1", 2: "i1", 3: "<u2", 4: "<i2", 5: "<u4", 6: "<i4", 7: "<u8", 8: "<i8",
          9: "<f2", 10: "<f4", 11: "<f8"}
CODES = {np.dtype(v).str: k for k, v in DTYPES.items()}
MAX_FIELDS = 1024  # the RGL files hold 10; a count beyond this is a damaged header
MAX_NDIM = 16


def sniff(head: bytes) -> bool:
    return head[:12] == MAGIC


class _Header:
    """A bounds-checked cursor over the header bytes."""

    def __init__(self, path: Path, data: bytes):
        self.path, self.data, self.at = path, data, 0

    def values(self, fmt: str, what: str, field: str | None = None) -> tuple:
        n = struct.calcsize(fmt)
        if self.at + n > len(self.data):
            raise InputError(self.path, f"truncated tensor file: the header ends inside {what}", field=field)
        out = struct.unpack_from(fmt, self.data, self.at)
        self.at += n
        return out

    def one(self, fmt: str, what: str, field: str | None = None) -> int:
        return int(self.values(fmt, what, field)[0])

    def name(self) -> str:
        n = self.one("<H", "a field name")
        raw = bytes(self.values(f"<{n}s", "a field name")[0])
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise InputError(self.path, f"damaged tensor file: field name {raw!r} is not UTF-8") from None


def read_header(path: Path) -> dict[str, tuple[np.dtype, tuple[int, ...], int]]:
    """``{name: (dtype, shape, offset)}`` of every field, each checked to lie inside the file."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(min(size, 1 << 20))
    if head[:12] != MAGIC:
        raise InputError(path, "not a tensor file (the .bsdf magic 'tensor_file' is missing)")
    h = _Header(path, head)
    h.at = 12
    version = h.values("<BB", "the version")
    if version != (1, 0):
        raise InputError(path, f"tensor file version {version[0]}.{version[1]}; only 1.0 is known")
    count = h.one("<I", "the field count")
    if count > MAX_FIELDS:
        raise InputError(path, f"damaged tensor file: {count} fields (at most {MAX_FIELDS} expected)")
    fields = {}
    for _ in range(count):
        name = h.name()
        ndim = h.one("<H", "its rank", name)
        code = h.one("<B", "its dtype", name)
        offset = h.one("<Q", "its offset", name)
        if code not in DTYPES or ndim > MAX_NDIM:
            raise InputError(path, f"unknown dtype code {code}" if code not in DTYPES else f"rank {ndim}",
                             field=name)
        shape = tuple(int(s) for s in h.values(f"<{ndim}Q", "its shape", name))
        dtype = np.dtype(DTYPES[code])
        nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if offset + nbytes > size:
            raise InputError(path, f"truncated tensor file: the data of shape {shape} ({nbytes:,} bytes at offset "
                                   f"{offset:,}) runs past the end of the file ({size:,} bytes)", field=name)
        fields[name] = (dtype, shape, int(offset))
    return fields


def read_fields(path: Path, names=None) -> dict[str, np.ndarray]:
    """The fields' data (all, or those named), after :func:`read_header` has checked them."""
    header = read_header(path)
    out = {}
    with open(path, "rb") as f:
        for name, (dtype, shape, offset) in header.items():
            if names is not None and name not in names:
                continue
            f.seek(offset)
            out[name] = np.fromfile(f, dtype=dtype, count=int(np.prod(shape))).reshape(shape)
    return out


def write_fields(path, fields: dict[str, np.ndarray | str], align: int = 8) -> Path:
    """Write ``fields`` (arrays, or str as UTF-8 bytes) as a tensor file, atomically."""
    arrays = {k: (np.frombuffer(v.encode("utf-8"), np.uint8) if isinstance(v, str) else np.ascontiguousarray(v))
              for k, v in fields.items()}
    for k, a in arrays.items():
        if a.dtype.newbyteorder("<").str not in CODES:
            raise ValueError(f"field '{k}': dtype {a.dtype} has no tensor file code")
    header_size = 12 + 2 + 4 + sum(2 + len(k.encode()) + 2 + 1 + 8 + 8 * a.ndim for k, a in arrays.items())
    head, body, at = bytearray(MAGIC + struct.pack("<BBI", 1, 0, len(arrays))), bytearray(), header_size
    for k, a in arrays.items():
        at = -(-at // align) * align
        label = k.encode()
        head += struct.pack("<H", len(label)) + label + struct.pack("<HBQ", a.ndim, CODES[a.dtype.newbyteorder("<").str],
                                                                     at)
        head += struct.pack(f"<{a.ndim}Q", *a.shape)
        body += b"\0" * (at - header_size - len(body)) + a.astype(a.dtype.newbyteorder("<")).tobytes()
        at += a.nbytes
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(bytes(head) + bytes(body))
    return path
