r"""Pilots on a noisy real system: the sample-average oracle and the held-out evaluation.

On a real system whose dynamics are random ([`AbstractRandomDynamics`][jaxrl_approx.systems.AbstractRandomDynamics]:
``f_k = realise(key_k)``) the objective is the expected cost ``E_key J(pi; f_key)`` of a feedback
policy ``pi: u[t] = u_bar[t] + K[t] (x[t] - x_bar[t])``.

- [`sample_average_oracle`][jaxrl_approx.pilots.sample_average_oracle]: the best that local optimisation on the true
  simulator can do in that objective. DDP in the mean dynamics gives ``(u_bar0, x_bar, K)``; then ``u_bar`` is optimised
  by iLQR on the *sample average* over ``N`` training keys, in a stacked state ``X = (x_1..x_N)``
  with the gains in the loop::

      x_k[t+1] = f_k(x_k[t], clip(u_bar[t] + K[t] (x_k[t] - x_bar[t])), t)
      J(u_bar) = (1/N) sum_k [ sum_t l(x_k[t], u_k[t], t) + l_f(x_k[H]) ]

  (one control sequence and the DDP feedback gains; an open-loop average would drift apart).
- [`held_out`][jaxrl_approx.pilots.held_out]: the expected cost, a 95 % confidence interval and the crash rate of a
  policy flown on keys never used to fit it, one real trial per key through a
  [`TrialRecorder`][jaxrl_approx.systems.TrialRecorder] of its own (not counted as the pilot's trials).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import numpy as np

from .. import ddp
from ..core import ControlProblem, Policy
from ..core._checks import check_keys
from ..learning._sample_average import sample_average_controls, sample_average_cost
from ..systems import AbstractRealSystem, TrialRecorder
from ._baselines import trial_cost, warm_start


def _realisations(random_dynamics, keys):
    return eqx.filter_vmap(random_dynamics.realise)(keys)


def sample_average_oracle(problem: ControlProblem, random_dynamics, keys, *, warm_starts=None,
                          max_iter: int = 300, saa_iter: int = 60, validation_keys=None) -> tuple[Policy, dict]:
    """The sample-average oracle's policy (module docstring) and what it found.

    Args:
        problem: the problem in the *mean* dynamics (no gusts, no noise), its costs and its box.
        random_dynamics: the true simulator's random dynamics (``realise(key)``), without a ground.
        keys: ``(N, 2)`` training keys of the sample average.
        warm_starts: warm starts of the mean-dynamics solve (see [`warm_start`][jaxrl_approx.pilots.warm_start]).
        max_iter, saa_iter: iterations of the mean-dynamics DDP and of the sample-average iLQR.
        validation_keys: further keys ``(V, 2)``; given, the sample-average controls are kept only if
            their mean cost over these draws beats the mean-dynamics plan's (a sample average over few
            keys can fit those keys' gusts).

    Returns:
        ``(policy, info)``: the feedback policy to fly, and ``{"mean_solution", "saa_solution",
        "train_cost"}`` (the sample-average cost over the training keys, of the first and the last).
    """
    keys = check_keys(keys, int(np.shape(keys)[0]), "keys")
    best = None
    for start in warm_starts if warm_starts is not None else (problem.us0,):
        sol = ddp.solve(problem.dynamics, problem.running_cost, problem.terminal_cost, problem.x0,
                        warm_start(start, problem), method="ddp", lower=problem.lower, upper=problem.upper,
                        max_iter=max_iter, throw=False)
        if np.isfinite(float(sol.cost)) and (best is None or float(sol.cost) < float(best.cost)):
            best = sol
    if best is None:
        raise RuntimeError("every oracle solve in the mean dynamics returned a non-finite cost.")
    mean_policy = best.policy
    candidate, first, last, saa = sample_average_controls(problem, _realisations(random_dynamics, keys), mean_policy,
                                                    saa_iter)
    use = bool(np.isfinite(last) and last < first)
    info = {"mean_solution": best, "saa_solution": saa, "train_cost": (first, last)}
    if use and validation_keys is not None:
        validation_keys = check_keys(validation_keys, int(np.shape(validation_keys)[0]), "validation_keys")
        draws = _realisations(random_dynamics, validation_keys)
        info["validation_cost"] = tuple(sample_average_cost(problem, draws, p) for p in (mean_policy, candidate))
        use = info["validation_cost"][1] < info["validation_cost"][0]
    info["sample_average_kept"] = use
    return (candidate if use else mean_policy), info


@dataclasses.dataclass
class HeldOut:
    """A policy flown on held-out keys: every cost, whether each flight crashed, and the flights.

    Attributes:
        costs: real cost of each flight ``(N,)``.
        crashed: whether each flight ended in a crash ``(N,)``.
        flights: ``[xs (H+1, n)]`` of each flight (cut at a crash).
        keys: the keys ``(N, 2)``.
    """

    costs: np.ndarray
    crashed: np.ndarray
    flights: list
    keys: np.ndarray

    @property
    def expected_cost(self) -> float:
        return float(np.mean(self.costs))

    @property
    def ci95(self) -> tuple[float, float]:
        """Normal 95 % interval of the mean, ``mean +- 1.96 s / sqrt(N)``."""
        half = 1.96 * float(np.std(self.costs, ddof=1)) / np.sqrt(len(self.costs)) if len(self.costs) > 1 else np.inf
        return self.expected_cost - half, self.expected_cost + half

    @property
    def crash_rate(self) -> float:
        return float(np.mean(self.crashed))

    def summary(self) -> dict:
        """The fields of ``report.json``: ``expected_cost``, ``expected_cost_ci95``, ``crash_rate``,
        ``held_out_keys``."""
        low, high = self.ci95
        return {"expected_cost": self.expected_cost, "expected_cost_ci95": [float(low), float(high)],
                "crash_rate": self.crash_rate,
                "held_out_keys": int(len(self.costs))}


def held_out(flown, problem: ControlProblem, system: AbstractRealSystem, keys, name: str = "held_out") -> HeldOut:
    """Fly ``flown`` (a policy or a feedback controller) once on each of ``keys`` and measure it.

    A system that cannot be seeded (a black box, a deterministic simulator) is flown as many times,
    each trial on its own fresh noise (the keys then only say how many)."""
    if not np.shape(keys) or int(np.shape(keys)[0]) < 1:
        raise ValueError(f"held_out needs at least one key to fly {name} on, got keys of shape {np.shape(keys)}.")
    count = int(np.shape(keys)[0])
    rec = TrialRecorder(system, trial_cost(problem), count, name=name, progress=False)  # checks the memory first
    seeded = getattr(system, "seedable", False)
    try:
        keys = check_keys(keys, count, "keys")
        trials = rec.run([flown] * int(keys.shape[0]), keys=keys if seeded else None, label="held_out")
    finally:
        rec.close()
    costs = np.array([t.cost for t in trials])
    crashed = np.array([t.event == "crash" for t in trials])
    flights = [t.xs if t.done_at is None else t.xs[: max(int(t.done_at), 1) + 1] for t in trials]
    return HeldOut(costs=costs, crashed=crashed, flights=flights, keys=np.asarray(keys))
