"""Every figure renders, with the expected axes, unit labels and legend entries."""

import io
import subprocess
import sys

import numpy as np
import pytest

from jaxrl_approx import Scenario, Trajectory
from jaxrl_approx.craft.metrics import METRIC_KEYS
from jaxrl_approx.report import plotting as P


@pytest.fixture(scope="module")
def sc():
    return Scenario.default()


@pytest.fixture(scope="module")
def paths():
    """Two short hand-made flights: a climb with controls, and a state-only log."""
    K, dt = 60, 0.1
    t = np.arange(K + 1) * dt
    climb = np.column_stack([5 + 2 * t, 0.7 + 3 * t, 0.05 * np.sin(t), np.full(K + 1, 2.0), np.full(K + 1, 3.0),
                             0.05 * np.cos(t)])
    drift = climb.copy()
    drift[:, 0] += 0.5 * t**2
    drift[:, 3] += t
    return {
        "learned": Trajectory(xs=climb, us=np.tile([10.0, 0.01], (K, 1))),
        "someone_else": Trajectory(xs=drift, us=None),
    }


def render(fig):
    fig.canvas.draw()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    assert buf.getvalue()[:4] == b"\x89PNG"


def legend_texts(ax):
    leg = ax.get_legend()
    assert leg is not None
    return [t.get_text() for t in leg.get_texts()]


def test_pilot_colors_are_fixed_for_known_names_and_distinct_for_others():
    c = P.pilot_colors(["x", "learned", "y", "oracle"])
    assert c["learned"] == P.PILOT_COLORS["learned"] and c["oracle"] == P.PILOT_COLORS["oracle"]
    assert c["x"] != c["y"] and {c["x"], c["y"]}.isdisjoint(P.PILOT_COLORS.values())
    assert P.pilot_colors(["x"])["x"] == c["x"]


def test_plot_deck(sc, paths):
    fig = P.plot_deck(sc, paths)
    render(fig)
    (ax,) = fig.axes
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
    names = legend_texts(ax)
    for want in ("deck", "start pad", "landing pad", "reference", "learned", "someone_else"):
        assert want in names
    colors = {line.get_label(): line.get_color() for line in ax.get_lines()}
    assert colors["learned"] == P.PILOT_COLORS["learned"]


def test_plot_velocities(sc, paths):
    fig = P.plot_velocities(sc, paths)
    render(fig)
    assert len(fig.axes) == 3
    assert [ax.get_ylabel() for ax in fig.axes] == ["vx (m/s)", "vy (m/s)", "|v| (m/s)"]
    assert fig.axes[-1].get_xlabel() == "time (s)"
    assert set(legend_texts(fig.axes[0])) == {"reference", "learned", "someone_else"}


@pytest.mark.parametrize("fn, ylabel", [(P.plot_deviation, "(m)"), (P.plot_jerk, "(m/s³)")])
def test_single_axis_time_plots(sc, paths, fn, ylabel):
    fig = fn(sc, paths)
    render(fig)
    (ax,) = fig.axes
    assert ylabel in ax.get_ylabel() and ax.get_xlabel() == "time (s)"
    assert legend_texts(ax) == ["learned", "someone_else"]


def test_plot_work(sc, paths):
    fig = P.plot_work(sc, paths)
    render(fig)
    assert len(fig.axes) == 2
    assert "(J)" in fig.axes[0].get_ylabel() and "torque" in fig.axes[1].get_ylabel()
    texts = legend_texts(fig.axes[0])
    assert texts[0].startswith("learned (") and "J spent" in texts[0]


def test_plot_attitude(sc, paths):
    fig = P.plot_attitude(sc, paths)
    render(fig)
    assert [ax.get_ylabel() for ax in fig.axes] == ["θ (rad)", "ω (rad/s)"]
    assert legend_texts(fig.axes[0]) == ["learned", "someone_else"]


def test_plot_learning_curves():
    curves = {"learned": ([1, 3, 5, 7], [900.0, 200.0, 90.0, 85.0]),
              "model_free": (np.arange(1, 30), np.geomspace(2e3, 3e2, 29))}
    fig = P.plot_learning_curves(curves, oracle_cost=80.0)
    render(fig)
    (ax,) = fig.axes
    assert ax.get_yscale() == "log" and ax.get_xlabel() == "real trials"
    assert legend_texts(ax) == ["learned", "model_free", "oracle"]
    with pytest.raises(ValueError, match="curves\\['bad'\\]"):
        P.plot_learning_curves({"bad": ([1, 2], [1.0])})
    with pytest.raises(ValueError, match="log axis"):
        P.plot_learning_curves({"bad": ([1, 2], [1.0, 0.0])})


