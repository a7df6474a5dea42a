r"""Figures of the thesis's comparisons (chapter 5, figures 5-13) and learning curves.

This is the only module of the package that imports matplotlib. Figures are
built as :class:`matplotlib.figure.Figure` objects on an Agg canvas, never
through ``pyplot``, so nothing here touches the global backend or opens a
window: every function returns the figure, to display in Jupyter, save with
:func:`save_figure`, or adjust.

Flights are passed as ``{pilot name: Trajectory}``; every time series is the
evaluated flight of :func:`~jaxrl_approx.metrics.evaluate_series` (cut at
touchdown). Each pilot keeps one colour in every figure: fixed colours for the
names in :data:`PILOT_COLORS`, and the next unused colour of the palette for
any other name, in the order the names are given.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..craft.metrics import METRIC_KEYS, evaluate_series

PILOT_COLORS = {
    "reference": "black",
    "approx_model": "tab:red",
    "learned": "tab:blue",
    "oracle": "tab:green",
    "model_free": "tab:purple",
    "autopilot": "tab:orange",
    "demonstration": "tab:brown",
}
_SPARE_COLORS = ("tab:pink", "tab:olive", "tab:cyan", "tab:gray", "navy", "maroon", "darkkhaki", "crimson")
_PAD_COLORS = {"start pad": "teal", "landing pad": "gold"}

METRIC_LABELS = {
    "stop_error": "stop error",
    "collision": "collision",
    "deviation_mean_m": "mean deviation (m)",
    "deviation_max_m": "max deviation (m)",
    "mean_jerk_m_s3": "mean jerk (m/s³)",
    "work_thrust_J": "thrust work (J)",
    "work_torque_J": "torque work (J)",
    "duration_s": "duration (s)",
    "length_m": "length (m)",
    "theta_std_rad": "θ std (rad)",
    "omega_std_rad_s": "ω std (rad/s)",
    "landing_error_m": "landing error (m)",
}


def pilot_colors(names: Sequence[str]) -> dict[str, str]:
    """Colour of each pilot: fixed for known names, the next spare colour otherwise."""
    out, spare = {}, 0
    for name in names:
        if name in PILOT_COLORS:
            out[name] = PILOT_COLORS[name]
        elif name not in out:
            out[name] = _SPARE_COLORS[spare % len(_SPARE_COLORS)]
            spare += 1
    return out


def _figure(nrows: int = 1, figsize=(10.0, 4.0), sharex: bool = True):
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, list(axes)


def _check_paths(paths) -> None:
    if not isinstance(paths, Mapping) or not paths:
        raise ValueError("paths must be a non-empty dict {pilot name: Trajectory}.")
    for name, tr in paths.items():
        if not hasattr(tr, "xs"):
            raise TypeError(f"paths['{name}'] must be a Trajectory, got {type(tr).__name__}.")


def _series(scenario, paths):
    _check_paths(paths)
    return {name: evaluate_series(tr, scenario) for name, tr in paths.items()}


def _legend(ax) -> None:
    ax.legend(loc="best", fontsize="small", framealpha=0.85)


def plot_deck(scenario, paths: Mapping, title: str = "Deck, reference and flights") -> Figure:
    """The deck (terrain filled, pads marked), the reference (dashed) and every pilot's path.

    Args:
        scenario: the scenario flown (deck and reference).
        paths: ``{pilot name: Trajectory}``; each path is drawn up to its touchdown.
        title: the axes title.
    """
    series = _series(scenario, paths)
    colors = pilot_colors(["reference", *series])
    deck = scenario.deck
    v = np.asarray(deck.vertices)
    ref = np.asarray(scenario.reference.xy)
    xs_all = np.concatenate([ref[:, 0], *[s.x_m for s in series.values()]])
    ys_all = np.concatenate([ref[:, 1], *[s.y_m for s in series.values()]])
    x_lo, x_hi = min(v[0, 0], xs_all.min()) - 5.0, max(v[-1, 0], xs_all.max()) + 5.0
    ground = min(v[:, 1].min(), ys_all.min()) - 5.0

    y_hi = max(v[:, 1].max(), ys_all.max()) + 8.0
    width_in = 12.0
    # Equal aspect: the axes are as tall as the deck's height range at this width.
    height_in = 1.3 + (width_in - 2.4) * (y_hi - ground) / (x_hi - x_lo)
    fig, (ax,) = _figure(figsize=(width_in, max(height_in, 3.0)))
    tx = np.concatenate([[x_lo], v[:, 0], [x_hi]])
    ty = np.concatenate([[v[0, 1]], v[:, 1], [v[-1, 1]]])
    ax.fill_between(tx, ground, ty, color="0.85", zorder=1, label="deck")
    ax.plot(tx, ty, color="0.4", lw=1.0, zorder=2)
    for label, pad in (("start pad", deck.start_pad), ("landing pad", deck.landing_pad)):
        h = float(deck.pad_height(pad))
        ax.fill_between([pad.x_m - pad.half_width_m, pad.x_m + pad.half_width_m], h - 1.5, h,
                        color=_PAD_COLORS[label], zorder=3, label=label)
    for name, s in series.items():
        ax.plot(s.x_m, s.y_m, color=colors[name], lw=1.6, zorder=5, label=name)
        ax.plot(s.x_m[-1], s.y_m[-1], "o" if s.landed else "X", color=colors[name], ms=7, mec="white",
                mew=0.8, zorder=6)
    ax.plot(ref[:, 0], ref[:, 1], "--", color=colors["reference"], lw=1.0, dashes=(4, 3), zorder=7,
            label="reference")
    ax.plot([], [], "o", color="0.3", label="touchdown")
    ax.plot([], [], "X", color="0.3", label="no touchdown")
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(ground, y_hi)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", framealpha=0.85)
    return fig


def plot_velocities(scenario, paths: Mapping, show_reference: bool = True) -> Figure:
    """Velocity in x, in y, and its magnitude over time (3 axes; thesis figure 6)."""
    series = _series(scenario, paths)
    colors = pilot_colors(["reference", *series])
    fig, axes = _figure(3, figsize=(10.0, 7.5))
    if show_reference:
        vr = np.asarray(scenario.reference.vxy)
        tr = np.arange(vr.shape[0]) * scenario.dt_s
        for ax, y in zip(axes, (vr[:, 0], vr[:, 1], np.linalg.norm(vr, axis=1))):
            ax.plot(tr, y, "--", color=colors["reference"], lw=1.0, label="reference")
    for name, s in series.items():
        for ax, y in zip(axes, (s.vx_m_s, s.vy_m_s, s.speed_m_s)):
            ax.plot(s.time_s, y, color=colors[name], lw=1.3, label=name)
    for ax, label in zip(axes, ("vx (m/s)", "vy (m/s)", "|v| (m/s)")):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_title("Velocity")
    axes[-1].set_xlabel("time (s)")
    _legend(axes[0])
    return fig


def _time_plot(series, colors, get, ylabel, title, time_key="time_s"):
    fig, (ax,) = _figure()
    for name, s in series.items():
        ax.plot(getattr(s, time_key), get(s), color=colors[name], lw=1.3, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    _legend(ax)
    return fig


def plot_deviation(scenario, paths: Mapping) -> Figure:
    """Distance from the reference position over time (thesis figure 8)."""
    series = _series(scenario, paths)
    return _time_plot(series, pilot_colors(list(series)), lambda s: s.deviation_m,
                      "deviation from reference (m)", "Deviation from the reference")


def plot_jerk(scenario, paths: Mapping) -> Figure:
    """Jerk magnitude over time (thesis figure 9)."""
    series = _series(scenario, paths)
    return _time_plot(series, pilot_colors(list(series)), lambda s: s.jerk_m_s3,
                      "jerk (m/s³)", "Jerk", time_key="jerk_time_s")


def plot_work(scenario, paths: Mapping) -> Figure:
    """Mechanical work of the thrust and of the torque per time step (2 axes; figures 10-11).

    The legend gives each pilot's energy spent, ``sum |P| dt``.
    """
    series = _series(scenario, paths)
    colors = pilot_colors(list(series))
    fig, axes = _figure(2, figsize=(10.0, 6.0))
    for name, s in series.items():
        axes[0].plot(s.step_time_s, s.work_thrust_J, color=colors[name], lw=1.2,
                     label=f"{name} ({s.energy_thrust_J:.4g} J spent)")
        axes[1].plot(s.step_time_s, s.work_torque_J, color=colors[name], lw=1.2,
                     label=f"{name} ({s.energy_torque_J:.4g} J spent)")
    axes[0].set_ylabel("thrust work per step (J)")
    axes[1].set_ylabel("torque work per step (J)")
    axes[0].set_title("Mechanical work of thrust and torque")
    axes[1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        _legend(ax)
    return fig


def plot_attitude(scenario, paths: Mapping) -> Figure:
    """Attitude θ and angular rate ω over time (2 axes; thesis figures 12-13)."""
    series = _series(scenario, paths)
    colors = pilot_colors(list(series))
    fig, axes = _figure(2, figsize=(10.0, 6.0))
    for name, s in series.items():
        axes[0].plot(s.time_s, s.theta_rad, color=colors[name], lw=1.3, label=name)
        axes[1].plot(s.time_s, s.omega_rad_s, color=colors[name], lw=1.3, label=name)
    axes[0].set_ylabel("θ (rad)")
    axes[1].set_ylabel("ω (rad/s)")
    axes[0].set_title("Attitude and angular rate")
    axes[1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    _legend(axes[0])
    return fig


def plot_learning_curves(curves: Mapping, oracle_cost: float | None = None, xscale: str = "linear") -> Figure:
    """Real cost against real trials for every learning method (log cost axis).

    Args:
        curves: ``{method name: (trials, real_cost)}``, two 1-D arrays of the
            same length (cumulative real trials, and the real cost after them).
        oracle_cost: the oracle's cost, drawn as a horizontal dashed line.
        xscale: ``"linear"`` or ``"log"`` (for curves of thousands of trials).
            Curves longer than 60 points are drawn without per-trial markers.
    """
    if xscale not in ("linear", "log"):
        raise ValueError(f"xscale must be 'linear' or 'log', got {xscale!r}.")
    if not isinstance(curves, Mapping) or not curves:
        raise ValueError("curves must be a non-empty dict {method name: (trials, real_cost)}.")
    colors = pilot_colors(["oracle", *curves])
    fig, (ax,) = _figure(figsize=(8.0, 4.8))
    for name, curve in curves.items():
        try:
            trials, cost = curve
        except (TypeError, ValueError):
            raise ValueError(f"curves['{name}'] must be a pair (trials, real_cost).") from None
        trials, cost = np.asarray(trials, dtype=float), np.asarray(cost, dtype=float)
        if trials.ndim != 1 or trials.shape != cost.shape:
            raise ValueError(
                f"curves['{name}']: trials {trials.shape} and real_cost {cost.shape} must be 1-D of the same length."
            )
        if np.any(cost[np.isfinite(cost)] <= 0):
            raise ValueError(f"curves['{name}'] has a cost <= 0, which a log axis cannot show.")
        ax.plot(trials, cost, "-o" if trials.size <= 60 else "-", color=colors[name], ms=3.5, lw=1.4,
                drawstyle="steps-post", label=name)
    if oracle_cost is not None:
        ax.axhline(float(oracle_cost), ls="--", color=colors["oracle"], lw=1.2, label="oracle")
    ax.set_yscale("log")
    ax.set_xscale(xscale)
    ax.set_xlabel("real trials" + (" (log)" if xscale == "log" else ""))
    ax.set_ylabel("real cost J")
    ax.set_title("Learning curves")
    ax.grid(alpha=0.3, which="both")
    _legend(ax)
    return fig


def _cell(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if value is None:
        return "—"
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "—" if np.isnan(v) else f"{v:.4g}"


def plot_metrics_table(metrics: Mapping, title: str = "Evaluation criteria") -> Figure:
    """The criteria of several pilots side by side, as a table figure.

    Args:
        metrics: ``{pilot name: evaluate(...) dict}``; rows are the criteria
            (those of :data:`~jaxrl_approx.metrics.METRIC_KEYS` first, then any
            other keys), columns the pilots. ``nan`` and ``None`` show as "—".
        title: the figure title.
    """
    if not isinstance(metrics, Mapping) or not metrics:
        raise ValueError("metrics must be a non-empty dict {pilot name: metrics dict}.")
    names = list(metrics)
    keys = [k for k in METRIC_KEYS if any(k in metrics[n] for n in names)]
    keys += [k for n in names for k in metrics[n] if k not in keys]
    colors = pilot_colors(names)
    cells = [[_cell(metrics[n].get(k)) for n in names] for k in keys]
    fig, (ax,) = _figure(figsize=(2.4 + 1.5 * len(names), 0.7 + 0.3 * (len(keys) + 1)))
    ax.axis("off")
    table = ax.table(cellText=cells, rowLabels=[METRIC_LABELS.get(k, k) for k in keys], colLabels=names,
                     cellLoc="right", bbox=[0.0, 0.0, 1.0, 1.0])
    table.auto_set_font_size(False)
    table.set_fontsize(9)
    for j, n in enumerate(names):
        head = table[0, j]
        head.set_facecolor(colors[n])
        head.get_text().set_color("white")
        head.get_text().set_fontweight("bold")
    fig.suptitle(title)
    return fig


def save_figure(fig: Figure, path, dpi: int = 150) -> Path:
    """Save ``fig`` to ``path`` (format from the suffix, e.g. ``.png``, ``.pdf``, ``.svg``).

    Args:
        fig: a figure from this module.
        path: destination; its directory must exist.
        dpi: resolution of raster formats.

    Returns:
        The path written.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot save figure to '{path}': directory '{path.parent}' does not exist.")
    fig.savefig(path, dpi=dpi)
    return path
