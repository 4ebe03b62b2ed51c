"""Tracking throughput, per-stage timing and local-mapping figures of the stereo SLAM.

    .venv/bin/python benchmarks/bench_slam.py                       # 752×480 planar corridor
    .venv/bin/python benchmarks/bench_slam.py --source kitti:../shared/data/kitti_clip#90
    .venv/bin/python benchmarks/bench_slam.py --source 'synthetic:lemniscate?laps=0.3' --frames 0
    .venv/bin/python benchmarks/bench_slam.py --sync        # local mapping inline, not threaded
    .venv/bin/python benchmarks/bench_slam.py --set ORBextractor.nFeatures=1000 --no-local-ba
    .venv/bin/python benchmarks/bench_slam.py --tracking-split   # pose opt / search / rest

Frames are streamed; only ``Slam.track`` is timed (decoding/rendering is not). Issue 4's
target is ≥ 15 frames/s median at 752×480 with nFeatures 2000; issue 5's that local mapping
never blocks tracking for longer than one frame period. Prints per-frame tracking time
p50/p95/max, the time tracking waited for the map lock and for room in the mapper's queue
(backpressure), local BA and whole local-mapping time
per keyframe, the longest map-lock hold of the mapper, RSS, and issue 19's ORB-SLAM3 stand-in
(1.6 × two sequential ``cv2.ORB_create(nFeatures)`` calls on each pair, timed in the same run
between frames). Asserts nothing.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _stream(source: str, n: int) -> tuple[Iterator[Any], Any, Any, Any]:
    """(frames, camera, ground truth, closer) of a source; ``n`` = 0 means all frames."""
    if source == "planar":
        sys.path.insert(0, str(ROOT))
        from tests.support.slam_planar_world import PlanarCorridor

        n = n or 150
        seq = PlanarCorridor(n=n, step=0.15, seed=0, length=max(40.0, 0.15 * n + 30))
        return iter(seq.frames()), seq.camera, seq.ground_truth, None
    from vslam.io import open_sequence

    cm = open_sequence(source)
    seq = cm.__enter__()

    def frames() -> Iterator[Any]:
        for i, f in enumerate(seq):
            if n and i >= n:
                break
            yield f

    return frames(), seq.camera, seq.ground_truth, cm


def _standin_ms(orb: Any, frame: Any) -> float:
    """Issue 19's ORB-SLAM3 stand-in for one frame: 1.6 x two sequential detectAndCompute."""
    t0 = time.perf_counter()
    orb.detectAndCompute(frame.left, None)
    orb.detectAndCompute(frame.right, None)
    return 1.6e3 * (time.perf_counter() - t0)


