r"""Trial accounting: the one place where real trials are run, counted and stored.

A *real trial* is one rollout on the real system. [`TrialRecorder`][jaxrl_approx.systems.TrialRecorder] is
the only path to a real system in this package: the learning loop and every
pilot ask it to fly policies (or, on a JAX system, any feedback controller),
it refuses to exceed the budget, computes each trial's real cost, and (with a
run directory, [`RunDirectory`][jaxrl_approx.systems.RunDirectory]) writes each trial
to disk as soon as it happens.

With ``resume=True`` the recorded trials are first verified (the run
directory checks every file; the recorder recomputes each stored cost from
the stored trajectory with the current objective, relative tolerance
``COST_RTOL``, inf only matching inf) and then replayed instead of flown again:
a deterministic caller asks for the same policies in the same order, gets the
recorded outcomes back, and continues from where the run stopped; a policy
that does not match the record is an error. A caller that saved its own state
(the learning solver) skips the replay of finished iterations with
[`TrialRecorder.restore`][jaxrl_approx.systems.TrialRecorder.restore].

Given the problem's start state (``x0=``, as [`learn`][jaxrl_approx.learning.learn] gives it), the recorder checks
where each trial started: a first state farther from ``x0`` than the system's ``start_tolerance`` is
flagged (``Trial.drifted``, ``Trial.start_drift``, in the trial's record), warned about once, and
with the system's ``strict`` an error ([`StartDriftError`][jaxrl_approx.systems.StartDriftError]), raised once the batch
is recorded. A real system that starts elsewhere than the model plans from (a dm_control task drawing a new start every
reset) makes the model's plan and its correction answer another question.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..core import Policy, Trajectory, check_int, check_real
from ..core._files import fingerprint, json_float, sha256_hex
from ..core._resources import check_trials_memory
from ..core._signals import check_interrupt
from ._progress import progress_meter
from ._rundir import RunDirectory, RunDirectoryError, npy_bytes
from ._systems import AbstractRealSystem, check_event

#: Relative tolerance between a recorded trial's stored cost and its recomputation on resume.
COST_RTOL = 1e-9
#: What a run directory keeps of each trial ([`TrialRecorder`][jaxrl_approx.systems.TrialRecorder]'s ``keep``).
KEEP = ("all", "accepted")


class BudgetExhausted(RuntimeError):
    """Raised when a caller asks for a trial beyond the budget."""


class StartDriftError(ValueError):
    """A trial started away from the problem's ``x0`` on a system with ``strict = True`` (the message says where)."""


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
        policy: what was flown: a [`Policy`][jaxrl_approx.core.Policy], or a
            feedback controller ``u = c(x, t)``.
        label: what the trial was for (``"pi0"``, ``"line_search"``, ...).
        accepted: whether the caller kept its policy as the new incumbent.
        event: why the trial ended early (one of ``EVENTS``), or ``None``.
        rewards: the environment's reward per step ``(H,)`` where it gives them, else ``None``.
        key: the ``jax.random`` key data ``(k0, k1)`` of the trial's noise on a system that takes keys
            (``jax.numpy.asarray(key, "uint32")`` flies it again), else ``None``.
        stream: on a system that draws the trial's key from its own stream (a
            [`JaxSystem`][jaxrl_approx.systems.JaxSystem] given no keys), where that stream stood before the
            batch the key was drawn in (``JaxSystem.stream``), else ``None``; a resumed run sets the stream back
            from it.
        start_drift: the largest difference ``max |xs[0] - x0|`` between the trial's first state and the
            problem's start state, when the recorder was given ``x0`` (else ``None``).
        drifted: whether that difference is beyond the system's ``start_tolerance``: the trial did not start
            where the model plans from.
    """

    index: int
    iteration: int
    alpha: float
    cost: float
    xs: np.ndarray
    us: np.ndarray
    done_at: int | None
    policy: Any
    label: str = ""
    accepted: bool = False
    event: str | None = None
    rewards: np.ndarray | None = None
    key: tuple[int, int] | None = None
    stream: tuple[int, int] | None = None
    start_drift: float | None = None
    drifted: bool = False

    @property
    def total_reward(self) -> float | None:
        """The environment's return over the trial (``None`` without rewards)."""
        return None if self.rewards is None else float(np.nansum(self.rewards))

    @property
    def trajectory(self) -> Trajectory:
        return Trajectory(xs=self.xs, us=self.us)

    def summary(self) -> dict:
        out = {"index": self.index, "iteration": self.iteration, "alpha": json_float(self.alpha),
               "cost": json_float(self.cost), "done_at": self.done_at, "label": self.label,
               "accepted": self.accepted, "event": self.event}
        if self.rewards is not None:
            out["total_reward"] = json_float(self.total_reward)
        if self.key is not None:
            out["key"] = [int(k) for k in self.key]
        if self.stream is not None:
            out["stream"] = [int(k) for k in self.stream]
        if self.start_drift is not None:
            out["start_drift"], out["drifted"] = json_float(self.start_drift), bool(self.drifted)
        if not isinstance(self.policy, Policy):
            out["controller"] = controller_digest(self.policy)
        return out


