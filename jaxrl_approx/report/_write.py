r"""The written report of a :class:`~jaxrl_approx.pilots.Comparison`.

- :func:`as_json`: the ``report.json`` document;
- :func:`table`: a plain-text summary, one row per pilot;
- :func:`markdown`: ``report.md``;
- :func:`figures`: the figures, ``{file stem: matplotlib Figure}``;
- :func:`write`: all of it in a folder, with the learned policy's control file.

Every file is written atomically (:mod:`jaxrl_approx.core`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..core._files import atomic_write_json, atomic_write_text, json_value
from ..craft import io as craft_io
from ..pilots import Comparison

FIGURE_STEMS = ("deck", "learning_curves", "deviation", "velocities", "jerk", "work", "attitude", "metrics_table")
#: The figures drawn only in wind (a comparison with held-out measurements).
WIND_FIGURE_STEMS = ("fan",)


def format_value(v) -> str:
    """A table cell: ``—`` for missing or non-finite, ``yes``/``no``, integers, 4 significant digits.

    Examples:
        >>> [format_value(v) for v in (None, True, 3, 262.1234, 1.4217e5, float("nan"))]
        ['—', 'yes', '3', '262.1', '1.422e+05', '—']
    """
    if v is None:
        return "—"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if not np.isfinite(v):
        return "—"
    return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.3e}"


def _learning_json(lr) -> dict[str, Any]:
    hist = [{"iteration": int(h["iteration"]), "trials": int(h["trials"]), "real_cost": json_value(h["real_cost"]),
             "alpha": json_value(h["alpha"])} for h in lr.history]
    out = {"trials_used": lr.trials_used, "iterations": lr.iterations, "stop_reason": lr.stop_reason,
           "history": hist}
    drifted = _drifted(lr)
    if drifted:  # only then: a run whose trials all started at x0 writes the report it always wrote
        out["start_drift"] = {"trials": drifted, "largest": json_value(max(lr.trials[i].start_drift for i in drifted))}
    return out


def _drifted(lr) -> list[int]:
    """The learning run's trials that started away from the problem's ``x0`` (``LearningResult.drifted_trials``)."""
    return list(getattr(lr, "drifted_trials", None) or [])


def as_json(comparison: Comparison) -> dict[str, Any]:
    """The ``report.json`` document: ``scenario``, ``methods`` (real cost, trials, metrics of each
    pilot) and, when a pilot learned, ``learning`` (trials, iterations, stop reason, history).

    In wind (``comparison.held_out``) the scenario also says its ``wind`` level, and each method
    also has ``expected_cost``, ``expected_cost_ci95`` (``[low, high]``), ``crash_rate`` and
    ``held_out_keys`` (how many), measured on the held-out keys."""
    sc = comparison.scenario
    out = {
        "scenario": {"name": sc.name, "horizon": sc.horizon, "dt_s": sc.dt_s},
        "methods": {name: {"real_cost": json_value(p.cost), "trials": p.trials_used,
                           "metrics": {k: json_value(v) for k, v in comparison.metrics[name].items()}}
                    for name, p in comparison.pilots.items()},
    }
    if comparison.held_out:
        out["scenario"]["wind"] = sc.wind_level
        for name, measured in comparison.held_out.items():
            # a list too (the interval of one held-out key is infinite): JSON has no Infinity, so null
            out["methods"][name].update({k: [json_value(x) for x in v] if isinstance(v, (list, tuple))
                                         else json_value(v) for k, v in measured.summary().items()})
    if comparison.learning is not None:
        out["learning"] = _learning_json(comparison.learning)
    return out


#: The summary table's columns: (header, width, key); ``ratio`` is the real cost over the oracle's.
TABLE_COLUMNS = (("real cost", 11, "real_cost"), ("/ oracle", 10, "ratio"), ("trials", 7, "trials"),
                 ("collision", 10, "collision"), ("landing (m)", 12, "landing_error_m"),
                 ("max dev (m)", 12, "deviation_max_m"), ("jerk (m/s³)", 12, "mean_jerk_m_s3"),
                 ("flight (s)", 11, "duration_s"))


def oracle_ratios(comparison: Comparison) -> dict[str, float] | None:
    """``{pilot: real cost / the oracle's}``, or ``None`` without a pilot called ``oracle`` of finite cost.

    In wind (``comparison.held_out``) the ratio is of the held-out expected costs: a pilot's real cost is then
    its best trial, the least of its noisy flights (the learned pilot's of many, the oracle's of one), which
    flatters whoever flew most."""
    if comparison.held_out:
        expected = {n: float(h.expected_cost) for n, h in comparison.held_out.items()}
        base = expected.get("oracle")
        if base is None or not np.isfinite(base) or base <= 0:
            return None
        return {n: expected.get(n, float("nan")) / base for n in comparison.pilots}
    oracle = comparison.pilots.get("oracle")
    if oracle is None or not np.isfinite(oracle.cost) or oracle.cost <= 0:
        return None
    return {n: float(p.cost) / float(oracle.cost) for n, p in comparison.pilots.items()}


def table(comparison: Comparison) -> str:
    """A plain-text summary table, one row per pilot, at most 100 characters wide.

    The ``/ oracle`` column (real cost over the oracle's) is there when an oracle was flown; ``landing``
    is the landing error, ``max dev`` the largest deviation from the reference, ``jerk`` the mean jerk,
    ``flight`` the flight's duration (to the touchdown, or the crash).
    """
    ratios = oracle_ratios(comparison)
    cols = [c for c in TABLE_COLUMNS if c[2] != "ratio" or ratios is not None]
    if comparison.held_out:  # in wind the headline is the held-out expected cost, not the best noisy flight
        cols = [("exp. cost", w, k) if k == "real_cost" else (h, w, k) for h, w, k in cols]
    head = f"{'pilot':<14}" + "".join(f"{h:>{w}}" for h, w, _ in cols)
    rows = [head, "-" * len(head)]
    for name, p in comparison.pilots.items():
        held = comparison.held_out.get(name)
        cost = p.cost if not comparison.held_out else (None if held is None else held.expected_cost)
        vals = {"real_cost": cost, "trials": p.trials_used, "ratio": (ratios or {}).get(name),
                **comparison.metrics[name]}
        rows.append(f"{name[:13]:<14}" + "".join(f"{format_value(vals.get(k)):>{w}}" for _, w, k in cols))
    return "\n".join(rows)


def _markdown_learning(lr) -> list[str]:
    lines = ["", "## Learning", "", f"{lr.trials_used} real trials, {lr.iterations} iterations, stopped: "
             f"{lr.stop_reason}.", "", "| iteration | trials | real cost | alpha |", "|---:|---:|---:|---:|"]
    drifted = _drifted(lr)
    if drifted:
        largest = max(lr.trials[i].start_drift for i in drifted)
        lines[5:5] = [f"**Start drift:** {len(drifted)} of {lr.trials_used} trials started away from the problem's "
                      f"x0 (trials {', '.join(map(str, drifted))}; largest difference {format_value(largest)}): the "
                      "model planned from another start than the real system flew.", ""]
    for h in lr.history:
        lines.append(f"| {h['iteration']} | {h['trials']} | {format_value(h['real_cost'])} | "
                     f"{format_value(h['alpha'])} |")
    return lines


def _markdown_wind_pilots(comparison: Comparison, ratios) -> list[str]:
    """In wind: the held-out expected cost with its interval is the headline; the best trial is said to be one."""
    rows = []
    for n, p in comparison.pilots.items():
        h = comparison.held_out.get(n)
        low, high = (None, None) if h is None else h.ci95
        rows.append(f"| {n} | {format_value(None if h is None else h.expected_cost)} | [{format_value(low)}, "
                    f"{format_value(high)}] | {format_value((ratios or {}).get(n))} | "
                    f"{'—' if h is None else f'{100 * h.crash_rate:.1f} %'} | {p.trials_used} | "
                    f"{format_value(p.cost)} |")
    return ["| pilot | expected cost (held out) | 95 % interval | expected / oracle's | crash rate | real trials "
            "| best trial's cost |", "|---|---:|---|---:|---:|---:|---:|", *rows, "",
            "Expected cost: the mean real cost J of the pilot's policy flown once on each held-out wind draw (draws "
            "no pilot learned or planned on), with the normal 95 % interval of that mean; expected / oracle's: "
            "over the sample-average oracle's. Best trial's cost: the cheapest of the pilot's own noisy flights "
            "(the learned pilot flew many, the oracle one), not a measure of the policy; the criteria below are "
            "of that flight."]


def _markdown_pilots(comparison: Comparison) -> list[str]:
    ratios = oracle_ratios(comparison)
    if comparison.held_out:
        return _markdown_wind_pilots(comparison, ratios)
    if ratios is None:
        return ["| pilot | real cost | real trials |", "|---|---:|---:|"] + [
            f"| {n} | {format_value(p.cost)} | {p.trials_used} |" for n, p in comparison.pilots.items()]
    rows = [f"| {n} | {format_value(p.cost)} | {format_value(ratios[n])} | {p.trials_used} |"
            for n, p in comparison.pilots.items()]
    return ["| pilot | real cost | cost / oracle | real trials |", "|---|---:|---:|---:|", *rows, "",
            "Real cost: the objective J the optimisers minimise (tracking, effort, smoothness, deck clearance, "
            "landing), on the flight flown on the real system. Cost / oracle: that over the oracle's, which "
            "optimises on the true simulator (a bound, not a learner)."]


def _markdown_held_out(comparison: Comparison) -> list[str]:
    rows = []
    for name, h in comparison.held_out.items():
        low, high = h.ci95
        rows.append(f"| {name} | {format_value(h.expected_cost)} | [{format_value(low)}, {format_value(high)}] | "
                    f"{100 * h.crash_rate:.1f} % | {len(h.costs)} |")
    return ["", f"## In wind (level `{comparison.scenario.wind_level}`)", "",
            "Each pilot's policy flown once on each held-out wind key (keys no pilot learned or planned on).", "",
            "| pilot | expected cost | 95 % interval | crash rate | held-out keys |", "|---|---:|---|---:|---:|", *rows]


def markdown(comparison: Comparison, written: dict[str, Path] | None = None) -> str:
    """``report.md``: pilots, criteria, learning and, given what :func:`write` wrote, the figures."""
    sc, pilots, metrics = comparison.scenario, comparison.pilots, comparison.metrics
    lines = [f"# jaxrl_approx report: scenario `{sc.name}`", "",
             f"Horizon {sc.horizon} steps of {sc.dt_s:g} s; reference {float(sc.reference.length_m):.1f} m; "
             f"model mismatch scale {float(sc.true.true.mismatch):g}.", "",
             "## Pilots", ""] + _markdown_pilots(comparison)
    names = list(pilots)
    lines += ["", "## Criteria (thesis, chapter 5)", "", "| criterion | " + " | ".join(names) + " |",
              "|---|" + "---:|" * len(names)]
    for key in metrics[names[0]]:
        lines.append(f"| {key} | " + " | ".join(format_value(metrics[n].get(key)) for n in names) + " |")
    if comparison.held_out:
        lines += _markdown_held_out(comparison)
    if comparison.learning is not None:
        lines += _markdown_learning(comparison.learning)
        if comparison.held_out:
            lines += ["", "In wind the learning table's real cost is the incumbent's mean over the flights of that "
                      "iteration's common wind draws (new draws each iteration, more of them as the steps gain "
                      "less), so it can rise; the learning curve is the best single trial so far."]
    if written:
        stems = FIGURE_STEMS + WIND_FIGURE_STEMS
        lines += ["", "## Figures", ""] + [f"![{stem}](figures/{stem}.png)" for stem in stems if stem in written]
        if comparison.learning is not None:  # write() wrote its controls
            lines += ["", "The learned policy's controls: `learned_controls.dat` (time_s thrust_N torque_N_m)."]
    return "\n".join(lines) + "\n"


def table_metrics(comparison: Comparison) -> dict[str, dict[str, Any]]:
    """What the criteria figure shows: each pilot's real cost first (in wind, its held-out expected cost), then
    its criteria."""
    def cost(name, p):
        held = comparison.held_out.get(name)
        return p.cost if not comparison.held_out else (None if held is None else held.expected_cost)

    key = "expected_cost" if comparison.held_out else "real_cost"
    return {n: {key: cost(n, p), **comparison.metrics[n]} for n, p in comparison.pilots.items()}


def figures(comparison: Comparison) -> dict[str, Any]:
    """The report's figures: ``{file stem: matplotlib Figure}``; learning curves of the pilots that search."""
    from . import plotting

    sc = comparison.scenario
    paths = {n: p.flight() for n, p in comparison.pilots.items()}  # a crashed flight ends at the crash
    curves = {n: p.curve() for n, p in comparison.pilots.items() if p.searches}
    oracle = comparison.pilots.get("oracle")
    out = {
        "deck": plotting.plot_deck(sc, paths),
        "velocities": plotting.plot_velocities(sc, paths),
        "deviation": plotting.plot_deviation(sc, paths),
        "jerk": plotting.plot_jerk(sc, paths),
        "work": plotting.plot_work(sc, paths),
        "attitude": plotting.plot_attitude(sc, paths),
    }
    if curves:
        out["learning_curves"] = plotting.plot_learning_curves(curves, oracle_cost=oracle and oracle.cost)
    out["metrics_table"] = plotting.plot_metrics_table(table_metrics(comparison))
    if comparison.held_out:
        out["fan"] = plotting.plot_fan(sc, {n: h.flights for n, h in comparison.held_out.items()},
                                       {n: list(h.crashed) for n, h in comparison.held_out.items()})
    return out


def write(comparison: Comparison, out_dir) -> dict[str, Path]:
    """Write ``report.json``, ``report.md``, ``figures/*.png`` and (when a pilot learned) ``learned_controls.dat``.

    Returns:
        ``{what: path}`` for every file written (figure stems, ``controls``,
        ``report.json``, ``report.md``).

    Examples:
        >>> # written = jaxrl_approx.report.write(comparison, "run"); written["report.md"]
    """
    from . import plotting

    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    written = {stem: plotting.save_figure(fig, out / "figures" / f"{stem}.png", dpi=110)
               for stem, fig in figures(comparison).items()}
    if comparison.learning is not None:
        written["controls"] = craft_io.write_controls(out / "learned_controls.dat",
                                                      np.asarray(comparison.learning.trajectory.us),
                                                      comparison.scenario.dt_s)
    written["report.json"] = atomic_write_json(out / "report.json", as_json(comparison))
    written["report.md"] = atomic_write_text(out / "report.md", markdown(comparison, written))
    return written
