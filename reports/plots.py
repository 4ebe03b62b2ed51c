"""Matplotlib figures for the report, each saved as PNG (headless Agg backend)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from tuning.tables import CellSummary, depth_of
from vslam.errors import SettingsError

__all__ = [
    "PLANES",
    "STATE_SHADES",
    "barrier_plot",
    "error_over_time",
    "pareto_front",
    "pareto_plot",
    "plane_axes",
    "trajectory_topview",
    "wheel_tracking_plot",
]


def _save(fig: plt.Figure, path: Path) -> Path:
    """Lay out, write ``fig`` as ``path`` (its folder made) and free it, also when writing
    fails (a report that skips a plot must not keep its figure open): every figure's ending."""
    try:
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path


def pareto_front(points: np.ndarray) -> np.ndarray:
    """Boolean mask of the non-dominated rows of ``points`` (N,2), both columns minimised."""
    pts = np.asarray(points, dtype=float)
    n = len(pts)
    mask = np.ones(n, dtype=bool)
    for i in range(n):
        dominated = np.all(pts <= pts[i], axis=1) & np.any(pts < pts[i], axis=1)
        mask[i] = not dominated.any()
    return mask


_ACCURACY_LABELS = {"ape_odom_mm": "APE odometry (mm)",
                    "ape_odom_truth_mm": "APE odometry vs exact truth (mm)",
                    "ape_kf_mm": "APE keyframes (mm)", "rpe_odom_mm": "RPE odometry (mm)"}


def _depth_order(depth: str) -> tuple[float, str]:
    """Depth labels in numeric order (a non-numeric one last)."""
    try:
        return (float(depth), depth)
    except ValueError:
        return (math.inf, depth)


def pareto_plot(cells: Sequence[CellSummary], path: Path, accuracy: str = "auto") -> Path:
    """Accuracy against CPU % per cell, Pareto-optimal cells joined and labelled.

    ``auto`` uses APE against exact truth when the runs have it (synthetic data: the INS-scored
    APE is dominated by the INS's own noise), else APE odometry against the reference.
    """
    if accuracy == "auto":
        has_truth = any(math.isfinite(c.get("ape_odom_truth_mm")) for c in cells)
        accuracy = "ape_odom_truth_mm" if has_truth else "ape_odom_mm"
    pts = [(c.get("cpu_percent"), c.get(accuracy), c) for c in cells]
    pts = [p for p in pts if math.isfinite(p[0]) and math.isfinite(p[1])]
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    if pts:
        xy = np.array([(p[0], p[1]) for p in pts])
        front = pareto_front(xy)
        # the depth the runs used (alias, spelling and default resolved), as the tables name it
        depth = np.array([depth_of(p[2].settings) for p in pts])
        for d, marker in zip(sorted(set(depth), key=_depth_order), "os^Dv", strict=False):
            sel = depth == d
            ax.scatter(xy[sel, 0], xy[sel, 1], marker=marker, label=f"ThDepth {d}", zorder=3)
        order = np.argsort(xy[front, 0])
        ax.plot(xy[front, 0][order], xy[front, 1][order], "k--", lw=1, label="Pareto front")
        for (x, y, c), on_front in zip(pts, front, strict=True):
            if on_front:
                nf = c.settings.get("ORBextractor.nFeatures", "?")
                fast = c.settings.get("ORBextractor.iniThFAST", "?")
                ax.annotate(f"{nf}/{fast}", (x, y), textcoords="offset points", xytext=(4, 4),
                            fontsize=8)
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no successful runs", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("CPU (%)")
    ax.set_ylabel(_ACCURACY_LABELS.get(accuracy, accuracy))
    ax.set_title("Accuracy vs CPU per grid cell (nFeatures/iniThFAST)")
    ax.grid(alpha=0.3)
    return _save(fig, path)


#: Names of the top-view planes ``--plane`` accepts, as position-column pairs.
PLANES: dict[str, tuple[int, int]] = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def plane_axes(positions: np.ndarray, plane: str = "auto",
               down: np.ndarray | None = None) -> tuple[int, int]:
    """The two position columns a top view shows, in x, y, z order.

    ``plane`` by name, or for ``auto`` the two of largest extent (KITTI's camera frame, y down,
    gives x–z). When the data cannot decide (a nearly straight drive: the two smaller extents
    within a factor of 2) and ``down`` (the world direction of the cameras' y axis, image down)
    is given, the axis most aligned with it is the one left out: a top view looks along gravity.
    """
    if plane != "auto":
        if plane not in PLANES:
            raise SettingsError(f"--plane: expected auto, xy, xz or yz, got {plane!r}")
        return PLANES[plane]
    pos = np.asarray(positions, dtype=float)
    if pos.ndim != 2 or pos.shape[1] < 3 or not len(pos):
        return (0, 1)
    pos = pos[np.isfinite(pos).all(axis=1)]
    if not len(pos):
        return (0, 1)
    extent = np.ptp(pos[:, :3], axis=0)
    order = np.argsort(-extent, kind="stable")
    drop = int(order[2])
    if down is not None and np.all(np.isfinite(down)) and extent[order[1]] < 2 * extent[order[2]]:
        candidates = order[1:]  # the two small axes; the larger one is the path's length
        drop = int(candidates[np.argmax(np.abs(np.asarray(down, dtype=float)[candidates]))])
    a, b = (k for k in range(3) if k != drop)
    return (a, b)


