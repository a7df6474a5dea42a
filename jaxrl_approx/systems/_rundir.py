r"""Run directories: where a run's trials and state live on disk.

Layout of ``run_dir``::

    run.lock                 who holds the folder (pid, host, since), under an flock; removed on release
    run.json                 what the run is (name, horizon, budget), with its checksum
    trials/000000.npz        xs, us and the policy's own arrays (policy_us)
    trials/shared/<sha>.npy  arrays that repeat between trials (SHARED_ARRAYS: a line search's nominal
                             states and gains, the one policy a model-free search perturbs), stored once,
                             named by the SHA-256 of the file
    trials/000000.json       index, iteration, alpha, cost, done_at, label, accepted, event (and, when
                             the problem's x0 was given, start_drift and drifted: optional, recomputed
                             from the stored xs on resume); the SHA-256 of the .npz, the names of its
                             shared arrays ("shared") and the record's own checksum
                             A *summarised* trial (a recorder with ``keep="accepted"``: the model-free
                             pilot's rejected perturbations) has a record and no .npz: "summarised",
                             the SHA-256 of its policy's controls ("policy_sha256") and of the arrays it
                             had ("npz_sha256")
    state/state.json         the learning solver's loop state after its last finished iteration,
                             the names and SHA-256 of its arrays, and its checksum
    state/<name>.<sha>.npz   arrays a solver keeps beside its state (the model plan behind pi_0)

Rules:

- One writer at a time: opening takes an exclusive ``fcntl.flock`` on
  ``run.lock`` and writes the holder into it; a second opener fails at once
  with a :class:`RunDirectoryError` that names the holder. The kernel drops the
  lock of a killed process, so a lock file whose holder is gone is taken over
  (:attr:`RunDirectory.stale_holder` says whose it was). The lock goes with
  :meth:`RunDirectory.close`, garbage collection or the end of the process, and
  ``run.lock`` with it (a finished run leaves none; a killed one leaves its holder).
- Every file is written atomically (:func:`jaxrl_approx.core._files.atomic_write_bytes`);
  a trial's JSON is written after its arrays and marks it as recorded. A
  solver's arrays are stored under their checksum and named by the state file
  written after them, so a kill between the two leaves the old pair intact.
  Temporary files a killed writer left behind are removed on opening.
- Opening checks that ``trials/`` and ``state/`` can be written, before anything is flown.
- Reading verifies: a record's checksum, the SHA-256 of its arrays (a shared array against its name), the keys
  and types of the record, the shapes of the arrays against the horizon. Any
  fault is a :class:`RunDirectoryError` that names the file (never a raw
  ``BadZipFile``, ``EOFError`` or ``KeyError``). The recorder then recomputes
  each trial's cost from its stored trajectory
  (:class:`~jaxrl_approx.TrialRecorder`).
"""

from __future__ import annotations

import datetime
import errno
import io
import json
import os
import socket
import weakref
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ..core._files import atomic_write_bytes, atomic_write_json, json_checksum, remove_orphans, sha256_hex

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

LOCK_NAME = "run.lock"
#: The trial arrays stored once per content under ``trials/shared/`` (module docstring).
SHARED_ARRAYS = ("policy_xs", "policy_K")
_SHA = frozenset("0123456789abcdef")
_UNREADABLE = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile)


class RunDirectoryError(ValueError):
    """A run directory that cannot be used (the message says why and what to do)."""


def npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # trials are mostly smooth float64 series: about 4x smaller
    return buf.getvalue()


def npy_bytes(array) -> bytes:
    """One array as ``.npy`` bytes: the same bytes for the same dtype, shape and values (its content address)."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise RunDirectoryError(f"{path} is unreadable ({e}); remove the folder or pick another.") from e


def _read_record(path: Path, what: str) -> dict:
    """A JSON object with a ``checksum`` of the rest, verified; the rest is returned."""
    rec = _read_json(path)
    if not isinstance(rec, dict):
        raise RunDirectoryError(f"{path} holds a JSON {type(rec).__name__}, not {what}; the file was replaced or "
                                "edited. Remove the folder or pick another.")
    rec = dict(rec)
    stored = rec.pop("checksum", None)
    if stored is None:
        raise RunDirectoryError(f"{path} has no checksum (written by an older version, or edited), so it cannot "
                                "be verified; start the run in a new folder.")
    if stored != json_checksum(rec):
        raise RunDirectoryError(f"{path} was changed after it was written (its checksum does not match); the run "
                                "cannot be trusted. Remove the folder or pick another.")
    return rec


def _write_record(path: Path, rec: dict) -> None:
    atomic_write_json(path, {**rec, "checksum": json_checksum(rec)})


def _load_npz(path: Path, sha256: str | None, named_by: Path) -> dict:
    """The arrays of ``path``, after checking its SHA-256 against the one ``named_by`` recorded."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise RunDirectoryError(f"{path} (named by {named_by}) is unreadable: {e.strerror or e}.") from e
    if sha256 is None or sha256_hex(data) != sha256:
        raise RunDirectoryError(f"{path} does not match the checksum recorded in {named_by}: it was truncated, "
                                "changed or replaced. Remove the folder or pick another.")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except _UNREADABLE as e:
        raise RunDirectoryError(f"{path} is unreadable: {type(e).__name__}: {e}") from e