def test_plot_metrics_table():
    row = {k: 1.5 for k in METRIC_KEYS} | {"stop_error": False, "collision": True, "work_thrust_J": float("nan")}
    fig = P.plot_metrics_table({"autopilot": row, "oracle": dict(row, collision=False)})
    render(fig)
    table = fig.axes[0].tables[0]
    cells = table.get_celld()
    assert cells[0, 0].get_text().get_text() == "autopilot" and cells[0, 1].get_text().get_text() == "oracle"
    texts = {cells[r, c].get_text().get_text() for (r, c) in cells}
    assert {"collision", "mean jerk (m/s³)", "yes", "no", "—", "1.5"} <= texts


def test_save_figure(tmp_path, sc, paths):
    out = P.save_figure(P.plot_attitude(sc, paths), tmp_path / "a.png", dpi=50)
    assert out.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(FileNotFoundError, match="does not exist"):
        P.save_figure(P.plot_attitude(sc, paths), tmp_path / "missing" / "a.png")


def test_a_palette_png_looks_like_the_full_colour_one_at_a_fraction_of_the_bytes(tmp_path, sc, paths):
    from PIL import Image

    fig = P.plot_attitude(sc, paths)
    small = P.save_figure(fig, tmp_path / "p.png", dpi=80)
    full = P.save_figure(fig, tmp_path / "f.png", dpi=80, palette=False)
    with Image.open(small) as a, Image.open(full) as b:
        assert a.mode == "P" and b.mode == "RGBA" and a.size == b.size
        pa, pb = np.asarray(a.convert("RGB"), float), np.asarray(b.convert("RGB"), float)
    # measured on the default report's eight figures: 0.006-0.09 levels of 255 on average, 99.4-99.97 % of the
    # pixels within 8 levels
    assert np.mean(np.abs(pa - pb)) < 1.0
    assert np.mean(np.max(np.abs(pa - pb), axis=-1) <= 8) > 0.99
    assert small.stat().st_size < 0.6 * full.stat().st_size
    pdf = P.save_figure(fig, tmp_path / "a.pdf")  # other formats as matplotlib writes them
    assert pdf.read_bytes()[:4] == b"%PDF"


def test_bad_paths_are_named(sc):
    with pytest.raises(ValueError, match="non-empty dict"):
        P.plot_deck(sc, {})
    with pytest.raises(TypeError, match=r"paths\['x'\]"):
        P.plot_deck(sc, {"x": np.zeros((3, 6))})


def test_the_package_does_not_import_matplotlib():
    code = "import sys, jaxrl_approx; assert 'matplotlib' not in sys.modules, 'matplotlib imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_learning_curves_log_axis_and_long_curves():
    from jaxrl_approx.report import plotting

    n = np.arange(1, 3001)
    fig = plotting.plot_learning_curves({"model_free": (n, 1000.0 / np.sqrt(n))}, oracle_cost=10.0, xscale="log")
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    assert ax.lines[0].get_marker() in ("None", None, "")
    with pytest.raises(ValueError, match="xscale"):
        plotting.plot_learning_curves({"a": (n, n * 1.0)}, xscale="symlog")


def test_report_figures_draw_every_pilot_and_the_curves_of_those_that_search():
    from test_cli import synthetic_comparison

    from jaxrl_approx import report

    comparison = synthetic_comparison()
    figs = report.figures(comparison)
    assert set(figs) == set(report.FIGURE_STEMS)
    for fig in figs.values():
        render(fig)
    assert legend_texts(figs["learning_curves"].axes[0]) == ["learned"]  # only the pilot that searches
    assert set(legend_texts(figs["deck"].axes[0])) >= {"approx_model", "learned", "autopilot"}
    cells = figs["metrics_table"].axes[0].tables[0].get_celld()
    assert [cells[0, c].get_text().get_text() for c in range(3)] == ["approx_model", "learned", "autopilot"]


# -- figures a reader understands at a glance (issue 13) -----------------------------------------------------------

def test_the_learned_flight_is_drawn_on_top_and_the_oracle_dashed(sc, paths):
    flights = {"oracle": paths["learned"], "learned": paths["learned"], "someone_else": paths["someone_else"]}
    for fig in (P.plot_deck(sc, flights), P.plot_deviation(sc, flights), P.plot_velocities(sc, flights)):
        lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
        learned, oracle, other = lines["learned"], lines["oracle"], lines["someone_else"]
        assert learned.get_zorder() > max(oracle.get_zorder(), other.get_zorder())
        assert learned.get_linewidth() > oracle.get_linewidth()
        assert oracle.get_linestyle() not in ("-", "solid") and learned.get_linestyle() == "-"


