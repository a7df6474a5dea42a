r"""Figures of the thesis's comparisons (chapter 5, figures 5-13) and learning curves.

This is the only module of the package that imports matplotlib. Figures are
built as :class:`matplotlib.figure.Figure` objects on an Agg canvas, never
through ``pyplot``, so nothing here touches the global backend or opens a
window: every function returns the figure, to display in Jupyter, save with
:func:`save_figure`, or adjust.

Flights are passed as ``{pilot name: Trajectory}``; every time series is the
evaluated flight of :func:`~jaxrl_approx.craft.metrics.evaluate_series` (cut at
touchdown). Pass each flight as flown: a flight that crashed ends at the crash
(:meth:`~jaxrl_approx.PilotResult.flight`); the report does. Each pilot keeps
one colour in every figure: fixed colours for the names in
:data:`PILOT_COLORS`, and the next unused colour of the palette for any other
name, in the order the names are given. The learned flight is drawn on top of
the others, thicker; the oracle dashed (:data:`PILOT_STYLES`). A flight that
ends without a touchdown ends in a cross. Each figure says in a caption what
its quantities are.
"""

from __future__ import annotations

import io
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..core._files import atomic_write_bytes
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

#: Line style of each known pilot: the learned flight on top and thicker, the oracle dashed.
PILOT_STYLES = {
    "learned": {"lw": 2.6, "zorder": 6},
    "oracle": {"lw": 1.5, "ls": (0, (5, 2)), "zorder": 5},
}
_DEFAULT_STYLE = {"lw": 1.3, "zorder": 4}
_CAPTION_FONTSIZE = 8.5
_END_CAPTION = "A cross marks a crash: the flight ends there."

METRIC_LABELS = {
    "real_cost": "real cost J",
    "expected_cost": "expected cost J (held out)",
    "stop_error": "stop error",
    "collision": "collision",
    "deviation_mean_m": "mean deviation (m)",
    "deviation_max_m": "max deviation (m)",
    "mean_jerk_m_s3": "mean jerk (m/s³)",
    "work_thrust_J": "net thrust work (J)",
    "work_torque_J": "net torque work (J)",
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


def pilot_style(name: str) -> dict:
    """Line keyword arguments (``lw``, ``zorder``, maybe ``ls``) of a pilot's flight."""
    return dict(PILOT_STYLES.get(name, _DEFAULT_STYLE))


def _figure(nrows: int = 1, figsize=(10.0, 4.0), sharex: bool = True, caption: str | None = None):
    """A figure of ``nrows`` axes; a ``caption`` is written under them, inside the figure."""
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=sharex, squeeze=False)[:, 0]
    if caption:
        width = int(figsize[0] * 15.5)
        caption = "\n".join(textwrap.fill(part, width) for part in caption.split("\n"))
        lines = caption.count("\n") + 1
        room = min(0.4, (0.17 * lines + 0.1) / figsize[1])
        fig.get_layout_engine().set(rect=(0.0, room, 1.0, 1.0 - room))
        fig.text(0.01, room - 0.02 / figsize[1], caption, ha="left", va="top", fontsize=_CAPTION_FONTSIZE,
                 color="0.25")
    return fig, list(axes)


def _crashed(s, scenario) -> bool:
    """Whether a flight ended early without a touchdown: a crash (the report cuts a crashed flight there)."""
    return not s.landed and s.end_index < scenario.horizon


def _end_marker(ax, x, y, color, crashed: bool, zorder: float) -> None:
    """A cross at the end of a flight that crashed (no legend entry), above every line."""
    if crashed:
        ax.plot([x], [y], "X", color=color, ms=8, mec="white", mew=0.8, zorder=max(zorder, 8) + 0.5, label="_end")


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