def _key_data(value) -> tuple[int, int] | None:
    """A recorded key (or stream state) ``[k0, k1]`` as a tuple of ints, ``None`` as ``None``."""
    return None if value is None else tuple(int(k) for k in value)


def _draws_own_keys(system) -> bool:
    """Whether ``system`` draws a trial's key from a stream of its own when given none (``JaxSystem``)."""
    return bool(getattr(system, "seedable", False)) and hasattr(system, "draw_keys") and \
        getattr(system, "stream", None) is not None


def controller_digest(controller) -> str:
    """A fingerprint of a feedback controller: its type and the values of its array leaves."""
    return fingerprint(type(controller).__qualname__, eqx.filter(controller, eqx.is_array))


def check_event_costs(event_costs, system) -> dict[str, float]:
    """``{event: penalty}`` checked: known event names, finite penalties, events the system reports."""
    out = {}
    for event, penalty in dict(event_costs or {}).items():
        check_event(event, "an event_costs key")
        out[event] = check_real(penalty, f"event_costs[{event!r}]")
    missing = sorted(set(out) - set(getattr(system, "events", ())))
    if missing:
        raise ValueError(f"event_costs penalises {', '.join(missing)}, which {type(system).__name__} never reports "
                         f"(it reports: {', '.join(system.events) or 'no events'}); give the system a crash test "
                         "(JaxSystem(..., crashed=...)) or drop the penalty.")
    return out


def _sizes(system) -> tuple[int, int]:
    """``(n, m)`` as far as the system says (its start state, its box); 1 where it does not."""
    x0 = getattr(system, "x0", None)
    n = int(np.shape(x0)[-1]) if x0 is not None and np.ndim(x0) == 1 else 1
    box = next((b for b in (getattr(system, "lower", None), getattr(system, "upper", None)) if b is not None), None)
    return n, int(np.shape(box)[-1]) if box is not None and np.ndim(box) >= 1 else 1


def trial_curve(trials: Sequence[Trial]) -> tuple[np.ndarray, np.ndarray]:
    """Best real cost so far against real trials used: ``(trials (T,), cost (T,))``."""
    costs = np.minimum.accumulate(np.array([t.cost for t in trials], dtype=float))
    return np.arange(1, len(costs) + 1), costs


def _start_drift(x, x0, tolerance: float) -> tuple[float, bool]:
    """``(max |x - x0|, drifted)``: how far a first state ``x`` lies from ``x0``, and whether beyond
    ``|x - x0| <= tolerance * (1 + |x0|)`` in some component (a state of another shape, or not finite, drifted)."""
    x, x0 = np.asarray(x, dtype=float), np.asarray(x0, dtype=float)
    if x.shape != x0.shape:
        return float("inf"), True
    gap = np.abs(x - x0)
    drift = float(np.max(gap, initial=0.0)) if np.all(np.isfinite(gap)) else float("inf")
    return drift, bool(not np.all(gap <= tolerance * (1.0 + np.abs(x0))))


def _caller_level() -> int:
    """The ``stacklevel`` of the first frame outside this package and equinox (the user's call to ``learn``)."""
    level, frame = 2, sys._getframe(2)
    inside = (f"{os.sep}jaxrl_approx{os.sep}", f"{os.sep}equinox{os.sep}")
    while frame is not None and any(part in frame.f_code.co_filename for part in inside):
        level, frame = level + 1, frame.f_back
    return level


