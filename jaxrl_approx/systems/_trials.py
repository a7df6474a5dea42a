r"""Trial accounting: the one place where real trials are run, counted and stored.

A *real trial* is one rollout on the real system. :class:`TrialRecorder` is
the only path to a real system in this package: the learning loop and every
baseline ask it to run policies, it refuses to exceed the budget, computes
each trial's real cost, and (with a run directory) writes each trial to disk
as soon as it happens.

On disk (``run_dir``)::

    run.json                 what the run is (method, horizon, budget)
    trials/000000.npz        xs, us, policy_us, policy_xs, policy_K   (arrays)
    trials/000000.json       index, iteration, alpha, cost, done_at, label

Both files are written atomically (a temporary file, then ``os.replace``);
the JSON is written last and marks the trial as recorded. With
``resume=True`` the recorded trials are replayed instead of run again: a
deterministic caller (the learning loop) asks for the same policies in the
same order, gets the recorded outcomes back, and continues from where the
run stopped; a policy that does not match the record is an error.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..core._files import atomic_write_bytes, atomic_write_json, json_float
from ..core._rollout import Policy, Trajectory
from ._systems import AbstractRealSystem, Outcome


class BudgetExhausted(RuntimeError):
    """Raised when a caller asks for a trial beyond the budget."""


class RunDirectoryError(ValueError):
    """A run directory that cannot be used (the message says why and what to do)."""


@dataclasses.dataclass
class Trial:
    """One real trial.

    Attributes:
        index: position in the run (0 is the first trial).
        iteration: the learning iteration that asked for it.
        alpha: the line-search step size (NaN where there is none).
        cost: real cost of the recorded trajectory.
        xs, us: recorded states ``(H+1, n)`` and executed controls ``(H, m)``.
        done_at: step at which the trial ended early, or ``None``.
        policy: the policy that was run.
        label: what the trial was for (``"pi0"``, ``"line_search"``, ...).
        accepted: whether the caller kept its policy as the new incumbent.
    """

    index: int
    iteration: int
    alpha: float
    cost: float
    xs: np.ndarray
    us: np.ndarray
    done_at: int | None
    policy: Policy
    label: str = ""
    accepted: bool = False

    @property
    def trajectory(self) -> Trajectory:
        return Trajectory(xs=self.xs, us=self.us)

    def summary(self) -> dict:
        return {"index": self.index, "iteration": self.iteration, "alpha": json_float(self.alpha),
                "cost": json_float(self.cost), "done_at": self.done_at, "label": self.label,
                "accepted": self.accepted}


def _npz_bytes(**arrays) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _default_progress() -> bool:
    return bool(getattr(sys.stderr, "isatty", lambda: False)()) or "ipykernel" in sys.modules


class TrialRecorder:
    """Runs policies on a real system within a budget, and records every trial.

    Args:
        system: the real system.
        cost: ``cost(xs, us) -> float``, the real cost of a recorded trajectory.
        budget: the most trials this recorder will run (> 0).
        run_dir: folder to write trials to as they happen (``None``: memory only).
        resume: reuse the trials already in ``run_dir`` instead of running them again.
        name: what the run is, stored in ``run.json`` and checked on resume.
        progress: show a progress bar over trials (default: when interactive).
    """

    def __init__(self, system: AbstractRealSystem, cost: Callable[[np.ndarray, np.ndarray], float], budget: int,
                 run_dir: str | os.PathLike | None = None, resume: bool = False, name: str = "run",
                 progress: bool | None = None):
        if not isinstance(budget, (int, np.integer)) or isinstance(budget, bool) or budget < 1:
            raise ValueError(f"budget must be a positive integer number of real trials, got {budget!r}.")
        if resume and run_dir is None:
            raise ValueError("resume=True needs run_dir: the folder of the run to continue.")
        self.system, self.cost, self.budget, self.name = system, cost, int(budget), name
        self.trials: list[Trial] = []
        self.run_dir = None if run_dir is None else Path(run_dir)
        self._recorded: list[tuple[dict, dict]] = []
        if self.run_dir is not None:
            self._open(resume)
        self._bar = None
        if progress if progress is not None else _default_progress():
            from tqdm.auto import tqdm

            self._bar = tqdm(total=self.budget, desc=f"{name}: real trials", unit="trial", leave=True)

    # -- run directory -------------------------------------------------------
    def _open(self, resume: bool) -> None:
        meta_path = self.run_dir / "run.json"
        meta = {"name": self.name, "horizon": self.system.horizon}
        trial_dir = self.run_dir / "trials"
        existing = sorted(trial_dir.glob("*.json")) if trial_dir.is_dir() else []
        if meta_path.exists():
            try:
                old = json.loads(meta_path.read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise RunDirectoryError(f"{meta_path} is unreadable ({e}); remove the folder or pick another.") from e
            if resume and {k: old.get(k) for k in meta} != meta:
                raise RunDirectoryError(
                    f"{self.run_dir} holds a run of {old.get('name')!r} with horizon {old.get('horizon')}, "
                    f"not {self.name!r} with horizon {self.system.horizon}; pick another folder."
                )
        if existing and not resume:
            raise RunDirectoryError(
                f"{self.run_dir} already holds {len(existing)} recorded trials; pass resume=True to continue "
                "that run, or pick an empty folder."
            )
        for i, jpath in enumerate(existing):
            if jpath.stem != f"{i:06d}":
                raise RunDirectoryError(f"{trial_dir} is missing trial {i:06d}; the run cannot be resumed.")
            try:
                info = json.loads(jpath.read_text())
                with np.load(jpath.with_suffix(".npz")) as z:
                    arrays = {k: z[k] for k in z.files}
            except (OSError, ValueError, json.JSONDecodeError) as e:
                raise RunDirectoryError(f"trial file {jpath} is unreadable: {e}") from e
            self._recorded.append((info, arrays))
        atomic_write_json(meta_path, {**meta, "budget": self.budget})

    def _write(self, trial: Trial) -> None:
        if self.run_dir is None:
            return
        stem = self.run_dir / "trials" / f"{trial.index:06d}"
        p = trial.policy
        atomic_write_bytes(stem.with_suffix(".npz"), _npz_bytes(
            xs=trial.xs, us=trial.us, policy_us=np.asarray(p.us), policy_xs=np.asarray(p.xs), policy_K=np.asarray(p.K)))
        atomic_write_json(stem.with_suffix(".json"), trial.summary())

    def mark_accepted(self, trial: Trial) -> None:
        """Record that the caller kept ``trial``'s policy (rewrites its JSON)."""
        trial.accepted = True
        if self.run_dir is not None:
            atomic_write_json(self.run_dir / "trials" / f"{trial.index:06d}.json", trial.summary())

    # -- counting ------------------------------------------------------------
    @property
    def used(self) -> int:
        return len(self.trials)

    @property
    def remaining(self) -> int:
        return self.budget - len(self.trials)

    @property
    def resumed(self) -> int:
        """How many trials were read back from the run directory."""
        return len(self._recorded)

    def run(self, policies: Sequence[Policy], *, iteration: int = 0, alphas: Sequence[float] | None = None,
            label: str = "", stop_when: Callable[[Trial], bool] | None = None) -> list[Trial]:
        """Run ``policies`` as real trials and return the recorded :class:`Trial` s.

        Without ``stop_when`` the whole batch goes to the system at once (a
        ``parallel`` system runs it in one go); with it, one policy at a time,
        stopping after the first trial for which ``stop_when(trial)`` is true. Raises :class:`BudgetExhausted` if the budget cannot cover the
        whole batch (ask for at most :attr:`remaining`).
        """
        policies = list(policies)
        alphas = [float("nan")] * len(policies) if alphas is None else [float(a) for a in alphas]
        if len(alphas) != len(policies):
            raise ValueError(f"got {len(alphas)} alphas for {len(policies)} policies.")
        if not policies:
            return []
        if len(policies) > self.remaining:
            raise BudgetExhausted(
                f"{len(policies)} trials requested but only {self.remaining} of the budget of {self.budget} remain."
            )
        if stop_when is None:
            chunks = [list(range(len(policies)))]
        else:
            chunks = [[i] for i in range(len(policies))]
        out: list[Trial] = []
        for chunk in chunks:
            outcomes = self._outcomes([policies[i] for i in chunk])
            for i, oc in zip(chunk, outcomes):
                trial = self._make_trial(oc, policies[i], iteration, alphas[i], label)
                out.append(trial)
            if stop_when is not None and stop_when(out[-1]):
                break
        return out

    def _outcomes(self, policies: list[Policy]) -> list[Outcome | tuple]:
        start = len(self.trials)
        n_rec = max(0, min(len(policies), len(self._recorded) - start))
        replayed = []
        for j in range(n_rec):
            info, arrays = self._recorded[start + j]
            if not np.allclose(arrays["policy_us"], np.asarray(policies[j].us), rtol=1e-9, atol=1e-9):
                raise RunDirectoryError(
                    f"recorded trial {start + j} in {self.run_dir} was run with another policy; the run directory "
                    "belongs to a different run (other settings or scenario). Pick another folder."
                )
            replayed.append(("recorded", info, arrays))
        fresh = self.system.run(policies[n_rec:]) if n_rec < len(policies) else []
        return replayed + fresh

    def _make_trial(self, oc, policy: Policy, iteration: int, alpha: float, label: str) -> Trial:
        index = len(self.trials)
        if isinstance(oc, tuple):  # replayed from disk
            _, info, arrays = oc
            # JSON has no inf: a recorded cost of None is the inf the recorder gives a non-finite cost.
            # Acceptance is not read back: the caller decides again, deterministically.
            trial = Trial(index=index, iteration=iteration, alpha=alpha,
                          cost=float(info["cost"]) if info["cost"] is not None else float("inf"),
                          xs=arrays["xs"], us=arrays["us"], done_at=info["done_at"], policy=policy,
                          label=info.get("label", label))
        else:
            cost = float(self.cost(oc.xs, oc.us))
            trial = Trial(index=index, iteration=iteration, alpha=alpha, cost=cost if np.isfinite(cost) else float("inf"),
                          xs=oc.xs, us=oc.us, done_at=oc.done_at, policy=policy, label=label)
            self._write(trial)
        self.trials.append(trial)
        if self._bar is not None:
            self._bar.update(1)
            self._bar.set_postfix(best=f"{min(t.cost for t in self.trials):.4g}", last=f"{trial.cost:.4g}")
        return trial

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