def _draw_deck(ax, deck, x_lo: float, x_hi: float, ground: float) -> None:
    """The terrain (filled down to ``ground``) and the two pads."""
    v = np.asarray(deck.vertices)
    tx = np.concatenate([[x_lo], v[:, 0], [x_hi]])
    ty = np.concatenate([[v[0, 1]], v[:, 1], [v[-1, 1]]])
    ax.fill_between(tx, ground, ty, color="0.85", zorder=1, label="deck")
    ax.plot(tx, ty, color="0.4", lw=1.0, zorder=2)
    for label, pad in (("start pad", deck.start_pad), ("landing pad", deck.landing_pad)):
        h = float(deck.pad_height(pad))
        ax.fill_between([pad.x_m - pad.half_width_m, pad.x_m + pad.half_width_m], h - 1.5, h,
                        color=_PAD_COLORS[label], zorder=3, label=label)


def plot_deck(scenario, paths: Mapping, title: str = "Deck, reference and flights") -> Figure:
    """The deck (terrain filled, pads marked), the reference (dotted) and every pilot's path.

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
    caption = ("Each flight is drawn until its touchdown (a dot), until it hits the deck (a cross), or to the end of "
               "the horizon (a square: still in the air). The reference (dotted) is the path the cost tracks.")
    fig, (ax,) = _figure(figsize=(width_in, max(height_in, 3.0) + 0.3), caption=caption)
    _draw_deck(ax, deck, x_lo, x_hi, ground)
    for name, s in series.items():
        style = pilot_style(name)
        ax.plot(s.x_m, s.y_m, color=colors[name], label=name, **style)
        end = "o" if s.landed else "X" if _crashed(s, scenario) else "s"
        # "Still in the air" is a hollow square under every touchdown and crash (the learned pilot's square
        # hid the autopilot's touchdown beside it); the markers are above every line, the reference's too.
        layer = 10.0 if end == "s" else 11.0
        ax.plot(s.x_m[-1], s.y_m[-1], end, color=colors[name], ms=7 if end != "s" else 6,
                mec=colors[name] if end == "s" else "white", mfc="none" if end == "s" else colors[name],
                mew=1.3 if end == "s" else 0.8, zorder=layer + style["zorder"] / 100.0)
    ax.plot(ref[:, 0], ref[:, 1], ":", color=colors["reference"], lw=1.1, zorder=9, label="reference")
    ax.plot([], [], "o", color="0.3", label="touchdown")
    ax.plot([], [], "X", color="0.3", label="crash")
    ax.plot([], [], "s", color="0.3", ms=6, mfc="none", mew=1.3, label="in the air at the end")
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(ground, y_hi)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", framealpha=0.85)
    return fig


def plot_fan(scenario, fans: Mapping, crashed: Mapping | None = None, max_flights: int = 60) -> Figure:
    """A fan of held-out flights per pilot: one panel each, the deck, the reference and up to
    ``max_flights`` flights of the pilot's policy on held-out wind keys (thin lines; a cross where
    one crashed).

    Args:
        scenario: the scenario flown.
        fans: ``{pilot name: [xs (T+1, n), ...]}``, each flight cut at its crash.
        crashed: ``{pilot name: [bool, ...]}``: which flights crashed (default: none marked).
        max_flights: the most flights drawn per panel.
    """
    if not isinstance(fans, Mapping) or not fans:
        raise ValueError("fans must be a non-empty dict {pilot name: [xs, ...]}.")
    colors = pilot_colors(["reference", *fans])
    v, ref = np.asarray(scenario.deck.vertices), np.asarray(scenario.reference.xy)
    x_lo, x_hi = v[0, 0] - 5.0, v[-1, 0] + 5.0
    ground, y_hi = v[:, 1].min() - 5.0, max(v[:, 1].max(), ref[:, 1].max()) + 15.0
    caption = ("Each panel: one pilot's policy flown on held-out wind keys (thin lines, a cross where a flight hit "
               "the deck); the dotted line is the reference.")
    fig, axes = _figure(nrows=len(fans), figsize=(11.0, 2.1 * len(fans) + 0.6), caption=caption)
    for ax, (name, flights) in zip(axes, fans.items()):
        _draw_deck(ax, scenario.deck, x_lo, x_hi, ground)
        marks = list((crashed or {}).get(name, [False] * len(flights)))
        for xs, hit in list(zip(flights, marks))[:max_flights]:
            xs = np.asarray(xs)
            ax.plot(xs[:, 0], xs[:, 1], color=colors[name], lw=0.6, alpha=0.35, zorder=4)
            if hit:
                ax.plot(xs[-1, 0], xs[-1, 1], "X", color=colors[name], ms=5, mec="white", mew=0.5, zorder=6)
        ax.plot(ref[:, 0], ref[:, 1], ":", color=colors["reference"], lw=1.0, zorder=9)
        rate = f", {100 * np.mean(marks):.0f} % crashed" if marks else ""
        ax.set_title(f"{name}: {min(len(flights), max_flights)} of {len(flights)} held-out flights{rate}",
                     fontsize="small")
        ax.set_xlim(x_lo, x_hi)
        ax.set_ylim(ground, y_hi)
        ax.set_ylabel("y (m)")
    axes[-1].set_xlabel("x (m)")
    return fig


def plot_velocities(scenario, paths: Mapping, show_reference: bool = True) -> Figure:
    """Velocity in x, in y, and its magnitude over time (3 axes; thesis figure 6)."""
    series = _series(scenario, paths)
    colors = pilot_colors(["reference", *series])
    fig, axes = _figure(3, figsize=(10.0, 7.8), caption="Velocity of the centre of mass; the reference's "
                        "(dotted) is that of the path the cost tracks. " + _END_CAPTION)
    if show_reference:
        vr = np.asarray(scenario.reference.vxy)
        tr = np.arange(vr.shape[0]) * scenario.dt_s
        for ax, y in zip(axes, (vr[:, 0], vr[:, 1], np.linalg.norm(vr, axis=1))):
            ax.plot(tr, y, ":", color=colors["reference"], lw=1.1, zorder=9, label="reference")
    for name, s in series.items():
        style = pilot_style(name)
        for ax, y in zip(axes, (s.vx_m_s, s.vy_m_s, s.speed_m_s)):
            ax.plot(s.time_s, y, color=colors[name], label=name, **style)
            _end_marker(ax, s.time_s[-1], y[-1], colors[name], _crashed(s, scenario), style["zorder"])
    for ax, label in zip(axes, ("vx (m/s)", "vy (m/s)", "|v| (m/s)")):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_title("Velocity")
    axes[-1].set_xlabel("time (s)")
    _legend(axes[0])
    return fig


def _time_plot(scenario, series, colors, get, ylabel, title, caption, time_key="time_s", figsize=(10.0, 4.4)):
    fig, (ax,) = _figure(figsize=figsize, caption=caption)
    for name, s in series.items():
        t, y, style = getattr(s, time_key), get(s), pilot_style(name)
        ax.plot(t, y, color=colors[name], label=name, **style)
        if len(t):
            _end_marker(ax, t[-1], y[-1], colors[name], _crashed(s, scenario), style["zorder"])
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    _legend(ax)
    return fig, ax


def _log_floor(values, floor_ratio: float) -> tuple[float, float] | None:
    """``(bottom, top)`` of a log axis over positive ``values``: ``top / floor_ratio`` at the least."""
    v = np.concatenate([np.ravel(x) for x in values]) if values else np.zeros(0)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0:
        return None
    top = float(v.max()) * 1.6
    return max(float(v.min()) * 0.8, top * floor_ratio), top


def plot_deviation(scenario, paths: Mapping) -> Figure:
    """Distance from the reference position over time (thesis figure 8), on a log axis.

    A log axis shows a flight that stays within centimetres of the reference
    and one metres off it in the same figure.
    """
    series = _series(scenario, paths)
    caption = ("Deviation: distance |p - p_ref| of the centre of mass from the reference position at the same "
               "time (log axis; below 1 cm is drawn at the bottom). " + _END_CAPTION)
    fig, ax = _time_plot(scenario, series, pilot_colors(list(series)), lambda s: s.deviation_m,
                         "deviation from reference (m)", "Deviation from the reference", caption)
    span = _log_floor([s.deviation_m for s in series.values()], 1e-6)
    if span is not None:
        ax.set_yscale("log")
        ax.set_ylim(max(span[0], 1e-2), max(span[1], 0.1))
    return fig


def plot_jerk(scenario, paths: Mapping) -> Figure:
    """Jerk magnitude over time (thesis figure 9), on a log axis.

    A hard touchdown or a crash gives a spike hundreds of times the jerk of a
    smooth flight; on a log axis both stay readable (the axis spans at most
    five decades below the highest value).
    """
    series = _series(scenario, paths)
    caption = ("Jerk: |d³p/dt³| of the centre of mass, the third difference of position over dt³ (log axis, so "
               "that a spike at a touchdown or a crash does not flatten the rest). " + _END_CAPTION)
    fig, ax = _time_plot(scenario, series, pilot_colors(list(series)), lambda s: s.jerk_m_s3, "jerk (m/s³)", "Jerk",
                         caption, time_key="jerk_time_s")
    span = _log_floor([s.jerk_m_s3 for s in series.values()], 1e-5)
    if span is not None:  # (no positive jerk at all: left linear)
        ax.set_yscale("log")
        ax.set_ylim(*span)
    return fig


def plot_work(scenario, paths: Mapping) -> Figure:
    """Mechanical work of the thrust and of the torque per time step (2 axes; figures 10-11).

    The legend gives each pilot's energy spent, ``sum |P| dt`` (J); the
    criteria's ``work_thrust_J`` / ``work_torque_J`` are the net work
    ``sum P dt``, where climbing and braking cancel. The caption says both.
    """
    series = _series(scenario, paths)
    colors = pilot_colors(list(series))
    caption = ("Work per step P·dt, with the thrust's power P = T b(θ)·v and the torque's P = τ ω. "
               "\"J spent\" in the legends is the energy spent, Σ|P| dt over the flight; the criteria's "
               "work_thrust_J and work_torque_J are the net work Σ P dt, in which work done and work "
               "recovered (descending, braking) cancel, so they are smaller. " + _END_CAPTION)
    fig, axes = _figure(2, figsize=(10.0, 6.6), caption=caption)
    for name, s in series.items():
        style = pilot_style(name)
        for ax, w, e in ((axes[0], s.work_thrust_J, s.energy_thrust_J), (axes[1], s.work_torque_J, s.energy_torque_J)):
            ax.plot(s.step_time_s, w, color=colors[name], label=f"{name} ({e:.4g} J spent)", **style)
            if len(w):
                _end_marker(ax, s.step_time_s[-1], w[-1], colors[name], _crashed(s, scenario), style["zorder"])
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
    fig, axes = _figure(2, figsize=(10.0, 6.4), caption="θ: the craft's tilt from upright (positive "
                        "counter-clockwise); ω = dθ/dt. " + _END_CAPTION)
    for name, s in series.items():
        style = pilot_style(name)
        for ax, y in ((axes[0], s.theta_rad), (axes[1], s.omega_rad_s)):
            ax.plot(s.time_s, y, color=colors[name], label=name, **style)
            _end_marker(ax, s.time_s[-1], y[-1], colors[name], _crashed(s, scenario), style["zorder"])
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
    caption = ("Real cost: the objective J the optimisers minimise (tracking, effort, smoothness, deck clearance, "
               "landing), of the best flight so far on the real system, against the real trials used (log axis)."
               + (" The oracle optimises on the true simulator: a bound, not a learner." if oracle_cost is not None
                  else ""))
    fig, (ax,) = _figure(figsize=(8.0, 5.2), caption=caption)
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
        style = {k: v for k, v in pilot_style(name).items() if k != "ls"}
        style["lw"] = max(1.4, style["lw"] - 0.8)
        ax.plot(trials, cost, "-o" if trials.size <= 60 else "-", color=colors[name], ms=3.5,
                drawstyle="steps-post", label=name, **style)
    if oracle_cost is not None:
        ax.axhline(float(oracle_cost), ls="--", color=colors["oracle"], lw=1.2, zorder=3, label="oracle")
    ax.set_yscale("log")
    ax.set_xscale(xscale)
    ax.set_xlabel("real trials" + (" (log)" if xscale == "log" else ""))
    ax.set_ylabel("real cost (objective J)")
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
            (those of :data:`~jaxrl_approx.craft.metrics.METRIC_KEYS` first, then any
            other keys), columns the pilots. ``nan`` and ``None`` show as "—".
        title: the figure title.
    """
    if not isinstance(metrics, Mapping) or not metrics:
        raise ValueError("metrics must be a non-empty dict {pilot name: metrics dict}.")
    names = list(metrics)
    first = [k for k in ("real_cost", "expected_cost") if any(k in metrics[n] for n in names)]  # the cost on top
    keys = first + [k for k in METRIC_KEYS if any(k in metrics[n] for n in names)]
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


