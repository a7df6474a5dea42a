r"""Run directories: where a run's trials and state live on disk.

Layout of ``run_dir``::

    run.json                 what the run is (name, horizon, budget)
    trials/000000.npz        xs, us and the policy's arrays (policy_us, policy_xs, policy_K)
    trials/000000.json       index, iteration, alpha, cost, done_at, label, accepted
    state/state.json         the learning solver's loop state after its last finished iteration
    state/<name>.npz         arrays a solver keeps beside its state (the model plan behind pi_0)

Every file is written atomically (:func:`jaxrl_approx.core.atomic_write_bytes`);
a trial's JSON is written after its arrays and marks it as recorded.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from ..core import atomic_write_bytes, atomic_write_json


class RunDirectoryError(ValueError):
    """A run directory that cannot be used (the message says why and what to do)."""


def npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise RunDirectoryError(f"{path} is unreadable ({e}); remove the folder or pick another.") from e


class RunDirectory:
    """One run's folder: opened for a new run, or for ``resume`` of the run it holds.

    Args:
        path: the folder (created when missing).
        name: what the run is (``"learn"``, ``"oracle"``...), checked on resume.
        horizon: the real system's horizon, checked on resume.
        budget: the trial budget, stored in ``run.json``.
        resume: continue the run the folder holds; without it, a folder that
            already holds trials is an error.
    """

    def __init__(self, path, name: str, horizon: int, budget: int, resume: bool):
        self.path = Path(path)
        self.name = name
        meta = {"name": name, "horizon": int(horizon)}
        meta_path = self.path / "run.json"
        existing = sorted(self.trial_dir.glob("*.json")) if self.trial_dir.is_dir() else []
        if meta_path.exists():
            old = _read_json(meta_path)
            if resume and {k: old.get(k) for k in meta} != meta:
                raise RunDirectoryError(
                    f"{self.path} holds a run of {old.get('name')!r} with horizon {old.get('horizon')}, "
                    f"not {name!r} with horizon {horizon}; pick another folder."
                )
        if existing and not resume:
            raise RunDirectoryError(
                f"{self.path} already holds {len(existing)} recorded trials; pass resume=True to continue "
                "that run, or pick an empty folder."
            )
        self.recorded: list[tuple[dict, dict]] = [self._read_trial(i, p) for i, p in enumerate(existing)]
        if not resume:
            self.clear_state()
        atomic_write_json(meta_path, {**meta, "budget": int(budget)})

    @property
    def trial_dir(self) -> Path:
        return self.path / "trials"

    def _read_trial(self, i: int, jpath: Path) -> tuple[dict, dict]:
        if jpath.stem != f"{i:06d}":
            raise RunDirectoryError(f"{self.trial_dir} is missing trial {i:06d}; the run cannot be resumed.")
        info = _read_json(jpath)
        try:
            with np.load(jpath.with_suffix(".npz")) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError) as e:
            raise RunDirectoryError(f"trial file {jpath.with_suffix('.npz')} is unreadable: {e}") from e
        return info, arrays

    def write_trial(self, index: int, arrays: dict, summary: dict) -> None:
        stem = self.trial_dir / f"{index:06d}"
        atomic_write_bytes(stem.with_suffix(".npz"), npz_bytes(**arrays))
        atomic_write_json(stem.with_suffix(".json"), summary)

    def write_summary(self, index: int, summary: dict) -> None:
        atomic_write_json(self.trial_dir / f"{index:06d}.json", summary)

    # -- a solver's state ----------------------------------------------------
    @property
    def state_dir(self) -> Path:
        return self.path / "state"

    def save_state(self, state: dict) -> None:
        """Write the loop state (plain JSON) after a finished iteration."""
        atomic_write_json(self.state_dir / "state.json", state)

    def load_state(self) -> dict | None:
        path = self.state_dir / "state.json"
        return _read_json(path) if path.exists() else None

    def save_arrays(self, name: str, arrays: dict) -> None:
        atomic_write_bytes(self.state_dir / f"{name}.npz", npz_bytes(**arrays))

    def load_arrays(self, name: str) -> dict | None:
        path = self.state_dir / f"{name}.npz"
        if not path.exists():
            return None
        try:
            with np.load(path) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError) as e:
            raise RunDirectoryError(f"{path} is unreadable: {e}") from e

    def clear_state(self) -> None:
        if self.state_dir.is_dir():
            for p in (self.state_dir / "state.json", *self.state_dir.glob("*.npz")):
                if p.exists():
                    p.unlink()
