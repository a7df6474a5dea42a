r"""A sweep over scenarios: learn each one's real craft from its approximate model, batched.

:func:`sweep` is :func:`~jaxrl_approx.learning.learn_batch` over
``Scenario.problem()`` / ``Scenario.real_system()`` pairs, with the result as a
table: a plain dict of equal-length columns (``pandas.DataFrame(table)`` reads
it as it is).
"""

from __future__ import annotations

from collections.abc import Sequence

from ..craft import Scenario, evaluate
from ..learning import LearningError, learn_batch

#: The columns of :func:`sweep`'s table, in order.
SWEEP_COLUMNS = ("name", "learned_cost", "pi0_cost", "improvement", "trials", "stop_reason", "collision",
           "landing_error_m", "error", "result")


def sweep(scenarios: Sequence[Scenario], *, budget: int = 30, solver=None, mode: str = "lockstep", devices=None,
          **options) -> dict[str, list]:
    """Learn every scenario (its true craft from its approximate model), batched; a table of the results.

    Args:
        scenarios: :class:`~jaxrl_approx.Scenario` objects (for example ``base.variant(true_craft=...)``).
        budget: real trials per scenario (``pi_0``'s included).
        solver: the :class:`~jaxrl_approx.learning.BiasCorrectedDDP` of every run (default: ``learn``'s).
        mode, devices: how the runs share the machine (:func:`~jaxrl_approx.learning.learn_batch`:
            ``"lockstep"``, all at once, or ``"serial"``; ``devices="all"`` shards a lockstep batch over
            every local device).
        **options: the flat options of :func:`~jaxrl_approx.learn` (instead of ``solver``).

    Returns:
        ``{column: [value per scenario]}`` with the columns :data:`SWEEP_COLUMNS`: ``name``;
        ``learned_cost`` and ``pi0_cost`` (real costs; ``nan`` where the run failed); ``improvement``
        (``pi0_cost / learned_cost``); ``trials`` (real trials used); ``stop_reason``; ``collision`` and
        ``landing_error_m`` of the learned flight (the thesis's criteria, :func:`~jaxrl_approx.evaluate`);
        ``error`` (``None``, or why the run could not start, e.g. a model plan that did not converge);
        ``result`` (the :class:`~jaxrl_approx.LearningResult`, or ``None``).

    Raises:
        ValueError: for an empty list or an item that is not a ``Scenario``.

    Examples:
        >>> import jaxrl_approx as ja
        >>> base = ja.Scenario.default()
        >>> table = ja.sweep([base.variant(true_craft={"mass_kg": m}, name=f"mass {m}") for m in (1.1, 1.2)],
        ...                  budget=4)  # doctest: +SKIP
        >>> list(table)[:3], len(table["name"])  # doctest: +SKIP
        (['name', 'learned_cost', 'pi0_cost'], 2)
    """
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError("sweep needs at least one scenario.")
    for i, sc in enumerate(scenarios):
        if not isinstance(sc, Scenario):
            raise ValueError(f"scenarios[{i}] must be a jaxrl_approx.Scenario, got {type(sc).__name__}; build "
                             "variants with Scenario.default().variant(true_craft={...}).")
    results = learn_batch([sc.problem() for sc in scenarios], [sc.real_system() for sc in scenarios],
                          budget=budget, solver=solver, mode=mode, devices=devices, return_exceptions=True,
                          **options)
    table: dict[str, list] = {c: [] for c in SWEEP_COLUMNS}
    for sc, r in zip(scenarios, results):
        if isinstance(r, BaseException) and not isinstance(r, LearningError):
            raise r
        failed = isinstance(r, LearningError)
        m = None if failed else evaluate(r.trajectory, sc)
        row = dict(name=sc.name, learned_cost=float("nan") if failed else float(r.cost),
                   pi0_cost=float("nan") if failed else float(r.pi0_cost),
                   improvement=float("nan") if failed else float(r.pi0_cost / r.cost),
                   trials=0 if failed else int(r.trials_used), stop_reason="plan_failed" if failed else r.stop_reason,
                   collision=None if failed else bool(m["collision"]),
                   landing_error_m=float("nan") if failed else float(m["landing_error_m"]),
                   error=str(r) if failed else None, result=None if failed else r)
        for c in SWEEP_COLUMNS:
            table[c].append(row[c])
    return table

