"""Validation of data files, field by field: the one layer every reader uses (Traj100k-style sets, pHRC
recordings, histories for ``dtrt predict``).

Every refusal is a ``ValueError`` whose message is one line naming the file (or ``source``), the field and
the offending shape, dtype or value: ``"<source>: field '<name>': <problem>"``. NPZ files are opened with
``allow_pickle=False`` and read completely inside :func:`read_npz`, so a truncated member fails there.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")


def fail(source: str, name: str, problem: str):
    """Raise the layer's ``ValueError`` for field ``name`` of ``source``."""
    raise ValueError(f"{source}: field {name!r}: {problem}")


def input_file(path: str | os.PathLike, what: str = "file") -> Path:
    """``path`` as a Path if it is an existing regular file (or a link to one); else FileNotFoundError /
    ValueError naming it. A named pipe, socket or device is refused without opening it (reading one would
    block or never end)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such {what}")
    if path.is_dir():
        raise ValueError(f"{path}: is a directory, not a {what}")
    if not path.is_file():
        kind = (
            "a named pipe (FIFO)"
            if path.is_fifo()
            else "a socket"
            if path.is_socket()
            else "a device"
            if path.is_char_device() or path.is_block_device()
            else "not a regular file"
        )
        raise ValueError(f"{path}: is {kind}, not a regular {what}")
    return path


def read_npz(path: str | os.PathLike, what: str = "data file") -> dict[str, np.ndarray]:
    """Every array of an NPZ file, loaded without pickle. Not a zip, object (pickled) arrays, truncated or
    corrupt members: a ``ValueError`` naming the file."""
    path = input_file(path, what)
    with open(path, "rb") as f:
        head = f.read(4)
    if head not in _ZIP_MAGIC:
        pickled = head[:1] == b"\x80"
        hint = " (a Python pickle: import an original Traj100k file with `dtrt data import-traj100k`)"
        raise ValueError(f"{path}: not an NPZ file{hint if pickled else ''}")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except ValueError as e:
        if "allow_pickle" in str(e) or "Object arrays" in str(e):
            raise ValueError(
                f"{path}: contains object arrays (pickled data); refusing to load them without pickle"
            ) from e
        raise ValueError(f"{path}: unreadable NPZ file ({_first_line(e)})") from e
    except (OSError, EOFError, zipfile.BadZipFile, KeyError, zlib.error) as e:
        raise ValueError(
            f"{path}: unreadable or truncated NPZ file ({type(e).__name__}: {_first_line(e)})"
        ) from e


def _first_line(e: BaseException) -> str:
    return (str(e).strip().splitlines() or [""])[0][:200]


def array(source: str, name: str, a, shape: tuple, kind: str = "float", finite: bool = True) -> np.ndarray:
    """Check ``a`` against ``shape`` (None entries: any size) and ``kind`` ("float": numbers, finite unless
    ``finite=False``; "int": integers or booleans; "bool": booleans or integers). Returns ``np.asarray(a)``."""
    a = np.asarray(a)
    if a.dtype == object:
        fail(source, name, "object arrays are not allowed")
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape, strict=True)):
        want = tuple("N" if s is None else s for s in shape)
        fail(source, name, f"expected shape {want if None in shape else tuple(shape)}, got {a.shape}")
    if kind == "float":
        problem = number_problem(a)
        if problem:
            fail(source, name, problem)
        if finite and a.size and not np.isfinite(a).all():
            idx = np.argwhere(~np.isfinite(a))[0].tolist()
            fail(source, name, f"non-finite value at index {idx}")
    elif kind == "int" and not (np.issubdtype(a.dtype, np.integer) or a.dtype == bool):
        fail(source, name, f"expected integers, got dtype {a.dtype}")
    elif kind == "bool" and not (a.dtype == bool or np.issubdtype(a.dtype, np.integer)):
        fail(source, name, f"expected booleans, got dtype {a.dtype}")
    return a


def number_problem(a: np.ndarray) -> str | None:
    """Why ``a`` is not an array of real numbers (floats or integers), or None. Complex values are refused,
    not cast: casting to float would drop the imaginary part silently."""
    if a.dtype == object:
        return "object arrays are not allowed"
    if np.issubdtype(a.dtype, np.complexfloating):
        return f"expected real numbers, got complex dtype {a.dtype} (casting would drop the imaginary part)"
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        return f"expected numbers, got dtype {a.dtype}"
    return None


def as_integer(a) -> int | None:
    """``a`` as an int if it is a scalar integer or an integral float (20.0); None for 20.5, NaN, arrays,
    strings, booleans."""
    v = np.asarray(a)
    if v.shape != () or v.dtype == bool:
        return None
    if np.issubdtype(v.dtype, np.integer):
        return int(v)
    if np.issubdtype(v.dtype, np.floating) and np.isfinite(v) and float(v).is_integer():
        return int(v)
    return None


def integer(source: str, name: str, a, minimum: int | None = None, unit: str = "") -> int:
    """A scalar integer field (:func:`as_integer`), at least ``minimum``."""
    value = as_integer(a)
    if value is None or (minimum is not None and value < minimum):
        v = np.asarray(a)
        what = (
            "a positive integer" if minimum == 1 else f"an integer >= {minimum}" if minimum else "an integer"
        )
        shown = f"a {v.shape} array" if v.shape != () else f"{v.item()!r}"
        fail(source, name, f"must be {what}{f' ({unit})' if unit else ''}, got {shown} (dtype {v.dtype})")
    return value


def counts(source: str, name: str, a, minimum: int = 1) -> np.ndarray:
    """A 1-D array of integer counts (e.g. ``lengths``: samples per trajectory), each >= ``minimum``."""
    a = np.asarray(a)
    if a.ndim != 1 or a.size == 0:
        fail(source, name, f"expected a non-empty 1-D array of counts, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.integer):
        fail(source, name, f"expected integer counts, got dtype {a.dtype}")
    if (a < minimum).any():
        i = int(np.argmax(a < minimum))
        fail(source, name, f"every entry must be >= {minimum}, got {int(a[i])} at index {i}")
    return a.astype(np.int64)


def text(source: str, name: str, a) -> str:
    """A scalar string field."""
    v = np.asarray(a)
    if v.shape != () or v.dtype.kind not in "US":
        fail(source, name, f"expected a string, got dtype {v.dtype} shape {v.shape}")
    return str(v)
