"""Reading an observed history (for `dtrt predict`): CSV with x, y, z columns, or NPZ with `positions`.

CSV: a header row naming the columns (``x,y,z`` required; any others, e.g. ``fx,fy,fz``, are returned as
extra channels in file order when asked for), one row per sample at the model's rate, metres. NPZ: an array
``positions`` (T, 3) (or ``ee_pos``), and optionally ``extra`` (T, E). Nothing is unpickled.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def read_history(
    path: str | os.PathLike, extra_columns: tuple[str, ...] = ()
) -> tuple[np.ndarray, np.ndarray | None]:
    """(positions (T, 3) float32, extra (T, E) float32 or None) from a CSV or NPZ file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such history file")
    if path.suffix.lower() == ".npz":
        with np.load(path, allow_pickle=False) as z:
            key = "positions" if "positions" in z.files else "ee_pos" if "ee_pos" in z.files else None
            if key is None:
                raise ValueError(f"{path}: needs an array 'positions' (T, 3); has {z.files}")
            pos = z[key]
            extra = z["extra"] if "extra" in z.files else None
    elif path.suffix.lower() == ".csv":
        with open(path) as f:
            header = [h.strip() for h in f.readline().split(",")]
        missing = [c for c in ("x", "y", "z", *extra_columns) if c not in header]
        if missing:
            raise ValueError(f"{path}: missing column(s) {missing} in the header {header}")
        try:
            table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        except ValueError as e:
            raise ValueError(f"{path}: unreadable CSV ({e})") from e
        if table.shape[1] != len(header):
            raise ValueError(f"{path}: {table.shape[1]} values per row but {len(header)} header columns")
        pos = table[:, [header.index(c) for c in ("x", "y", "z")]]
        extra = table[:, [header.index(c) for c in extra_columns]] if extra_columns else None
    else:
        raise ValueError(f"{path}: history must be a .csv or .npz file")
    pos = np.asarray(pos, np.float32)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"{path}: positions must have shape (T, 3), got {pos.shape}")
    if not np.isfinite(pos).all():
        raise ValueError(
            f"{path}: positions contain NaN/inf at sample {int(np.argmax(~np.isfinite(pos).all(1)))}"
        )
    return pos, (None if extra is None else np.asarray(extra, np.float32))