def crashed_result(paths, done_at=30):
    from jaxrl_approx import PilotResult
    from jaxrl_approx.systems import Trial

    tr = paths["learned"]
    trial = Trial(index=0, iteration=0, alpha=np.nan, cost=5.0, xs=tr.xs, us=tr.us, done_at=done_at, policy=None)
    return PilotResult("approx_model", None, 5.0, trial.trajectory, [trial])


def test_a_crashed_flight_stops_at_the_crash(sc, paths):
    result = crashed_result(paths)
    assert result.done_at == 30 and result.flight().xs.shape == (31, 6) and result.flight().us.shape == (30, 2)
    fig = P.plot_velocities(sc, {"approx_model": result.flight()})
    (line,) = [ln for ln in fig.axes[0].get_lines() if ln.get_label() == "approx_model"]
    assert line.get_xdata().max() == pytest.approx(30 * sc.dt_s)
    crosses = [ln for ln in fig.axes[0].get_lines() if ln.get_marker() == "X"]
    assert crosses  # no touchdown: the flight ends in a cross
    whole = crashed_result(paths, done_at=None)
    assert whole.flight() is whole.trajectory


def test_a_jerk_spike_does_not_flatten_the_jerk_plot(sc, paths):
    t = np.arange(61) * 0.1
    wavy = paths["learned"].xs.copy()
    wavy[:, 1] += np.sin(t)  # a jerk of |cos t| <= 1 m/s³
    spiky = wavy.copy()
    spiky[40, 1] += 3.0  # one sample 3 m off: a spike of about 3 / dt^3 = 3000 m/s³
    flights = {"learned": Trajectory(xs=wavy, us=None), "someone_else": Trajectory(xs=spiky, us=None)}
    fig = P.plot_jerk(sc, flights)
    render(fig)
    (ax,) = fig.axes
    assert ax.get_yscale() == "log"
    smooth = ax.get_lines()[0].get_ydata()
    bottom, top = ax.get_ylim()
    assert top > 2000.0 and 0 < bottom < np.median(smooth[smooth > 0]) / 3  # the spike and the rest both shown
    assert "log axis" in " ".join(t.get_text() for t in fig.texts)
    assert legend_texts(ax) == ["learned", "someone_else"]


def test_captions_name_the_quantities(sc, paths):
    captions = {name: " ".join(t.get_text() for t in fig.texts) for name, fig in (
        ("work", P.plot_work(sc, paths)), ("deviation", P.plot_deviation(sc, paths)),
        ("curves", P.plot_learning_curves({"learned": ([1, 2], [5.0, 2.0])}, oracle_cost=1.0)))}
    assert "energy spent" in captions["work"] and "net work" in captions["work"]
    assert "|p - p_ref|" in captions["deviation"]
    assert "objective J" in captions["curves"]
    fig = P.plot_learning_curves({"learned": ([1, 2], [5.0, 2.0])})
    assert fig.axes[0].get_ylabel() == "real cost (objective J)"


def test_a_touchdown_is_never_hidden_under_a_square_in_the_air(sc):
    """Issue 36, item 14: the learned pilot's "still in the air" square hid the autopilot's touchdown beside it."""
    K, dt = sc.horizon, 0.1  # the whole horizon: a shorter record that ends in the air would be a crash
    t = np.arange(K + 1) * dt
    landing = np.column_stack([np.full(K + 1, 250.0), 18.7 + 5.03 - 0.5 * t, np.zeros(K + 1), np.zeros(K + 1),
                               np.full(K + 1, -0.5), np.zeros(K + 1)])  # touches down at k = 99
    hovering = landing.copy()
    hovering[:, 1], hovering[:, 4] = 18.7 + 5.03 - 0.5 * np.minimum(t, 9.0), np.where(t < 9.0, -0.5, 0.0)
    fig = P.plot_deck(sc, {"autopilot": Trajectory(xs=landing, us=None), "learned": Trajectory(xs=hovering, us=None)})
    ends = {line.get_marker(): line for line in fig.axes[0].get_lines()
            if line.get_marker() in ("o", "s") and len(line.get_xdata()) == 1}
    assert set(ends) == {"o", "s"}
    assert ends["o"].get_zorder() > ends["s"].get_zorder() > 9  # above the reference line (zorder 9)
    assert ends["s"].get_markerfacecolor() == "none"  # hollow: what lies under it shows
    render(fig)