# -- the lock --------------------------------------------------------------------------------------
def _holder_text(holder: dict | None) -> str:
    if not holder:
        return "another process (it left no details)"
    return (f"pid {holder.get('pid')} on {holder.get('host')} since {holder.get('since')}"
            f"{' (' + str(holder['name']) + ')' if holder.get('name') else ''}")


def _read_holder(fd: int) -> dict | None:
    try:
        text = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip()
        holder = json.loads(text) if text else None
    except (OSError, ValueError):
        return None
    return holder if isinstance(holder, dict) else None


def _pid_alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, TypeError, ValueError):
        return True
    return True


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``path`` still names the file open as ``fd`` (a releasing holder may have removed it)."""
    try:
        return os.path.samestat(os.fstat(fd), os.stat(path))
    except OSError:
        return False


def _release(fd: int, path: Path | None = None) -> None:
    """Remove the lock file (a clean release leaves none behind) while still holding it, drop the lock, close
    the descriptor. A waiting opener that locked the removed file sees that it is gone and opens it again."""
    try:
        if path is not None and _same_file(fd, path):
            os.unlink(path)
        else:
            os.ftruncate(fd, 0)
    except OSError:
        pass
    try:
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
    except OSError:
        pass
    try:
        os.close(fd)
    except OSError:
        pass


class _Lock:
    """An exclusive lock on a folder's ``run.lock``, released by :meth:`release`, GC or process exit."""

    def __init__(self, folder: Path, name: str):
        path = folder / LOCK_NAME
        for _ in range(100):  # a holder that releases removes the file: lock the file the path names now
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            except OSError as e:
                raise RunDirectoryError(f"cannot open the lock file {path}: {e.strerror or e}; is {folder} "
                                        "writable?") from e
            try:
                previous = self._take(fd, folder)
            except BaseException:
                os.close(fd)
                raise
            if _same_file(fd, path):
                break
            os.close(fd)
        else:
            raise RunDirectoryError(f"cannot lock {path}: it was removed and created again 100 times while locking.")
        try:
            me = {"pid": os.getpid(), "host": socket.gethostname(), "name": name,
                  "since": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(me) + "\n").encode(), 0)
            os.fsync(fd)
        except BaseException:
            os.close(fd)
            raise
        self.path, self.stale_holder = path, previous
        self._finalizer = weakref.finalize(self, _release, fd, path)

    @staticmethod
    def _take(fd: int, folder: Path) -> dict | None:
        """Lock ``fd`` or raise naming the holder; returns the details a dead holder left (a stale lock)."""
        holder = _read_holder(fd)
        try:
            if fcntl is None:
                raise OSError(errno.ENOSYS, "no fcntl")
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunDirectoryError(f"{folder} is in use by another run: {_holder_text(_read_holder(fd))}. Wait for "
                                    "it to finish (or stop it), or pick another folder.") from None
        except OSError as e:  # a file system without flock: judge by the recorded holder
            if e.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                raise RunDirectoryError(f"cannot lock {folder / LOCK_NAME}: {e.strerror or e}.") from e
            if holder and (holder.get("host") != socket.gethostname() or _pid_alive(holder.get("pid"))):
                raise RunDirectoryError(f"{folder} is in use by another run: {_holder_text(holder)} (this file "
                                        f"system has no locks; if that run is gone, delete {LOCK_NAME}).") from None
        return holder

    def release(self) -> None:
        self._finalizer()

    @property
    def held(self) -> bool:
        return self._finalizer.alive


def lock_folder(folder, name: str):
    """Hold ``folder`` exclusively (its ``run.lock``, as a :class:`RunDirectory` does) until the returned lock's
    ``release()``, garbage collection or the end of the process; the command holds its ``--out`` folder so.

    Raises:
        RunDirectoryError: another process holds it (the message names the holder: pid, host, since, name).
    """
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunDirectoryError(f"cannot create the folder {folder}: {e.strerror or e}.") from e
    return _Lock(folder, name)


