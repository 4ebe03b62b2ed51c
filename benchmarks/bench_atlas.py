"""Atlas map merging targets (issue 16): tracking lost on purpose, a second map, the merge.

    .venv/bin/python benchmarks/bench_atlas.py                          # the issue's targets
    .venv/bin/python benchmarks/bench_atlas.py --speed 3 --blackout-at 5  # 20 s laps (loaded)
    .venv/bin/python benchmarks/bench_atlas.py --cases clean,blackout --json out.json
    .venv/bin/python benchmarks/bench_atlas.py --cases kitti          # the shared KITTI clip

Cases over ``synthetic:lemniscate?laps=2&speed=S`` (default 0.3 m/s: 198 s laps): ``clean``;
``blackout`` (3 s of black frames from ``--blackout-at`` s, lap 1); ``kidnap`` (the camera
jumps a quarter lap ahead at ``--blackout-at`` s); ``repetitive`` (``preset=repetitive`` with
the same blackout: a merge or loop away from a true revisit would be false); ``kitti`` (the
shared clip, if present). Every run is ``--deterministic`` (seed 0): its accuracy is
repeatable. Per case: maps created / merged / kept at the end, loops closed, the merge's
time against the first true revisit of a first-map place (truth: back within 0.5 m and 15°),
keyframe and final-trajectory APE against exact truth (SE(3) alignment, one for the whole
run) and the ratio to the clean run's, wall and CPU seconds with the load average. Asserts
nothing (the behaviour is tested in tests/slam/places/test_map_merge.py).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
KITTI = ROOT.parent / "shared" / "data" / "kitti_clip"


def first_revisit(gt: Any, before: float, after: float) -> float | None:
    """The first time after ``after`` the true camera is within 0.5 m and 15° of a pose it
    had before ``before`` (a place of the first map); None when it never is."""
    t = gt.timestamps
    old, new = t < before, t > after
    if not old.any() or not new.any():
        return None
    d = np.linalg.norm(gt.positions[new][:, None] - gt.positions[old][None], axis=2)
    f_new = gt.rotations[new].apply([0.0, 0.0, 1.0])
    f_old = gt.rotations[old].apply([0.0, 0.0, 1.0])
    hit = ((d < 0.5) & (f_new @ f_old.T > np.cos(np.radians(15.0)))).any(axis=1)
    return float(t[new][np.argmax(hit)]) if hit.any() else None


def run_case(uri: str, loss: tuple[float, float] | None) -> dict[str, Any]:
    """One deterministic run over ``uri``: the Atlas figures and APE against truth."""
    from vslam.io import open_sequence
    from vslam.metrics import ape
    from vslam.slam.settings import Settings
    from vslam.slam.system import Slam

    w0, c0 = time.perf_counter(), time.process_time()
    with open_sequence(uri) as seq:
        slam = Slam(Settings(deterministic=True), seq.camera, seed=0)
        for f in seq:
            slam.track(f)
        gt = seq.ground_truth
    slam.close()
    merger = slam.map_merger
    events = [] if merger is None else merger.events
    out: dict[str, Any] = {
        "uri": uri,
        "maps_created": slam.maps_created,
        "maps_merged": slam.maps_merged,
        "maps_end": slam.n_maps,
        "new_map_frames": list(slam.tracker.new_map_frames),
        "merges": [
            {"t": e.timestamp, "frame": e.frame_index, "kf": e.current_kf, "with_kf": e.merge_kf,
             "inliers": e.n_inliers, "fused": e.n_fused, "ms": round(e.ms, 1)}
            for e in events
        ],
        "merge_rejected": 0 if merger is None else len(merger.rejected),
        "loops_closed": slam.loops_closed,
        "lost_frames": slam.lost_frames,
        "keyframes": slam.n_keyframes,
        "wall_s": round(time.perf_counter() - w0, 1),
        "cpu_s": round(time.process_time() - c0, 1),
        "load": [round(x, 1) for x in os.getloadavg()],
    }
    if gt is not None:
        out["ape_kf"] = ape(gt, slam.keyframe_trajectory(), align="se3").stats.rmse
        out["ape_final"] = ape(gt, slam.final_trajectory(), align="se3").stats.rmse
        if loss is not None:
            out["first_revisit_t"] = first_revisit(gt, *loss)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the chosen cases and print one line each (and the JSON with ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--speed", type=float, default=0.3, help="m/s (0.3: the default world)")
    ap.add_argument("--laps", type=float, default=2.0)
    ap.add_argument("--blackout-at", type=float, default=30.0, help="s into lap 1")
    ap.add_argument("--blackout-s", type=float, default=3.0)
    ap.add_argument("--cases", default="clean,blackout,kidnap,repetitive")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    base = f"synthetic:lemniscate?laps={args.laps}&speed={args.speed}"
    t0, t1 = args.blackout_at, args.blackout_at + args.blackout_s
    cases: dict[str, tuple[str, tuple[float, float] | None]] = {
        "clean": (base, None),
        "blackout": (f"{base}&blackout={t0}:{t1}", (t0, t1)),
        "kidnap": (f"{base}&kidnap={t0}", (t0, t0)),
        "repetitive": (f"{base}&preset=repetitive&blackout={t0}:{t1}", (t0, t1)),
        "kitti": (f"kitti:{KITTI}#90", None),
    }
    results: dict[str, dict[str, Any]] = {}
    for name in args.cases.split(","):
        uri, loss = cases[name]
        if name == "kitti" and not KITTI.is_dir():
            print(f"{name}: skipped ({KITTI} absent)")
            continue
        r = results[name] = run_case(uri, loss)
        clean = results.get("clean", {}).get("ape_kf")
        if clean and "ape_kf" in r:
            r["ape_kf_ratio"] = r["ape_kf"] / clean
        print(name, json.dumps(r), flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