class _TrackingSplit:
    """Wall time of tracking's pose optimisation and projection searches per frame (issue 19):
    wraps the names the tracking modules call (the mapper's fuse search is not counted)."""

    def __init__(self) -> None:
        from vslam.slam.frontend import local_map, motion_model, pose_opt

        self.frame = {"pose": 0.0, "search": 0.0}
        self.per_frame: dict[str, list[float]] = {"pose": [], "search": []}
        pose_opt.optimize_pose = self._timed("pose", pose_opt.optimize_pose)
        motion_model.search_by_projection = self._timed("search", motion_model.search_by_projection)
        local_map.search_by_projection = self._timed("search", local_map.search_by_projection)

    def _timed(self, key: str, fn: Any) -> Any:
        def run(*a: Any, **kw: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                self.frame[key] += 1e3 * (time.perf_counter() - t0)
        return run

    def end_frame(self) -> None:
        """Close one frame's sums."""
        for k, v in self.frame.items():
            self.per_frame[k].append(v)
            self.frame[k] = 0.0

    def report(self, track: list[float]) -> None:
        """Print p50/p95 of each part and of the rest of tracking."""
        rest = list(np.subtract(track, np.add(self.per_frame["pose"], self.per_frame["search"])))
        for k, v in (("pose optimisation", self.per_frame["pose"]),
                     ("projection search", self.per_frame["search"]), ("rest of track", rest)):
            print(f"    {k:18s} p50 {np.median(v):6.1f}  p95 {_pct(v, 95):6.1f} ms")


def _pct(v: list[float], q: float) -> float:
    return float(np.percentile(v, q)) if v else float("nan")


def main() -> None:
    """Parse options, run, print the figures."""
    import psutil

    from vslam.slam.backend.local_mapping import LocalMappingOptions
    from vslam.slam.settings import Settings, apply_overrides
    from vslam.slam.system import Slam

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--source", default="planar")
    ap.add_argument("--frames", type=int, default=150, help="0 = the whole sequence")
    ap.add_argument("--set", dest="overrides", action="append",
                    default=["ORBextractor.nFeatures=2000"])
    ap.add_argument("--no-local-ba", action="store_true")
    ap.add_argument("--no-loop-closure", action="store_true")
    ap.add_argument("--sync", action="store_true", help="local mapping inline (not threaded)")
    ap.add_argument("--no-backpressure", action="store_true",
                    help="ORB-SLAM's rule: a full mapper queue drops the keyframe (no waiting)")
    ap.add_argument("--no-standin", action="store_true",
                    help="skip the ORB-SLAM3 stand-in timing (two cv2 ORB calls per frame)")
    ap.add_argument("--ba-in-thread", action="store_true",
                    help="threaded mapping with the BA in the mapper thread, not a worker process")
    ap.add_argument("--tracking-split", action="store_true",
                    help="also time tracking's pose optimisation and projection searches")
    args = ap.parse_args()
    split = _TrackingSplit() if args.tracking_split else None
    frames, camera, gt, closer = _stream(args.source, args.frames)
    settings = apply_overrides(Settings(), args.overrides)
    if args.no_loop_closure:
        settings = apply_overrides(settings, ["System.LoopClosing=0"])
    slam = Slam(settings, camera, local_ba=not args.no_local_ba,
                mapping_options=LocalMappingOptions(threaded=not args.sync,
                                                    ba_process=not args.ba_in_thread,
                                                    backpressure=not args.no_backpressure))
    proc = psutil.Process()
    rss = []
    wall = 0.0
    n = 0
    standin: list[float] = []
    orb = cv2.ORB_create(settings.n_features)
    for f in frames:
        t0 = time.perf_counter()
        slam.track(f)
        wall += time.perf_counter() - t0
        n += 1
        if split is not None:
            split.end_frame()
        rss.append(proc.memory_info().rss / 2**20)
        if not args.no_standin:
            standin.append(_standin_ms(orb, f))
    t0 = time.perf_counter()
    slam.close()
    drain = time.perf_counter() - t0
    if closer is not None:
        closer.__exit__(None, None, None)
    tm = slam.timings
    tot = tm["total"]
    med = float(np.median(tot))
    period = 1000.0 / settings.fps if settings.fps > 0 else None
    print(f"source={args.source} frames={n} size={camera.width}x{camera.height} "
          f"{' '.join(args.overrides)} local_ba={not args.no_local_ba} "
          f"mapping={'inline' if args.sync else 'thread'} "
          f"ba={'inline' if args.sync else 'thread' if args.ba_in_thread else 'process'} "
          f"loop_closing={slam.loop_closer is not None}")
    print(f"throughput: {n / wall:.1f} frames/s overall, "
          f"{1000.0 / med:.1f} frames/s at the median frame time ({med:.1f} ms); "
          f"mapper drained in {drain:.2f} s after the last frame")
    print(f"per frame ms p50/p95/max: total {med:.1f}/{_pct(tot, 95):.1f}/{max(tot):.1f}")
    for k in ("extract", "stereo", "track"):
        v = tm[k]
        print(f"  {k:8s} p50 {np.median(v):6.1f}  p95 {_pct(v, 95):6.1f}  max {max(v):6.1f}")
    if split is not None:
        split.report(tm["track"])
    if standin:
        st = float(np.median(standin))
        print(f"  ORB-SLAM3 stand-in (1.6 x two sequential cv2.ORB_create(nFeatures) calls on the "
              f"same pair, measured after each frame): p50 {st:.1f} ms; ours / stand-in "
              f"{med / st:.2f} (median), {1000.0 * wall / n / float(np.mean(standin)):.2f} (mean)")
    lw = tm["lock_wait"]
    print(f"  waited for the map lock: p50 {_pct(lw, 50):.2f}  p95 {_pct(lw, 95):.2f}  "
          f"max {max(lw) if lw else float('nan'):.1f} ms"
          + (f" (frame period {period:.0f} ms)" if period else ""))
    bp = tm["backpressure"]
    stalled = [x for x in bp if x > 1.0]
    print(f"  waited for room in the mapper's queue: {len(stalled)} of {len(bp)} keyframes "
          f"over 1 ms, max {max(bp) if bp else 0.0:.1f} ms")
    if tm["map"]:
        v = tm["map"]
        print(f"  keyframe insertion in tracking: p50 {np.median(v):.1f}  p95 {_pct(v, 95):.1f}  "
              f"max {max(v):.1f} ms ({len(v)} keyframes)")
    for k, label in (("local_ba", "local BA per keyframe"),
                     ("local_mapping", "local mapping per keyframe"),
                     ("mapping_lock", "longest map-lock hold per keyframe")):
        v = tm[k]
        if v:
            print(f"  {label}: p50 {np.median(v):.1f}  p95 {_pct(v, 95):.1f}  "
                  f"max {max(v):.1f} ms ({len(v)})")
    m = slam.mapper
    for stage, v in m.lock_ms_by_stage.items():
        print(f"    lock hold in {stage:14s}: p50 {np.median(v):6.1f}  p95 {_pct(v, 95):6.1f}  "
              f"max {max(v):6.1f} ms")
    print(f"keyframes live={slam.n_keyframes} created={slam.n_keyframes_created} "
          f"culled={m.culled_keyframes} map_points={slam.n_map_points} "
          f"(triangulated {m.created_points}, culled {m.culled_points}, fused {m.fused_points}) "
          f"lost={slam.lost_frames} relocalisations={slam.relocalizations} "
          f"loops={slam.loops_closed}")
    half = len(rss) // 2
    print(f"RSS: peak {max(rss):.0f} MiB, first half {np.mean(rss[:half]):.0f} MiB, "
          f"second half {np.mean(rss[half:]):.0f} MiB")
    if gt is not None:
        from vslam.metrics import ape

        r = ape(gt, slam.online_trajectory(), align="se3")
        k = ape(gt, slam.keyframe_trajectory(), align="se3")
        print(f"APE rmse odometry {r.stats.rmse:.4f} m, keyframes {k.stats.rmse:.4f} m "
              f"over {gt.path_length():.1f} m (exact ground truth)")
    print(f"(machine: {psutil.cpu_count()} logical cores, load {psutil.getloadavg()[0]:.1f}; "
          "figures are pessimistic when other jobs share the cores)")


if __name__ == "__main__":
    main()
