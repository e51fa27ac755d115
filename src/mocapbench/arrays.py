"""Reading ``.npy`` and ``.npz`` files that come from elsewhere (predictions to score, masks
to draw), safely: never unpickled, and every header checked before any memory is taken.

A ``.npy`` is accepted when its magic and header parse, its dtype is a plain one of the
kinds asked for (``"f"`` real floating, ``"iu"`` integer, ``"b"`` boolean, ``"U"`` text;
never structured or object), and its shape times the item size is exactly what the file
holds after the header, and at most :data:`MAX_ARRAY_BYTES`. Only then is the array
allocated and read, so a 128-byte file claiming 45 TiB costs nothing. An ``.npz`` is read
member by member the same way. Every failure is an :class:`InputError` naming the file.

Positions go out through :func:`npy_bytes` and :func:`csv_text` (the payloads of
``mocapbench convert`` and ``denoise --positions``).
"""

from __future__ import annotations

import io
import math
import os
import zipfile
import zlib
from pathlib import Path
from typing import Dict

import numpy as np
from numpy.lib import format as npformat

from mocapbench.errors import InputError

__all__ = ["MAX_ARRAY_BYTES", "read_npy_stream", "load_npy", "read_npz_arrays", "npy_bytes", "csv_text"]

#: The largest array read (a float64 (T, J, 3) clip of 1 M frames x 100 joints is 2.4 GB); a
#: header claiming more is refused before any memory is taken.
MAX_ARRAY_BYTES = 4 << 30
_KIND_NAMES = {"f": "real floating", "i": "integer", "u": "integer", "b": "boolean", "U": "text"}
_ZIP_MAGIC = b"PK\x03\x04"
_READ_CHUNK = 1 << 20
_STREAM_ERRORS = (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error)


def read_npy_stream(fh, size: int, kinds: str, path, what: str) -> np.ndarray:
    """One ``.npy`` array from an open binary stream of ``size`` bytes: magic, header, a
    plain dtype of one of ``kinds``, and a data size that the stream really holds, all
    checked before the data is read."""
    if size == 0:
        raise InputError(f"{what} is empty (0 bytes), not a .npy array", path=path)
    start = fh.read(len(_ZIP_MAGIC))
    if start == _ZIP_MAGIC:
        raise InputError(f"{what} is a zip archive (an .npz?), not a .npy array", path=path)
    try:
        fh.seek(0)
        version = npformat.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = npformat.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, fortran, dtype = npformat.read_array_header_2_0(fh)
        else:
            raise ValueError(f"unsupported .npy format version {version[0]}.{version[1]}")
        offset = fh.tell()
    except Exception as exc:  # noqa: BLE001 - numpy parses the header with ast and tokenize: any of their errors
        raise InputError(f"{what} is not a readable .npy array ({type(exc).__name__}: {_one_line(exc)})",
                         path=path) from None
    if dtype.fields is not None or dtype.subdtype is not None or dtype.hasobject:
        raise InputError(f"{what} has the structured dtype {dtype}; a plain numeric array is needed", path=path)
    if dtype.kind not in kinds or dtype.itemsize == 0:
        wanted = " or ".join(sorted({_KIND_NAMES[k] for k in kinds}))
        raise InputError(f"{what} has dtype {dtype} ({dtype.kind!r}); {wanted} values are needed", path=path)
    if any(int(n) < 0 for n in shape):
        raise InputError(f"{what} claims the negative shape {shape}", path=path)
    nbytes = math.prod(int(n) for n in shape) * dtype.itemsize
    if nbytes > MAX_ARRAY_BYTES:
        raise InputError(f"{what} claims shape {shape} of {dtype} = {nbytes:,} bytes, above the "
                         f"{MAX_ARRAY_BYTES:,}-byte limit of one array; refused before reading", path=path)
    if nbytes != size - offset:
        raise InputError(f"{what} claims shape {shape} of {dtype} = {nbytes:,} bytes of data, but "
                         f"{max(size - offset, 0):,} follow its header (truncated or damaged)", path=path)
    # The size is now known to be backed by the file: read straight into the array.
    out = np.empty(shape, dtype=dtype, order="F" if fortran else "C")
    view = memoryview(out.reshape(-1, order="A").view(np.uint8))
    got = 0
    try:
        while got < nbytes:
            n = fh.readinto(view[got:got + _READ_CHUNK])  # bounded: a zip stream slows on huge reads
            if not n:
                break
            got += n
    except _STREAM_ERRORS as exc:
        raise InputError(f"{what} cannot be read ({_one_line(exc)})", path=path) from None
    if got != nbytes:
        raise InputError(f"{what} ends after {got:,} of {nbytes:,} data bytes (truncated)", path=path)
    return out


def load_npy(path, kinds: str = "f") -> np.ndarray:
    """A ``.npy`` array, checked before allocation (see :func:`read_npy_stream`)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            return read_npy_stream(fh, os.fstat(fh.fileno()).st_size, kinds, path, "the file")
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", path=path) from None


def read_npz_arrays(path, fields: Dict[str, str]) -> Dict[str, np.ndarray]:
    """The arrays named in ``fields`` ({name: dtype kinds}) of an ``.npz``; others are skipped."""
    path = Path(path)
    data: Dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                name = info.filename[:-4] if info.filename.endswith(".npy") else None
                if name not in fields:
                    continue
                with zf.open(info) as fh:
                    data[name] = read_npy_stream(fh, info.file_size, fields[name], path, f"array {name!r}")
    except InputError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, RuntimeError,
            *_STREAM_ERRORS) as exc:
        raise InputError(f"not a readable .npz ({type(exc).__name__}: {_one_line(exc)})", path=path) from None
    return data


def _one_line(exc: BaseException, limit: int = 200) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[:limit] + "..."


def csv_text(positions: np.ndarray, names) -> str:
    """CSV text of (T, J, 3) positions: a header row naming every joint's x, y and z
    (``Hips_x,Hips_y,Hips_z,...``), then one row per frame (10 significant digits)."""
    T, J, _ = positions.shape
    header = ",".join(f"{n}_{a}" for n in names for a in "xyz") + "\n"
    if T == 0:
        return header
    row = ",".join(["%.10g"] * (3 * J)) + "\n"
    return header + (row * T) % tuple(positions.reshape(-1).tolist())


def npy_bytes(positions: np.ndarray) -> bytes:
    """The ``.npy`` bytes of ``positions`` as a contiguous float64 array (no pickle)."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(positions, dtype=np.float64), allow_pickle=False)
    return buf.getvalue()