# -- trial records ---------------------------------------------------------------------------------
_NUMBER = (int, float)
_TRIAL_TYPES = {"index": (int,), "iteration": (int,), "alpha": _NUMBER + (type(None),),
                "cost": _NUMBER + (type(None),), "done_at": (int, type(None)), "label": (str,), "accepted": (bool,),
                "event": (str, type(None))}


def _check_record(info: dict, index: int, path: Path) -> None:
    for key, types in _TRIAL_TYPES.items():
        if key not in info:
            raise RunDirectoryError(f"trial record {path} has no {key!r}; the file was edited or is not a trial.")
        value = info[key]
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise RunDirectoryError(f"trial record {path}: {key} = {value!r} has the wrong type.")
    if info["index"] != index:
        raise RunDirectoryError(f"trial record {path} says it is trial {info['index']}, not {index}.")


def _check_arrays(arrays: dict, horizon: int, path: Path) -> None:
    """Shapes of a trial's arrays against the horizon (and each other)."""
    for key in ("xs", "us"):
        if key not in arrays:
            raise RunDirectoryError(f"trial file {path} has no array {key!r}; it is not a trial's arrays.")
    xs, us = arrays["xs"], arrays["us"]
    ok = (xs.ndim == 2 and us.ndim == 2 and xs.shape[0] == horizon + 1 and us.shape[0] == horizon
          and all(np.issubdtype(a.dtype, np.floating) for a in arrays.values()))
    n, m = (xs.shape[-1], us.shape[-1]) if ok else (0, 0)
    expected = {"policy_us": (horizon, m), "policy_xs": (horizon + 1, n), "policy_K": (horizon, m, n),
                "rewards": (horizon,)}
    ok = ok and all(arrays[k].shape == shape for k, shape in expected.items() if k in arrays)
    if not ok:
        shapes = ", ".join(f"{k} {a.shape} {a.dtype}" for k, a in arrays.items())
        raise RunDirectoryError(f"trial file {path} holds arrays of the wrong shape or type for horizon {horizon} "
                                f"({shapes}); it belongs to another run or was edited.")


