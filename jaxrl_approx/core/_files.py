"""Files written whole or not at all, and JSON that holds only finite numbers.

Every file the package writes (trials, run state, reports, control files)
goes through :func:`atomic_write_bytes`: a temporary file in the destination
folder, flushed and synced, then ``os.replace``. A reader never sees half a
file, and an interrupted write leaves the old file (or none) behind.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def atomic_write_bytes(path, data: bytes, *, make_parents: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then rename).

    ``make_parents=False`` leaves a missing folder an error (``FileNotFoundError``).
    """
    path = Path(path)
    if make_parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path, text: str, *, make_parents: bool = True) -> Path:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"), make_parents=make_parents)


def json_value(v: Any) -> Any:
    """A JSON-safe scalar: NumPy scalars become Python ones, non-finite floats become ``None``."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    return v


def json_float(v) -> float | None:
    """``float(v)``, or ``None`` when it is not finite (JSON has no inf or NaN)."""
    v = float(v)
    return v if np.isfinite(v) else None


def atomic_write_json(path, obj: Any) -> Path:
    """Write ``obj`` as indented, key-sorted JSON, atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def fingerprint(*trees) -> str:
    """A short, process-independent digest of pytrees: the values of their array leaves, the names of
    their callables and the reprs of their other leaves (for telling one run's setup from another's)."""
    import hashlib

    import jax

    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(trees):
        if hasattr(leaf, "shape") and hasattr(leaf, "dtype"):
            a = np.asarray(leaf)
            h.update(f"{a.shape}{a.dtype}".encode())
            h.update(np.ascontiguousarray(a).tobytes())
        elif callable(leaf):
            h.update(f"{getattr(leaf, '__module__', '')}.{getattr(leaf, '__qualname__', type(leaf).__name__)}".encode())
        else:
            h.update(repr(leaf).encode())
    return h.hexdigest()[:32]