def trajectory_topview(
    trajectories: Sequence[tuple[str, np.ndarray]], path: Path, title: str = "",
    axes: tuple[int, int] = (0, 1),
) -> Path:
    """Top view of several (N,2+) position arrays on the columns ``axes`` (default x–y),
    equal axes; pick ``axes`` with :func:`plane_axes`."""
    i, j = axes
    fig, ax = plt.subplots(figsize=(6.4, 5.0), dpi=120)
    styles = ["k-", "C1.", "C0-", "C3o"]
    for (label, xy), style in zip(trajectories, styles * 3, strict=False):
        xy = np.asarray(xy)
        if len(xy):
            ms = 2 if "." in style else 3
            ax.plot(xy[:, i], xy[:, j], style, ms=ms, lw=1.2, label=f"{label} ({len(xy)})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{'xyz'[i]} (m)")
    ax.set_ylabel(f"{'xyz'[j]} (m)")
    ax.set_title(title or "Trajectories (top view)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def error_over_time(t: np.ndarray, err: np.ndarray, path: Path, label: str,
                    title: str = "") -> Path:
    """One error curve over time with its RMSE as a dashed line."""
    fig, ax = plt.subplots(figsize=(6.4, 3.2), dpi=120)
    t = np.asarray(t) - (t[0] if len(t) else 0.0)
    ax.plot(t, err, lw=1.0, label=label)
    if len(err):
        rmse = float(np.sqrt(np.mean(np.square(err))))
        ax.axhline(rmse, color="C3", ls="--", lw=1, label=f"RMSE {rmse:.4f}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(label)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


#: Supervisor states by code as the closed loop logs them, with the shade used for each.
STATE_SHADES = {1: ("CAP", "#ffe9a8"), 2: ("BRAKE", "#ffb3a7"), 3: ("SAFE_STOP", "#d9534f")}


def barrier_plot(runs: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray]], barrier: float,
                 path: Path, title: str = "") -> Path:
    """E(t) of each run against the barrier O, supervisor states (CAP/BRAKE/STOP) shaded."""
    fig, ax = plt.subplots(figsize=(7.2, 3.6), dpi=120)
    shaded: set[int] = set()
    for label, t, e, state in runs:
        ax.plot(t, e, lw=1.1, label=label)
        state = np.asarray(state).astype(int)
        for code, (name, color) in STATE_SHADES.items():
            on = state == code
            if not on.any():
                continue
            edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
            # a run ends where the next state starts; one still on at the last sample is
            # drawn one sample interval wide (else a stop reached at the end was invisible)
            t_end = float(t[-1]) + (float(t[-1] - t[-2]) if len(t) > 1 else 0.0)
            for a, b in zip(edges[::2], edges[1::2], strict=True):
                ax.axvspan(t[a], t[b] if b < len(t) else t_end, color=color, alpha=0.35, lw=0,
                           label=None if code in shaded else name)
                shaded.add(code)
    ax.axhline(barrier, color="k", ls="--", lw=1.2, label=f"barrier O = {barrier:g} m")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("E(t) = ‖x_msr − xʳ‖ (m)")
    ax.set_title(title or "Tracking error against the safety barrier")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return _save(fig, path)


def wheel_tracking_plot(t: np.ndarray, ref: np.ndarray, meas: np.ndarray, path: Path,
                        title: str = "") -> Path:
    """Right/left wheel-speed reference against measurement."""
    fig, axes = plt.subplots(2, 1, figsize=(7.2, 4.4), dpi=120, sharex=True)
    for k, (ax, side) in enumerate(zip(axes, ("right", "left"), strict=True)):
        ax.plot(t, ref[:, k], "k--", lw=1, label=f"θ̇ʳ {side}")
        ax.plot(t, meas[:, k], lw=1, label=f"θ̇ {side} (measured)")
        ax.set_ylabel("rad/s")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(title or "Wheel-speed tracking")
    return _save(fig, path)