class RunDirectory:
    """One run's folder, held by this process: opened for a new run, or for ``resume`` of the run it holds.

    Args:
        path: the folder (created when missing).
        name: what the run is (``"learn"``, ``"oracle"``...), checked on resume.
        horizon: the real system's horizon, checked on resume and against every stored trial.
        budget: the trial budget, stored in ``run.json``.
        resume: continue the run the folder holds; without it, a folder that
            already holds trials is an error.

    Raises:
        RunDirectoryError: the folder is held by another run (the message names
            it), cannot be written, belongs to another run, or holds a file that
            fails its checks (the message names the file).
    """

    def __init__(self, path, name: str, horizon: int, budget: int, resume: bool):
        self.path = Path(path)
        self.name = name
        self.horizon = int(horizon)
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RunDirectoryError(f"cannot create the run directory {self.path}: {e.strerror or e}.") from e
        self._lock = _Lock(self.path, name)
        self._arrays: dict[str, dict] = {}
        self._sums: dict[int, str] = {}
        self._shared: dict[int, dict[str, str]] = {}  # trial -> {array name: SHA-256 of its shared file}
        self._blobs: dict[str, np.ndarray] = {}  # shared arrays written or read (verified), by SHA-256
        try:
            self._open(int(budget), resume)
        except BaseException:
            self._lock.release()
            raise

    @property
    def stale_holder(self) -> dict | None:
        """The holder a killed run left in the lock file (``pid``, ``host``, ``since``), or ``None``."""
        return self._lock.stale_holder

    def close(self) -> None:
        """Release the folder (idempotent)."""
        self._lock.release()

    @property
    def locked(self) -> bool:
        return self._lock.held

    def _open(self, budget: int, resume: bool) -> None:
        for folder in (self.path, self.trial_dir, self.shared_dir, self.state_dir):
            remove_orphans(folder)
        meta = {"name": self.name, "horizon": self.horizon}
        meta_path = self.path / "run.json"
        existing = sorted(self.trial_dir.glob("*.json")) if self.trial_dir.is_dir() else []
        if existing and not resume:
            raise RunDirectoryError(
                f"{self.path} already holds {len(existing)} recorded trials; pass resume=True to continue "
                "that run, or pick an empty folder.")
        if resume and (meta_path.exists() or existing):
            if not meta_path.exists():
                raise RunDirectoryError(f"{self.path} holds trials but no run.json; it cannot be resumed.")
            old = _read_record(meta_path, "a run description")
            if {k: old.get(k) for k in meta} != meta:
                raise RunDirectoryError(
                    f"{self.path} holds a run of {old.get('name')!r} with horizon {old.get('horizon')}, "
                    f"not {self.name!r} with horizon {self.horizon}; pick another folder.")
        if resume and len(existing) > budget:
            raise RunDirectoryError(
                f"{self.path} holds {len(existing)} recorded trials, more than the budget of {budget}: it was run "
                "with a larger budget. Resume with that budget (or more), or pick another folder.")
        self._check_writable()
        self.recorded: list[tuple[dict, dict]] = [self._read_trial(i, p) for i, p in enumerate(existing)]
        if not resume:
            self.clear_state()
        self._write(meta_path, {**meta, "budget": budget})

    def _write(self, path: Path, rec: dict) -> None:
        try:
            _write_record(path, rec)
        except OSError as e:
            raise RunDirectoryError(f"cannot write {path}: {e.strerror or e}.") from e

    def _check_writable(self) -> None:
        """Create ``trials/`` and ``state/`` and write a probe in each: refused before anything is flown."""
        for folder in (self.trial_dir, self.state_dir):
            probe = folder / ".write-probe"
            try:
                folder.mkdir(parents=True, exist_ok=True)
                atomic_write_bytes(probe, b"", make_parents=False)
                probe.unlink()
            except OSError as e:
                raise RunDirectoryError(f"cannot write to {folder} ({e.strerror or e}); nothing has been flown. "
                                        "Make it writable or pick another folder.") from e

    @property
    def trial_dir(self) -> Path:
        return self.path / "trials"

    def _read_trial(self, i: int, jpath: Path) -> tuple[dict, dict]:
        if jpath.stem != f"{i:06d}":
            raise RunDirectoryError(f"{self.trial_dir} is missing trial {i:06d}; the run cannot be resumed.")
        info = _read_record(jpath, "a trial record")
        _check_record(info, i, jpath)
        sha, shared = info.pop("npz_sha256", None), info.pop("shared", None) or {}
        if info.get("summarised"):  # a record without arrays; an .npz a kill left behind goes
            if not isinstance(info.get("policy_sha256"), (str, type(None))):
                raise RunDirectoryError(f"trial record {jpath}: policy_sha256 = {info['policy_sha256']!r} has the "
                                        "wrong type.")
            jpath.with_suffix(".npz").unlink(missing_ok=True)
            self._sums[i], self._shared[i] = sha, {}
            return info, {}
        arrays = _load_npz(jpath.with_suffix(".npz"), sha, jpath)
        if not isinstance(shared, dict) or any(k not in SHARED_ARRAYS or k in arrays for k in shared):
            raise RunDirectoryError(f"trial record {jpath} names shared arrays {shared!r} wrongly; it was edited.")
        arrays.update({k: self._read_blob(v, jpath) for k, v in shared.items()})
        _check_arrays(arrays, self.horizon, jpath.with_suffix(".npz"))
        self._sums[i], self._shared[i] = sha, shared
        return info, arrays

    @property
    def shared_dir(self) -> Path:
        return self.trial_dir / "shared"

    def _read_blob(self, sha, named_by: Path) -> np.ndarray:
        """A shared array, after checking the SHA-256 of its file against its name (once per process)."""
        if not isinstance(sha, str) or len(sha) != 64 or not set(sha) <= _SHA:
            raise RunDirectoryError(f"trial record {named_by} names a shared array {sha!r}, which is not a SHA-256; "
                                    "the file was edited.")
        if sha not in self._blobs:
            path = self.shared_dir / f"{sha}.npy"
            try:
                data = path.read_bytes()
            except OSError as e:
                raise RunDirectoryError(f"{path} (named by {named_by}) is unreadable: {e.strerror or e}.") from e
            if sha256_hex(data) != sha:
                raise RunDirectoryError(f"{path} does not match its name (the SHA-256 of its content): it was "
                                        "truncated, changed or replaced. Remove the folder or pick another.")
            try:
                self._blobs[sha] = np.load(io.BytesIO(data), allow_pickle=False)
            except _UNREADABLE as e:
                raise RunDirectoryError(f"{path} is unreadable: {type(e).__name__}: {e}") from e
        return self._blobs[sha]

    def _write_blob(self, array) -> str:
        """Store a shared array once (skipped when a verified copy is there); its SHA-256."""
        data = npy_bytes(array)
        sha = sha256_hex(data)
        if sha not in self._blobs:
            path = self.shared_dir / f"{sha}.npy"
            if not (path.is_file() and sha256_hex(path.read_bytes()) == sha):
                atomic_write_bytes(path, data)
            self._blobs[sha] = np.asarray(array)
        return sha

    def trial_record_path(self, index: int) -> Path:
        return self.trial_dir / f"{index:06d}.json"

    def write_trial(self, index: int, arrays: dict, summary: dict) -> None:
        """Write a trial: its shared arrays (once per content), its own arrays, then its record (with their
        SHA-256), which marks it recorded."""
        shared = {k: self._write_blob(arrays[k]) for k in SHARED_ARRAYS if k in arrays}
        data = npz_bytes(**{k: v for k, v in arrays.items() if k not in shared})
        atomic_write_bytes(self.trial_dir / f"{index:06d}.npz", data)
        self._sums[index], self._shared[index] = sha256_hex(data), shared
        self.write_summary(index, summary)

    def write_summary(self, index: int, summary: dict) -> None:
        """Rewrite a written trial's record (for example after it was accepted)."""
        shared = {"shared": self._shared[index]} if self._shared.get(index) else {}
        _write_record(self.trial_record_path(index), {**summary, "npz_sha256": self._sums[index], **shared})

    def summarise_trial(self, index: int, summary: dict, policy_sha256: str | None) -> None:
        """Keep only a written trial's record: it says it is ``summarised`` and names its policy's controls by
        their SHA-256 (what a replay checks); then its arrays go (a kill between the two leaves an .npz that the
        next opening removes). Shared arrays stay: other trials name them."""
        rec = {**summary, "summarised": True, "policy_sha256": policy_sha256, "npz_sha256": self._sums[index]}
        _write_record(self.trial_record_path(index), rec)
        self._shared[index] = {}
        (self.trial_dir / f"{index:06d}.npz").unlink(missing_ok=True)

    # -- a solver's state ----------------------------------------------------
    @property
    def state_dir(self) -> Path:
        return self.path / "state"

    def save_state(self, state: dict) -> None:
        """Write the loop state (plain JSON) after a finished iteration, naming the arrays saved so far."""
        path = self.state_dir / "state.json"
        _write_record(path, {"state": state, "arrays": dict(self._arrays)})
        keep = {entry["file"] for entry in self._arrays.values()}
        for p in self.state_dir.glob("*.npz"):
            if p.name not in keep:
                p.unlink(missing_ok=True)

    def _saved(self) -> dict | None:
        path = self.state_dir / "state.json"
        if not path.exists():
            return None
        rec = _read_record(path, "a saved solver state")
        if not isinstance(rec.get("state"), dict) or not isinstance(rec.get("arrays"), dict):
            raise RunDirectoryError(f"{path} does not hold a saved solver state; the file was edited.")
        return rec

    def load_state(self) -> dict | None:
        """The state saved last (verified against its checksum), or ``None``."""
        rec = self._saved()
        if rec is None:
            return None
        self._arrays = {k: v for k, v in rec["arrays"].items() if isinstance(v, dict)}
        return rec["state"]

    def save_arrays(self, name: str, arrays: dict) -> None:
        """Write arrays beside the state; the next :meth:`save_state` names them."""
        data = npz_bytes(**arrays)
        sha = sha256_hex(data)
        file = f"{name}.{sha[:16]}.npz"
        atomic_write_bytes(self.state_dir / file, data)
        self._arrays[name] = {"file": file, "sha256": sha}

    def load_arrays(self, name: str) -> dict | None:
        """The arrays the saved state names ``name`` (verified against their SHA-256), or ``None``."""
        rec = self._saved()
        entry = None if rec is None else rec["arrays"].get(name)
        if entry is None:
            return None
        state_path = self.state_dir / "state.json"
        if not isinstance(entry, dict) or not isinstance(entry.get("file"), str) or "/" in entry["file"]:
            raise RunDirectoryError(f"{state_path} names its arrays {name!r} wrongly; the file was edited.")
        return _load_npz(self.state_dir / entry["file"], entry.get("sha256"), state_path)

    def clear_state(self) -> None:
        self._arrays = {}
        if self.state_dir.is_dir():
            for p in (self.state_dir / "state.json", *self.state_dir.glob("*.npz")):
                p.unlink(missing_ok=True)
