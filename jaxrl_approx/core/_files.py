"""Files written whole or not at all, and JSON that holds only finite numbers.

Every file the package writes (trials, run state, reports, control files)
goes through [`atomic_write_bytes`][jaxrl_approx.report.plotting.atomic_write_bytes]: a temporary file in the
destination folder, flushed and synced, then ``os.replace`` (and the folder synced). A
reader never sees half a file, and an interrupted write leaves the old file
(or none) behind, plus at most a temporary ``.<name>.<random>.tmp`` when the
process was killed mid-write, which ``remove_orphans`` clears. New files
are created ``0o666`` less the umask, like any other program's.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

TMP_SUFFIX = ".tmp"
# mkstemp's names: the prefix, 8 characters of [a-z0-9_], the suffix.
_ORPHAN = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")


def _umask() -> int:
    """The process's umask, read without changing it where ``/proc`` says it (else set and restored)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def new_file_mode(path: Path) -> int:
    """The mode a written file gets: the replaced file's, or ``0o666`` less the umask (``0o644`` usually)."""
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except OSError:
        return 0o666 & ~_umask()


def _sync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path, data: bytes, *, make_parents: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then rename).

    The file gets the mode of the file it replaces, or ``0o666`` less the umask
    (``mkstemp`` alone would leave ``0o600``). ``make_parents=False`` leaves a
    missing folder an error (``FileNotFoundError``).
    """
    path = Path(path)
    if make_parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    mode = new_file_mode(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _sync_folder(path.parent)
    return path


def remove_orphans(folder) -> list[Path]:
    """Delete the temporary files that [`atomic_write_bytes`][jaxrl_approx.report.plotting.atomic_write_bytes] left in
    ``folder`` when a process was killed mid-write (``.<name>.<random>.tmp``); only call it while no one else writes
    there. Returns what went."""
    folder = Path(folder)
    gone = []
    if not folder.is_dir():
        return gone
    for p in folder.iterdir():
        if _ORPHAN.match(p.name) and p.is_file():
            try:
                p.unlink()
                gone.append(p)
            except FileNotFoundError:
                pass
    return gone


def sha256_hex(data: bytes) -> str:
    """The SHA-256 digest of ``data`` as hex (the checksum of a stored file)."""
    return hashlib.sha256(data).hexdigest()


def json_checksum(obj: Any) -> str:
    """The SHA-256 of ``obj`` as canonical JSON (sorted keys, no spaces): the checksum of a record."""
    return sha256_hex(json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True).encode("utf-8"))


def atomic_write_text(path, text: str, *, make_parents: bool = True) -> Path:
    """[`atomic_write_bytes`][jaxrl_approx.report.plotting.atomic_write_bytes] of UTF-8 text."""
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
