"""``reports.plots``: what each figure draws (line data, spans, labels, the Pareto front), read
back from the matplotlib artists rather than pixels, and that each figure is written as a PNG."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pytest
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from reports import plots
from tuning.tables import CellSummary

matplotlib.use("Agg")

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def figures(monkeypatch: pytest.MonkeyPatch) -> list[Figure]:
    """Every figure saved during the test, kept for inspection (the real ``savefig`` runs)."""
    kept: list[Figure] = []
    real_savefig = Figure.savefig

    def keep(fig: Figure, *args: Any, **kwargs: Any) -> None:
        kept.append(fig)
        real_savefig(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    return kept


def _is_png(path: Path) -> bool:
    return path.is_file() and path.read_bytes()[:8] == PNG_MAGIC


def _brute_front(pts: np.ndarray) -> list[bool]:
    """Non-dominated rows by the definition, pair by pair in plain Python."""
    out = []
    for i, p in enumerate(pts):
        dominated = False
        for j, q in enumerate(pts):
            if j != i and q[0] <= p[0] and q[1] <= p[1] and (q[0] < p[0] or q[1] < p[1]):
                dominated = True
        out.append(not dominated)
    return out


def _cell(nf: int, fast: int, depth: int, cpu: float, ape: float,
          truth: float | None = None) -> CellSummary:
    mean = {"cpu_percent": cpu, "ape_odom_mm": ape}
    if truth is not None:
        mean["ape_odom_truth_mm"] = truth
    s = {"ORBextractor.nFeatures": nf, "ORBextractor.iniThFAST": fast, "Stereo.ThDepth": depth}
    return CellSummary(s, f"h{nf}{fast}{depth}", "synthetic:x", 1, 0, mean, {}, ())


# ------------------------------------------------------------------ pareto_front


def test_pareto_front_hand_case_with_ties_and_duplicates() -> None:
    """Hand-worked: (1,5),(2,2),(5,1) form the front; (3,3) is beaten by (2,2); (2,6) by (1,5)
    and (2,2); a duplicate of a front point dominates neither copy; equal x, larger y loses."""
    pts = np.array([[1, 5], [2, 2], [5, 1], [3, 3], [2, 6], [2, 2], [5, 4]], dtype=float)
    np.testing.assert_array_equal(plots.pareto_front(pts),
                                  [True, True, True, False, False, True, False])


def test_pareto_front_equals_the_definition_on_random_points() -> None:
    """Against a pair-by-pair check of dominance on integer points (many ties)."""
    rng = np.random.default_rng(4)
    for n in (1, 2, 7, 40):
        pts = rng.integers(0, 6, (n, 2)).astype(float)
        np.testing.assert_array_equal(plots.pareto_front(pts), _brute_front(pts))


# ------------------------------------------------------------------ pareto_plot


def test_pareto_plot_joins_and_labels_exactly_the_front(tmp_path: Path,
                                                        figures: list[Figure]) -> None:
    """Front by hand: (CPU, APE) = (10,30) (20,20) (40,10) are non-dominated, (30,25) and
    (45,35) are not; the dashed line runs through the front by increasing CPU, only front cells
    get an ``nFeatures/iniThFAST`` label, one scatter series per ThDepth, NaN cells dropped."""
    cells = [_cell(1000, 20, 40, 20.0, 20.0), _cell(2000, 20, 40, 40.0, 10.0),
             _cell(1000, 12, 50, 10.0, 30.0), _cell(2000, 12, 50, 30.0, 25.0),
             _cell(3000, 12, 50, 45.0, 35.0), _cell(3000, 20, 40, math.nan, 5.0)]
    out = plots.pareto_plot(cells, tmp_path / "sub" / "pareto.png")
    assert out == tmp_path / "sub" / "pareto.png" and _is_png(out)
    (ax,) = figures[0].axes
    (front,) = [ln for ln in ax.get_lines() if ln.get_label() == "Pareto front"]
    np.testing.assert_allclose(front.get_xdata(), [10.0, 20.0, 40.0])
    np.testing.assert_allclose(front.get_ydata(), [30.0, 20.0, 10.0])
    assert front.get_linestyle() == "--"
    labels = sorted((t.get_text(), tuple(t.xy)) for t in ax.texts)
    assert labels == [("1000/12", (10.0, 30.0)), ("1000/20", (20.0, 20.0)),
                      ("2000/20", (40.0, 10.0))]
    series = {c.get_label(): c.get_offsets() for c in ax.collections}
    assert set(series) == {"ThDepth 40", "ThDepth 50"}
    np.testing.assert_allclose(series["ThDepth 40"], [[20, 20], [40, 10]])  # NaN CPU dropped
    np.testing.assert_allclose(series["ThDepth 50"], [[10, 30], [30, 25], [45, 35]])
    assert ax.get_xlabel() == "CPU (%)" and ax.get_ylabel() == "APE odometry (mm)"


def test_pareto_plot_auto_uses_exact_truth_when_any_cell_has_it(tmp_path: Path,
                                                                figures: list[Figure]) -> None:
    """With an exact-truth APE present the y values are those, not the INS-scored APE."""
    cells = [_cell(1000, 20, 40, 20.0, 99.0, truth=3.0), _cell(2000, 20, 40, 40.0, 98.0,
                                                               truth=1.0)]
    plots.pareto_plot(cells, tmp_path / "p.png")
    ax = figures[0].axes[0]
    assert ax.get_ylabel() == "APE odometry vs exact truth (mm)"
    np.testing.assert_allclose(np.concatenate([c.get_offsets() for c in ax.collections]),
                               [[20, 3], [40, 1]])
    plots.pareto_plot(cells, tmp_path / "q.png", accuracy="ape_odom_mm")
    assert figures[1].axes[0].get_ylabel() == "APE odometry (mm)"


def test_pareto_plot_without_a_finite_cell_says_so(tmp_path: Path,
                                                   figures: list[Figure]) -> None:
    """No finite (CPU, APE) pair: no points, one 'no successful runs' note, still a PNG."""
    out = plots.pareto_plot([_cell(1000, 20, 40, math.nan, 3.0)], tmp_path / "p.png")
    ax = figures[0].axes[0]
    assert _is_png(out)
    assert not ax.collections and not ax.get_lines()
    assert [t.get_text() for t in ax.texts] == ["no successful runs"]


# ------------------------------------------------------------------ trajectory_topview


def test_topview_lines_are_the_chosen_columns_of_each_trajectory(
        tmp_path: Path, figures: list[Figure]) -> None:
    """Each non-empty trajectory is one line whose data are its columns ``axes`` (x–z here),
    labelled with its pose count; an empty one draws nothing; axes labels name the columns."""
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(30, 3)), rng.normal(size=(12, 3))
    out = plots.trajectory_topview([("truth", a), ("empty", np.zeros((0, 3))), ("slam", b)],
                                   tmp_path / "t.png", title="T", axes=(0, 2))
    assert _is_png(out)
    ax = figures[0].axes[0]
    lines = ax.get_lines()
    assert [ln.get_label() for ln in lines] == ["truth (30)", "slam (12)"]
    np.testing.assert_array_equal(lines[0].get_xdata(), a[:, 0])
    np.testing.assert_array_equal(lines[0].get_ydata(), a[:, 2])
    np.testing.assert_array_equal(lines[1].get_xdata(), b[:, 0])
    np.testing.assert_array_equal(lines[1].get_ydata(), b[:, 2])
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_title()) == ("x (m)", "z (m)", "T")
    assert ax.get_aspect() == 1.0  # equal axes: a top view keeps distances


def test_topview_defaults_to_x_y(tmp_path: Path, figures: list[Figure]) -> None:
    """Without ``axes`` the columns drawn are 0 and 1 (x–y) and the default title is used."""
    xy = np.column_stack([np.arange(5.0), np.arange(5.0) ** 2, -np.arange(5.0)])
    plots.trajectory_topview([("a", xy)], tmp_path / "t.png")
    ax = figures[0].axes[0]
    (ln,) = ax.get_lines()
    np.testing.assert_array_equal(ln.get_ydata(), xy[:, 1])
    assert ax.get_ylabel() == "y (m)" and ax.get_title() == "Trajectories (top view)"


# ------------------------------------------------------------------ error_over_time


def test_error_over_time_starts_at_zero_and_draws_the_rmse(tmp_path: Path,
                                                           figures: list[Figure]) -> None:
    """Times shifted to start at 0; RMSE of (3, 4, 0, 0) is sqrt(25 / 4) = 2.5 by hand."""
    t = np.array([100.0, 100.5, 101.0, 101.5])
    err = np.array([3.0, 4.0, 0.0, 0.0])
    out = plots.error_over_time(t, err, tmp_path / "e.png", "APE (m)", title="run 1")
    assert _is_png(out)
    ax = figures[0].axes[0]
    curve, rmse = ax.get_lines()
    np.testing.assert_allclose(curve.get_xdata(), [0.0, 0.5, 1.0, 1.5])
    np.testing.assert_array_equal(curve.get_ydata(), err)
    np.testing.assert_allclose(rmse.get_ydata(), [2.5, 2.5])
    assert rmse.get_label() == "RMSE 2.5000" and curve.get_label() == "APE (m)"
    assert ax.get_ylabel() == "APE (m)" and ax.get_title() == "run 1"


def test_error_over_time_of_an_empty_series_has_no_rmse(tmp_path: Path,
                                                        figures: list[Figure]) -> None:
    """Zero samples: the (empty) curve only, no RMSE line, still a PNG."""
    out = plots.error_over_time(np.zeros(0), np.zeros(0), tmp_path / "e.png", "APE")
    assert _is_png(out)
    assert [ln.get_label() for ln in figures[0].axes[0].get_lines()] == ["APE"]


# ------------------------------------------------------------------ barrier_plot


def _span_x(patch: Rectangle) -> tuple[float, float]:
    """(left, right) of an axvspan rectangle in data x."""
    return float(patch.get_x()), float(patch.get_x() + patch.get_width())


def test_barrier_plot_shades_each_state_run_once_per_name(tmp_path: Path,
                                                          figures: list[Figure]) -> None:
    """States 0,1,1,0,2,2,0,1 at t = 0..7 s: CAP spans [1,3] and [7,8] (a run ends where the
    next state starts; one on at the last sample is one sample interval wide), BRAKE [4,6];
    the legend names CAP and BRAKE once each however many runs and spans; E is drawn as given;
    the barrier is a line at O."""
    t = np.arange(8.0)
    e1, e2 = 0.01 * t, 0.02 * t
    s1 = np.array([0, 1, 1, 0, 2, 2, 0, 1])
    s2 = np.array([0, 0, 0, 0, 0, 1, 1, 0])  # CAP again in a second run: [5,7]
    out = plots.barrier_plot([("full", t, e1, s1), ("no-nmpc", t, e2, s2)], 0.3,
                             tmp_path / "b.png")
    assert _is_png(out)
    ax = figures[0].axes[0]
    e_lines = [ln for ln in ax.get_lines() if ln.get_label() in ("full", "no-nmpc")]
    np.testing.assert_array_equal(e_lines[0].get_ydata(), e1)
    np.testing.assert_array_equal(e_lines[1].get_ydata(), e2)
    (barrier,) = [ln for ln in ax.get_lines() if ln.get_label().startswith("barrier")]
    np.testing.assert_allclose(barrier.get_ydata(), [0.3, 0.3])
    assert barrier.get_label() == "barrier O = 0.3 m"
    cap_color = to_rgba(plots.STATE_SHADES[1][1], 0.35)
    brake_color = to_rgba(plots.STATE_SHADES[2][1], 0.35)
    spans = [(_span_x(p), p.get_facecolor()) for p in ax.patches if isinstance(p, Rectangle)]
    cap = sorted(x for x, c in spans if np.allclose(c, cap_color))
    brake = sorted(x for x, c in spans if np.allclose(c, brake_color))
    assert cap == [(1.0, 3.0), (5.0, 7.0), (7.0, 8.0)]
    assert brake == [(4.0, 6.0)]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend.count("CAP") == 1 and legend.count("BRAKE") == 1
    assert "SAFE_STOP" not in legend


# ------------------------------------------------------------------ wheel_tracking_plot


def test_wheel_tracking_plot_puts_right_on_top_and_left_below(tmp_path: Path,
                                                              figures: list[Figure]) -> None:
    """Columns are (right, left) as in ``control_loop.plant``: panel 0 draws column 0 of the
    reference (dashed) and the measurement, panel 1 column 1."""
    t = np.linspace(0, 1, 11)
    ref = np.column_stack([np.sin(t), np.cos(t)])
    meas = ref + 0.1
    out = plots.wheel_tracking_plot(t, ref, meas, tmp_path / "w.png")
    assert _is_png(out)
    top, bottom = figures[0].axes
    for ax, k, side in ((top, 0, "right"), (bottom, 1, "left")):
        r, m = ax.get_lines()
        assert side in r.get_label() and side in m.get_label()
        assert r.get_linestyle() == "--"
        np.testing.assert_array_equal(r.get_ydata(), ref[:, k])
        np.testing.assert_array_equal(m.get_ydata(), meas[:, k])
        np.testing.assert_array_equal(m.get_xdata(), t)
    assert bottom.get_xlabel() == "time (s)" and top.get_title() == "Wheel-speed tracking"


def test_every_figure_is_closed_after_saving(tmp_path: Path) -> None:
    """Figures are freed once written (every figure ends in the same save), so a report of
    many runs does not pile them up in pyplot."""
    import matplotlib.pyplot as plt

    before = set(plt.get_fignums())
    t = np.arange(4.0)
    plots.error_over_time(t, t, tmp_path / "e.png", "e")
    plots.wheel_tracking_plot(t, np.ones((4, 2)), np.ones((4, 2)), tmp_path / "w.png")
    assert set(plt.get_fignums()) == before


def test_a_figure_is_freed_when_writing_it_fails(tmp_path: Path) -> None:
    """A plot whose folder cannot be made (a file stands there) raises, and leaves no figure
    open: ``sweep_section`` turns the error into a skip note, so a leak would go unseen."""
    import matplotlib.pyplot as plt

    blocker = tmp_path / "figs"
    blocker.write_text("not a folder")
    before = set(plt.get_fignums())
    fig = plt.figure()
    with pytest.raises(OSError):
        plots._save(fig, blocker / "x.png")
    assert set(plt.get_fignums()) == before
