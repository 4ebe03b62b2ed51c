"""Loop closure end to end: the same sequence with and without loop closing, scored against
exact truth. Prints loops closed, keyframe APE (m and % of path), max |z error| (height drift),
how long tracking was blocked (map-lock wait max, per-frame time p99/max, backpressure), the
loop closer's map-lock holds per section and its unlocked work (verification, pose graph),
with the load average around each run. Nothing is asserted.

    .venv/bin/python benchmarks/bench_loops.py [URI] [--max-frames N] [--set KEY=VALUE ...]
        [--only on|off] [--out DIR] [--seed S]
    .venv/bin/python benchmarks/bench_loops.py --pose-graph 50,200,400,800

Default URI: ``synthetic:lemniscate?laps=1.2`` (the start is revisited after one lap, but
tracking re-associates it: no loop is detected). A sequence that does close a loop:
``synthetic:square-loop?side=6&laps=1.3&speed=1&width=376&height=240`` (~620 frames). A
handicapped front end (e.g. ``--set ORBextractor.nFeatures=400``) makes drift, and so loops,
larger. On the shared 2-core machine a 1.2-lap lemniscate run takes 10-15 min; figures are
pessimistic.

``--pose-graph``: time the essential-graph optimisation (gtsam) on circles of K keyframes
(tree + 3 covisibility edges each + an 8 x 8 loop) and the longest stall it causes in a
thread ticking every 1 ms (gtsam holds the GIL while it solves).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vslam.metrics import ape
from vslam.slam.run import run_slam
from vslam.slam.settings import Settings, apply_overrides


def score(res: Any, gt: Any) -> dict[str, float]:
    """APE of the keyframes against exact truth, its share of the path, max |z error|."""
    a = ape(gt, res.keyframes, align="se3")
    dz = np.abs(a.aligned_estimate.positions[:, 2] - a.reference.positions[:, 2])
    length = float(gt.path_length())
    return {
        "ape_kf_m": float(a.stats.rmse),
        "ape_kf_pct": 100.0 * float(a.stats.rmse) / length,
        "max_abs_z_m": float(dz.max()),
        "path_m": length,
    }


def _capture_slam() -> dict[str, Any]:
    """Make run_slam's Slam reachable after the run (for the per-frame timings)."""
    import vslam.slam.run as run_mod
    from vslam.slam.system import Slam

    box: dict[str, Any] = {}

    class _Captured(Slam):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            box["slam"] = self

    run_mod.Slam = _Captured  # type: ignore[misc]
    return box


def blocking(slam: Any) -> dict[str, Any]:
    """How long tracking was blocked, and the loop closer's lock holds / unlocked work."""
    tm = slam.timings
    total = np.asarray(tm["total"], dtype=np.float64)
    wait = np.asarray(tm["lock_wait"], dtype=np.float64)
    row: dict[str, Any] = {
        "track_ms_p99": float(np.percentile(total, 99)) if total.size else None,
        "track_ms_max": float(total.max()) if total.size else None,
        "lock_wait_ms_max": float(wait.max()) if wait.size else None,
        "backpressure_ms_max": max(tm["backpressure"], default=None),
        "mapper_hold_ms": {k: max(v) for k, v in slam.mapper.lock_ms_by_stage.items() if v},
    }
    lc = slam.loop_closer
    if lc is not None:
        row["closer_hold_ms"] = {k: max(v) for k, v in lc.lock_ms.items() if v}
        row["closer_unlocked_ms"] = {k: max(v) for k, v in lc.unlocked_ms.items() if v}
        row["events"] = [
            (e.current_kf, e.loop_kf, round(e.correction_m, 3), e.n_inliers, round(e.ms, 1))
            for e in lc.events
        ]
    return row


def run(
    uri: str, settings: Settings, out: Path, max_frames: int | None, seed: int | None = None
) -> dict[str, Any]:
    """One run; its summary plus the truth-scored figures and loop-closer details."""
    from vslam.io import open_sequence

    box = _capture_slam()
    load0 = os.getloadavg()[0]
    res = run_slam(uri, settings, out, max_frames=max_frames, progress=False,
                   reference="truth", seed=seed)
    load1 = os.getloadavg()[0]
    with open_sequence(uri) as seq:
        gt = seq.ground_truth
    assert gt is not None
    if max_frames is not None:
        gt = gt[: min(len(gt), max_frames)]
    row = dict(res.summary)
    row.update(score(res, gt))
    row.update(blocking(box["slam"]))
    row["load"] = f"{load0:.1f}-{load1:.1f}"
    return row