def _drift_message(trials: Sequence[Trial], x0: np.ndarray, tolerance: float) -> str:
    first = trials[0]
    if not np.all(np.isfinite(np.asarray(first.xs[0], dtype=float))):
        return (f"{len(trials)} trial(s) started away from the problem's x0, first trial {first.index}: it started at "
                f"a non-finite state {np.round(first.xs[0], 6).tolist()} (x0 is {np.round(x0, 6).tolist()}). The "
                "real system's reset or its state reading gave NaN or inf: check them (a state= function, the "
                "system's x0), since no model can plan from that start.")
    gap = np.abs(np.asarray(first.xs[0], dtype=float) - x0) if first.xs[0].shape == x0.shape else None
    where = "" if gap is None else f" (largest difference {first.start_drift:.3g}, in state {int(np.argmax(gap))})"
    return (f"{len(trials)} trial(s) started away from the problem's x0, first trial {first.index}: it started at "
            f"{np.round(first.xs[0], 6).tolist()}, x0 is {np.round(x0, 6).tolist()}{where}, beyond start_tolerance "
            f"{tolerance:g}. The model plans from x0, so its plan and its correction answer another start. Start the "
            "real system at x0 (for a dm_control task: DmControlSystem(env, H, seed=...) re-seeds every start, and "
            "system.start_state() is the x0 to plan from), or raise the system's start_tolerance.")


def _arrays(trial: Trial) -> dict:
    out = {"xs": trial.xs, "us": trial.us}
    if trial.rewards is not None:
        out["rewards"] = np.asarray(trial.rewards, dtype=float)
    if isinstance(trial.policy, Policy):
        p = trial.policy
        out.update(policy_us=np.asarray(p.us), policy_xs=np.asarray(p.xs), policy_K=np.asarray(p.K))
    return out


def policy_digest(controller) -> str:
    """What identifies a flown policy in a summarised trial's record: the SHA-256 of a
    [`Policy`][jaxrl_approx.core.Policy]'s controls as ``.npy`` bytes (its gains and states are shared arrays), or
    [`controller_digest`][jaxrl_approx.systems.controller_digest] of a feedback controller."""
    if isinstance(controller, Policy):
        return sha256_hex(npy_bytes(np.asarray(controller.us)))
    return controller_digest(controller)


def _same_controller(info: dict, arrays: dict, controller) -> bool:
    if info.get("summarised"):  # no arrays: the policy's digest, to the bit
        return info.get("policy_sha256") == policy_digest(controller)
    if isinstance(controller, Policy):
        return "policy_us" in arrays and np.allclose(arrays["policy_us"], np.asarray(controller.us), rtol=1e-9,
                                                     atol=1e-9)
    return info.get("controller") == controller_digest(controller)