def save_figure(fig: Figure, path, dpi: int = 150, palette: bool = True) -> Path:
    """Save ``fig`` to ``path`` (format from the suffix, e.g. ``.png``, ``.pdf``, ``.svg``).

    Args:
        fig: a figure from this module.
        path: destination; its directory must exist.
        dpi: resolution of raster formats.
        palette: write a PNG with a palette of 256 colours (about a third of the bytes of full colour; a line
            plot has fewer distinct colours than that, and its antialiased edges lose nothing one sees);
            ``False``: full colour with transparency, as matplotlib writes it.

    Returns:
        The path written.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot save figure to '{path}': directory '{path.parent}' does not exist.")
    if not (palette and path.suffix.lower() == ".png"):
        fig.savefig(path, dpi=dpi)
        return path
    from PIL import Image  # matplotlib's own dependency

    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    buf.seek(0)
    with Image.open(buf) as image:
        flat = image.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    out = io.BytesIO()
    flat.save(out, format="PNG", optimize=True, dpi=(dpi, dpi))
    atomic_write_bytes(path, out.getvalue())
    return path


# -- the pilot's seat ------------------------------------------------------------------------------------------------

_HUD = ("t {t:5.1f} s   thrust {thrust:5.2f} N (trim {trim:5.2f})   tilt {tilt:+5.2f} rad   "
        "speed {speed:4.1f} m/s   {status}")
_STATUS = {"waiting": "press an arrow key to start", "flying": "flying", "crashed": "CRASHED",
           "finished": "end of the horizon", "stopped": "stopped"}


class FlightWindow:
    """The window of ``jaxrl-approx fly``: the deck, the craft, and a :class:`~jaxrl_approx.pilots.KeyboardPilot`.

    Two views: the whole deck with the reference and the path flown (top), and
    the craft close up, the view following it (bottom). Key presses and
    releases go to the seat; :meth:`step` flies one control step and redraws.
    :meth:`show` opens it on screen and steps it in real time; without a
    screen (the Agg backend, in tests) feed it key events and call
    :meth:`step` yourself.

    Args:
        seat: the keyboard pilot, or a function of no arguments that builds it (:meth:`open` then checks the
            screen before building the scenario behind it, which takes seconds).
        figure: the figure to draw in (default: a new one on an Agg canvas).
        view_m: width of the close-up view (m).

    Examples:
        >>> # seat = KeyboardPilot(Scenario.default()); FlightWindow.open(seat).show()
    """

    def __init__(self, seat, figure: Figure | None = None, view_m: float = 60.0):
        from matplotlib.patches import Polygon

        if callable(seat) and not hasattr(seat, "tick"):
            seat = seat()
        self.seat, self.view_m = seat, float(view_m)
        if figure is None:
            figure = Figure(figsize=(12.0, 7.0), layout="constrained")
            FigureCanvasAgg(figure)
        self.fig = figure
        sc = seat.scenario
        v, ref = np.asarray(sc.deck.vertices), np.asarray(sc.reference.xy)
        self.x_lo, self.x_hi = float(min(v[0, 0], ref[:, 0].min())) - 5, float(max(v[-1, 0], ref[:, 0].max())) + 5
        self.ground = float(v[:, 1].min()) - 5
        self.y_hi = float(max(v[:, 1].max(), ref[:, 1].max())) + 10
        self.ax_all, self.ax_near = figure.subplots(2, 1, height_ratios=(1, 2.2))
        for ax in (self.ax_all, self.ax_near):
            _draw_deck(ax, sc.deck, self.x_lo, self.x_hi, self.ground)
            ax.plot(ref[:, 0], ref[:, 1], ":", color="black", lw=1.0, zorder=4)
            ax.set_aspect("equal", adjustable="box")
        self.ax_all.set_xlim(self.x_lo, self.x_hi)
        self.ax_all.set_ylim(self.ground, self.y_hi)
        self.ax_all.set_title("↑/↓ thrust   ←/→ tilt   w/s trim   q stop   (the clock starts at the first key)",
                              fontsize="medium")
        color = PILOT_COLORS["demonstration"]
        self.trails = [ax.plot([], [], color=color, lw=1.6, zorder=6)[0] for ax in (self.ax_all, self.ax_near)]
        self.dot = self.ax_all.plot([], [], "o", color=color, ms=5, zorder=7)[0]
        hull = np.asarray(sc.deck.hull, float)
        centre = hull.mean(axis=0)
        self.body = hull[np.argsort(np.arctan2(*(hull - centre).T[::-1]))]  # the corners in turn
        self.hull = Polygon(self.body, closed=True, fc=color, ec="black", zorder=8)
        self.ax_near.add_patch(self.hull)
        self.flame = self.ax_near.plot([], [], color="tab:orange", lw=3, zorder=7)[0]
        self.hud = self.ax_near.text(0.01, 0.97, "", transform=self.ax_near.transAxes, va="top", family="monospace",
                                     fontsize=9, bbox={"fc": "white", "alpha": 0.85, "ec": "0.6"}, zorder=10)
        canvas = figure.canvas
        self._cids = [canvas.mpl_connect("key_press_event", self.on_press),
                      canvas.mpl_connect("key_release_event", self.on_release),
                      canvas.mpl_connect("close_event", self.on_close)]
        self.timer = None
        self.update()

    # -- events -------------------------------------------------------------
    def on_press(self, event) -> None:
        self.seat.press(event.key)
        if not self.seat.running:
            self.stop()

    def on_release(self, event) -> None:
        self.seat.release(event.key)

    def on_close(self, event=None) -> None:
        """Closing the window stops the flight."""
        if self.seat.running:
            self.seat.press("q")
        self.stop()

    def step(self) -> bool:
        """One control step (when flying) and a redraw; return whether the flight goes on."""
        running = self.seat.tick()
        self.update()
        if not running:
            self.stop()
        return running

    def stop(self) -> None:
        if self.timer is not None:
            self.timer.stop()
        if not self.seat.running:  # nothing is written until the window closes: say so where the pilot looks
            self.ax_all.set_title("flight over: close this window to write the control file", fontsize="medium")
        self.update()

    # -- drawing ------------------------------------------------------------
    def update(self) -> None:
        seat = self.seat
        xs = np.stack(seat.xs)
        x, y, theta = (float(c) for c in seat.state[:3])
        for line in self.trails:
            line.set_data(xs[:, 0], xs[:, 1])
        self.dot.set_data([x], [y])
        c, s = np.cos(theta), np.sin(theta)
        self.hull.set_xy(self.body @ np.array([[c, s], [-s, c]]) + [x, y])
        u = seat.us[-1] if seat.us else np.zeros(2)
        length = 3.0 * float(u[0]) / max(seat.hover_N, 1e-9)
        bottom = np.array([x, y]) + 0.7 * np.array([s, -c])
        self.flame.set_data([bottom[0], bottom[0] + length * s], [bottom[1], bottom[1] - length * c])
        half = self.view_m / 2
        self.ax_near.set_xlim(x - half, x + half)
        self.ax_near.set_ylim(max(self.ground, y - 0.3 * half), max(self.ground, y - 0.3 * half) + 0.6 * half)
        self.hud.set_text(_HUD.format(t=seat.step * seat.scenario.dt_s, thrust=float(u[0]), trim=seat.trim_N,
                                      tilt=theta, speed=float(np.hypot(*seat.state[3:5])),
                                      status=_STATUS.get(seat.status, seat.status)))
        if self.timer is not None:  # on screen; headless, whoever wants a picture draws the canvas
            self.fig.canvas.draw_idle()

    # -- on screen ----------------------------------------------------------
    @staticmethod
    def check_screen() -> None:
        """Raise ``RuntimeError`` when matplotlib has no interactive backend here (no display), naming the backend
        asked for with ``MPLBACKEND`` when matplotlib fell back from it; quick (before anything else is built)."""
        import os

        import matplotlib
        import matplotlib.pyplot  # noqa: F401 - resolves the backend (and falls back when it cannot load)

        backend = str(matplotlib.get_backend()).lower()
        if backend in ("agg", "pdf", "ps", "svg", "cairo", "template") or "inline" in backend:
            asked = os.environ.get("MPLBACKEND", "")
            why = (f"MPLBACKEND={asked} could not be used (is its toolkit installed, and is there a display?), so "
                   f"matplotlib fell back to {backend!r}" if asked and asked.lower() != backend
                   else f"matplotlib's backend is {backend!r}")
            raise RuntimeError(f"no window can open here ({why}); run it on a desktop, or choose a window backend "
                               "with MPLBACKEND=TkAgg (or QtAgg).")

    @classmethod
    def open(cls, seat, view_m: float = 60.0) -> "FlightWindow":
        """A window on screen (``pyplot``), with matplotlib's own keys (``s`` saves, ``q`` quits...) turned off;
        ``seat`` may be a function that builds the seat, called once the screen is known to be there.

        Raises:
            RuntimeError: when matplotlib has no interactive backend here (no display).
        """
        import matplotlib.pyplot as plt

        cls.check_screen()  # quick, before the seat is built (with no display, fly said so after 15 s)
        if callable(seat) and not hasattr(seat, "tick"):
            seat = seat()
        if hasattr(seat, "warm_up"):
            seat.warm_up()  # compile its step once a window is known to open
        fig = plt.figure(figsize=(12.0, 7.0), layout="constrained", num="jaxrl-approx fly")
        manager = fig.canvas.manager
        if getattr(manager, "key_press_handler_id", None) is not None:
            fig.canvas.mpl_disconnect(manager.key_press_handler_id)
        return cls(seat, fig, view_m)

    def show(self, speed: float = 1.0) -> None:
        """Fly in real time (``speed`` times it) until the flight ends and the window is closed."""
        import matplotlib.pyplot as plt

        interval = max(1, round(1000.0 * self.seat.scenario.dt_s / float(speed)))
        self.timer = self.fig.canvas.new_timer(interval=interval)
        self.timer.add_callback(self.step)
        self.timer.start()
        plt.show()