def _circle_graph(k: int) -> tuple[tuple[Any, ...], np.ndarray]:
    """Essential graph of k keyframes on a 20 m circle, drifted by up to 0.6 m, with an
    8 x 8 loop between the first and last keyframes; (optimiser args, true T_wc)."""
    from scipy.spatial.transform import Rotation

    from vslam.slam.backend.pose_graph import EDGE_COVIS, EDGE_LOOP, EDGE_TREE, relative_poses

    th = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
    truth = np.tile(np.eye(4), (k, 1, 1))
    truth[:, 0, 3], truth[:, 1, 3] = 20.0 * np.cos(th), 20.0 * np.sin(th)
    truth[:, :3, :3] = Rotation.from_euler("z", th[:, None]).as_matrix()
    drift = truth.copy()
    drift[:, :3, 3] += np.linspace(0.0, 1.0, k)[:, None] * np.array([0.5, -0.3, 0.1])
    ei = np.concatenate([np.arange(k - d) for d in (1, 2, 3, 4)])
    ej = np.concatenate([np.arange(d, k) for d in (1, 2, 3, 4)])
    kind = np.where(ej - ei == 1, EDGE_TREE, EDGE_COVIS)
    init = drift.copy()
    init[k - 8:] = truth[k - 1] @ np.linalg.inv(drift[k - 1]) @ drift[k - 8:]
    li, lj = np.repeat(np.arange(8), 8), np.tile(np.arange(k - 8, k), 8)
    rel = np.concatenate([relative_poses(drift, ei, ej), relative_poses(init, li, lj)])
    args = (init, np.concatenate([ei, li]), np.concatenate([ej, lj]), rel,
            np.concatenate([kind, np.full(len(li), EDGE_LOOP)]), 0)
    return args, truth


def bench_pose_graph(sizes: list[int]) -> None:
    """Print solve time and the longest stall of a 1 ms ticker thread per graph size."""
    from vslam.slam.backend.pose_graph import optimize_essential_graph

    print(f"# essential graph (gtsam LM), load {os.getloadavg()[0]:.1f}")
    print(f"{'keyframes':>10s}{'edges':>8s}{'solve ms':>10s}{'GIL stall ms':>14s}")
    for k in sizes:
        args, _ = _circle_graph(k)
        gaps: list[float] = []
        stop = threading.Event()

        def tick(gaps: list[float] = gaps, stop: threading.Event = stop) -> None:
            last = time.perf_counter()
            while not stop.is_set():
                time.sleep(0.001)
                now = time.perf_counter()
                gaps.append(now - last)
                last = now

        th = threading.Thread(target=tick)
        th.start()
        time.sleep(0.05)
        gaps.clear()
        t0 = time.perf_counter()
        optimize_essential_graph(*args)
        dt = time.perf_counter() - t0
        stop.set()
        th.join()
        print(f"{k:10d}{len(args[1]):8d}{dt * 1e3:10.1f}{max(gaps) * 1e3:14.1f}")


def main() -> None:
    """Parse arguments, run with loop closing on and off, print the comparison."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("uri", nargs="?", default="synthetic:lemniscate?laps=1.2")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--only", choices=["on", "off"], default=None)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--pose-graph", default=None, metavar="K,K,...")
    args = ap.parse_args()
    if args.pose_graph:
        bench_pose_graph([int(k) for k in args.pose_graph.split(",")])
        return
    base = apply_overrides(Settings(), args.set)
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_loops_"))
    rows = {}
    for name, lc in (("on", 1), ("off", 0)):
        if args.only not in (None, name):
            continue
        s = apply_overrides(base, [f"System.LoopClosing={lc}"])
        rows[name] = run(args.uri, s, out / name, args.max_frames, args.seed)
    print(f"# {args.uri} {' '.join(args.set)} (outputs in {out})")
    keys = [
        ("loops_closed", "loops", "{:d}"),
        ("keyframes", "keyframes", "{:d}"),
        ("path_m", "path (m)", "{:.1f}"),
        ("ape_kf_m", "APE KF vs truth (m)", "{:.4f}"),
        ("ape_kf_pct", "APE KF (% of path)", "{:.3f}"),
        ("max_abs_z_m", "max |z error| (m)", "{:.4f}"),
        ("ape_odom_rmse", "APE online (m)", "{:.4f}"),
        ("lock_wait_ms_max", "lock wait max (ms)", "{:.1f}"),
        ("track_ms_p99", "frame p99 (ms)", "{:.1f}"),
        ("track_ms_max", "frame max (ms)", "{:.1f}"),
        ("backpressure_ms_max", "backpressure max (ms)", "{:.1f}"),
        ("place_query_ms_p50", "place query p50 (ms)", "{}"),
        ("loop_ms_p50", "loop closing p50 (ms)", "{}"),
        ("fps", "frames/s", "{}"),
        ("load", "load avg (1 min)", "{}"),
    ]
    print(f"{'':24s}" + "".join(f"{n:>12s}" for n in rows))
    for key, label, fmt in keys:
        cells = []
        for r in rows.values():
            v = r.get(key)
            cells.append("-" if v is None else fmt.format(v))
        print(f"{label:24s}" + "".join(f"{c:>12s}" for c in cells))
    for name, r in rows.items():
        for key in ("mapper_hold_ms", "closer_hold_ms", "closer_unlocked_ms"):
            if r.get(key):
                cells = ", ".join(f"{k} {v:.1f}" for k, v in sorted(r[key].items()))
                print(f"{name} {key}: {cells}")
        if r.get("events"):
            print(f"{name} loops (current, loop kf, correction m, inliers, ms): {r['events']}")
    if "on" in rows and "off" in rows:
        ratio = rows["on"]["ape_kf_m"] / max(rows["off"]["ape_kf_m"], 1e-12)
        print(f"APE KF on / off: {ratio:.2f}")


if __name__ == "__main__":
    main()