class TrialRecorder:
    """Runs policies on a real system within a budget, and records every trial.

    Args:
        system: the real system.
        cost: ``cost(xs, us) -> float``, the real cost of a recorded trajectory.
        budget: the most trials this recorder will run (> 0).
        run_dir: folder to write trials to as they happen (``None``: memory only).
        resume: reuse the trials already in ``run_dir`` instead of running them again.
        name: what the run is, stored in ``run.json`` and checked on resume.
        progress: a progress meter ([`AbstractProgressMeter`][jaxrl_approx.systems.AbstractProgressMeter]),
            or ``True`` / ``False`` / ``None`` (default: a bar when interactive, else a plain line per trial).
        event_costs: ``{event: penalty}`` added to the real cost of a trial
            that ended with that event (for example ``{"crash": 1e4}``); the
            system must be able to report each event named.
        x0: the problem's start state ``(n,)``: each trial's first state is compared with it (flagged
            beyond the system's ``start_tolerance``, an error when the system is ``strict``); ``None``:
            not checked.
        keep: what the run directory keeps of each trial: ``"all"`` (default), every trial's arrays; or
            ``"accepted"``, the arrays of the trials the caller accepted, and of the others only their
            record (cost, event, step, label and the digest of the policy flown), written when the caller
            asks for its next trials or closes the recorder. For a search whose rejected trials are never
            read again (the model-free pilot's perturbations); such a trial replays on resume only for
            the same policy to the bit, its cost is not recomputed (it has no trajectory), and resumed it
            has ``xs`` and ``us`` of ``None``. In memory every trial keeps its arrays. The caller says when it
            has decided on the trials so far by asking for more ([`run`][jaxrl_approx.systems.TrialRecorder.run]) or
            with [`settle`][jaxrl_approx.systems.TrialRecorder.settle].
    """

    def __init__(self, system: AbstractRealSystem, cost: Callable[[np.ndarray, np.ndarray], float], budget: int,
                 run_dir: str | os.PathLike | None = None, resume: bool = False, name: str = "run",
                 progress=None, event_costs=None, x0=None, keep: str = "all"):
        if keep not in KEEP:
            raise ValueError(f"keep must be one of {', '.join(map(repr, KEEP))}, got {keep!r}.")
        self.keep, self._settled, self._summarised = keep, 0, set()
        if not isinstance(system, AbstractRealSystem):
            raise TypeError(f"the real system must be a JaxSystem, BlackBoxSystem or GymnasiumSystem (an "
                            f"AbstractRealSystem), got {type(system).__name__}.")
        self.x0 = None if x0 is None else np.asarray(x0, dtype=float)
        self._warned = False
        self.budget = check_int(budget, "budget", what="real trials")
        check_trials_memory(self.budget, system.horizon, *_sizes(system))  # every trial is kept: refused up front
        self.event_costs = check_event_costs(event_costs, system)
        if run_dir is not None and not isinstance(run_dir, (str, os.PathLike)):
            raise TypeError(f"run_dir must be a folder path (a str or pathlib.Path), got {type(run_dir).__name__} "
                            f"{run_dir!r}.")
        if resume and run_dir is None:
            raise ValueError("resume=True needs run_dir: the folder of the run to continue.")
        self.system, self.cost, self.name = system, cost, name
        self.trials: list[Trial] = []
        self.directory = None if run_dir is None else RunDirectory(run_dir, name, system.horizon, self.budget, resume)
        self._recorded = [] if self.directory is None else self.directory.recorded
        self._meter = progress_meter(progress)
        self._handle = self._meter.start(self.budget, name)

    def _real_cost(self, xs, us, event) -> float:
        cost = float(self.cost(xs, us)) + self.event_costs.get(event, 0.0)
        return cost if np.isfinite(cost) else float("inf")

    def _verified(self, index: int) -> tuple[dict, dict]:
        """Recorded trial ``index``, its stored cost checked against its stored trajectory under the current
        objective (before the trial is used: replayed or restored)."""
        info, arrays = self._recorded[index]
        if info.get("summarised"):  # no trajectory to recompute from: the record's checksum is its check
            self._summarised.add(index)
            return info, arrays
        stored = float("inf") if info["cost"] is None else float(info["cost"])
        now = self._real_cost(arrays["xs"], arrays["us"], info["event"])
        same = stored == now or (np.isfinite(now) and abs(stored - now) <= COST_RTOL * max(abs(stored), abs(now)))
        if not same:
            raise RunDirectoryError(
                f"trial record {self.directory.trial_record_path(index)} says cost {stored!r}, but its stored "
                f"trajectory costs {now!r} under the current objective: the run was made with another cost "
                "(or event costs), or the files were edited. Resume with that run's settings, or pick another "
                "folder.")
        other = self.system.check_recorded(arrays["xs"], arrays["us"], info["done_at"], info.get("key"))
        if other is not None:
            raise RunDirectoryError(
                f"trial record {self.directory.trial_record_path(index)} was not flown on this real system: "
                f"{other}. Resume with that run's system, or pick another folder.")
        return info, arrays

    @property
    def run_dir(self):
        return None if self.directory is None else self.directory.path

    def mark_accepted(self, trial: Trial) -> None:
        """Record that the caller kept ``trial``'s policy (rewrites its JSON)."""
        trial.accepted = True
        if self.directory is None:
            return
        if trial.index not in self._summarised:
            self.directory.write_summary(trial.index, trial.summary())
        elif trial.xs is not None:  # summarised, its arrays still in memory: written back in full
            self._summarised.discard(trial.index)
            self.directory.write_trial(trial.index, _arrays(trial), trial.summary())
        else:
            self.directory.summarise_trial(trial.index, trial.summary(), policy_digest(trial.policy))

    def settle(self) -> None:
        """Say that every trial so far has been accepted or not ([`run`][jaxrl_approx.systems.TrialRecorder.run] says it
        too, for the trials before the ones it flies). With ``keep="accepted"`` the ones not accepted then lose their
        arrays on disk (their records stay); with ``keep="all"`` nothing happens."""
        if self.keep == "accepted" and self.directory is not None:
            for trial in self.trials[self._settled:]:
                if not trial.accepted and trial.index not in self._summarised:
                    self.directory.summarise_trial(trial.index, trial.summary(), policy_digest(trial.policy))
                    self._summarised.add(trial.index)
        self._settled = len(self.trials)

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

    def restore(self, count: int) -> list[Trial]:
        """Take the first ``count`` recorded trials as done, without flying or replaying them.

        For a caller that saved its own state after its last finished
        iteration: each trial comes back from disk with its iteration, step,
        label and acceptance, and its policy rebuilt from the stored arrays.
        """
        if count > len(self._recorded) or self.trials:
            first = len(self._recorded)
            missing = "" if self.directory is None else f" ({self.directory.trial_record_path(first)} is missing)"
            raise RunDirectoryError(f"{self.run_dir} holds {len(self._recorded)} trials but its saved state counts "
                                    f"{count}{missing}; the folder was changed by hand. Pick another folder.")
        for i in range(count):
            info, arrays = self._verified(i)
            policy = Policy(us=jnp.asarray(arrays["policy_us"]), xs=jnp.asarray(arrays["policy_xs"]),
                            K=jnp.asarray(arrays["policy_K"])) if "policy_us" in arrays else None
            alpha = float("nan") if info.get("alpha") is None else float(info["alpha"])
            trial = self._make_trial(("recorded", info, arrays), policy, int(info.get("iteration", 0)), alpha, "")
            trial.accepted = bool(info.get("accepted", False))
        self._check_starts(self.trials)
        self._resume_stream()
        return list(self.trials)

    def _resume_stream(self) -> None:
        """After restoring trials without replaying them: the system's own stream of keys set to where the last
        batch that drew from it left it (one split past where that batch found it), as flying them had."""
        drawn = [t.stream for t in self.trials if t.stream is not None]
        if drawn and _draws_own_keys(self.system):
            self.system.stream = drawn[-1]
            self.system.draw_keys(1)

    def _checked(self, index: int, controller) -> tuple[dict, dict]:
        info, arrays = self._recorded[index]
        if not _same_controller(info, arrays, controller):
            raise RunDirectoryError(
                f"recorded trial {index} in {self.run_dir} was run with another policy; the run directory "
                "belongs to a different run (other settings or scenario). Pick another folder."
            )
        return self._verified(index)

    def run(self, policies: Sequence[Any], *, iteration: int = 0, alphas: Sequence[float] | None = None,
            label: str = "", stop_when: Callable[[Trial], bool] | None = None, keys=None) -> list[Trial]:
        """Fly ``policies`` as real trials and return the recorded [`Trial`][jaxrl_approx.systems.Trial] s.

        Items are [`Policy`][jaxrl_approx.core.Policy] objects or, on a system that
        flies them ([`JaxSystem`][jaxrl_approx.systems.JaxSystem]), feedback controllers.
        Without ``stop_when`` the whole batch goes to the system at once (a
        ``parallel`` system runs it in one go); with it, one at a time,
        stopping after the first trial for which ``stop_when(trial)`` is true.
        ``keys`` (one ``jax.random`` key per policy, on a ``seedable`` system)
        fix each trial's noise; the key a trial flew with is in ``Trial.key``.
        Raises [`BudgetExhausted`][jaxrl_approx.systems.BudgetExhausted] if the budget cannot cover the whole
        batch (ask for at most ``remaining``).
        """
        self.settle()
        policies = list(policies)
        alphas = [float("nan")] * len(policies) if alphas is None else [float(a) for a in alphas]
        if len(alphas) != len(policies):
            raise ValueError(f"got {len(alphas)} alphas for {len(policies)} policies.")
        if len(policies) > self.remaining:
            raise BudgetExhausted(
                f"{len(policies)} trials requested but only {self.remaining} of the budget of {self.budget} remain."
            )
        chunks = [list(range(len(policies)))] if stop_when is None else [[i] for i in range(len(policies))]
        out: list[Trial] = []
        for chunk in chunks if policies else []:
            outcomes, stream = self._outcomes([policies[i] for i in chunk],
                                              None if keys is None else [keys[i] for i in chunk])
            out += [self._make_trial(oc, policies[i], iteration, alphas[i], label, stream)
                    for i, oc in zip(chunk, outcomes)]
            self._check_starts(out[-len(chunk):])
            if stop_when is not None and stop_when(out[-1]):
                break
        return out

    def _outcomes(self, policies: list, keys=None) -> tuple[list, tuple[int, int] | None]:
        """The batch's outcomes, recorded ones replayed and the rest flown, and where the system's own stream of
        keys stood before the batch drew from it (``None`` when it did not)."""
        start = len(self.trials)
        n_rec = max(0, min(len(policies), len(self._recorded) - start))
        replayed = [("recorded", *self._checked(start + j, policies[j])) for j in range(n_rec)]
        stream = None
        if keys is None and _draws_own_keys(self.system):
            stream, keys = self._stream_keys(replayed, len(policies))
        if n_rec == len(policies):
            return replayed, stream
        rest = policies[n_rec:]
        if keys is None:  # a system of the protocol before keys need not take them
            return replayed + self.system.run(rest), stream
        return replayed + self.system.run(rest, keys=jnp.stack([jnp.asarray(k, jnp.uint32) for k in keys[n_rec:]])), \
            stream

    def _stream_keys(self, replayed: list, count: int):
        """Fresh keys for a batch of ``count`` from the system's own stream, drawn here so that every trial records
        where the stream stood: a batch replayed from the run folder first sets the stream back to where its
        recorded trials found it, so the trials flown after a resume draw what the uninterrupted run drew."""
        recorded = replayed[0][1].get("stream") if replayed else None
        if recorded is not None:
            self.system.stream = recorded
        stream = self.system.stream
        return stream, self.system.draw_keys(count)

    def _check_starts(self, trials: list[Trial]) -> None:
        """Warn once (or, on a ``strict`` system, raise) when recorded trials started away from ``x0``."""
        drifted = [t for t in trials if t.drifted]
        if not drifted:
            return
        message = _drift_message(drifted, self.x0, self._tolerance)
        if getattr(self.system, "strict", False):
            raise StartDriftError(f"{message} (The trials are recorded; the system is strict: set strict=False to "
                                  "flag the drift and go on.)")
        if not self._warned:
            self._warned = True
            warnings.warn(f"{message} Flagged in Trial.drifted and the run's records; strict=True makes it an "
                          "error.", UserWarning, stacklevel=_caller_level())

    @property
    def _tolerance(self) -> float:
        return float(getattr(self.system, "start_tolerance", 1e-6))

    def _make_trial(self, oc, policy, iteration: int, alpha: float, label: str, stream=None) -> Trial:
        index = len(self.trials)
        if isinstance(oc, tuple):  # replayed from disk
            _, info, arrays = oc
            # JSON has no inf: a recorded cost of None is the inf the recorder gives a non-finite cost.
            # Acceptance is not read back: the caller decides again, deterministically.
            cost = float(info["cost"]) if info["cost"] is not None else float("inf")
            trial = Trial(index=index, iteration=iteration, alpha=alpha, cost=cost, xs=arrays.get("xs"),
                          us=arrays.get("us"), done_at=info["done_at"], policy=policy, label=info.get("label", label),
                          event=info.get("event"), rewards=arrays.get("rewards"),
                          key=_key_data(info.get("key")), stream=_key_data(info.get("stream")))
        else:
            cost = self._real_cost(oc.xs, oc.us, oc.event)
            trial = Trial(index=index, iteration=iteration, alpha=alpha, cost=cost,
                          xs=oc.xs, us=oc.us, done_at=oc.done_at, policy=policy, label=label, event=oc.event,
                          rewards=oc.rewards, key=oc.key, stream=stream)
        if self.x0 is not None and trial.xs is not None:  # a replayed trial's too, from its stored first state
            trial.start_drift, trial.drifted = _start_drift(trial.xs[0], self.x0, self._tolerance)
        elif isinstance(oc, tuple) and oc[1].get("start_drift") is not None:  # summarised: as recorded
            trial.start_drift, trial.drifted = float(oc[1]["start_drift"]), bool(oc[1].get("drifted", False))
        if not isinstance(oc, tuple) and self.directory is not None:
            self.directory.write_trial(index, _arrays(trial), trial.summary())
        self.trials.append(trial)
        self._meter.update(self._handle, min(t.cost for t in self.trials), trial.cost)
        check_interrupt()  # a safe point: a signal whose first KeyboardInterrupt was swallowed stops the run here
        return trial

    def close(self) -> None:
        """Close the progress meter and release the run directory (idempotent). The trials since the last
        [`run`][jaxrl_approx.systems.TrialRecorder.run] or [`settle`][jaxrl_approx.systems.TrialRecorder.settle] keep
        their arrays (the caller may not have decided on them)."""
        if self._handle is not None:
            self._meter.close(self._handle)
            self._handle = None
        if self.directory is not None:
            self.directory.close()



