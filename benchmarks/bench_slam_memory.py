"""Memory over a long run: peak RSS and map size against sequence length (issue 5's target).

    nice .venv/bin/python benchmarks/bench_slam_memory.py            # lemniscate, 3 laps ≈ 10 min
    .venv/bin/python benchmarks/bench_slam_memory.py --source 'synthetic:lemniscate?laps=0.5' \\
        --every 500 --no-loop-closure

Streams the sequence (frames are rendered on the fly, never kept), tracks every frame with
the default threaded local mapping, and every ``--every`` frames prints: frames, wall time,
fps, current and peak RSS (and the BA worker process's RSS), live/created/culled keyframes,
live map points, allocated point slots and observation rows (what the map arrays hold, dead
entries included). Bounded memory means RSS and live map size level off while frames keep
growing. Asserts nothing; the machine is shared, so the timing columns are pessimistic.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from typing import Any


def _row(slam: Any, n: int, wall: float, proc: Any) -> dict[str, Any]:
    mp = slam.map
    return {
        "frames": n,
        "wall_s": round(wall, 1),
        "fps": round(n / max(wall, 1e-9), 2),
        "rss_mib": round(proc.memory_info().rss / 2**20, 1),
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        # the local-BA worker process (and any other child)
        "worker_rss_mib": round(
            sum(c.memory_info().rss for c in proc.children(recursive=True)) / 2**20, 1
        ),
        "keyframes": slam.n_keyframes,
        "keyframes_created": slam.n_keyframes_created,
        "keyframes_culled": slam.mapper.culled_keyframes,
        "map_points": slam.n_map_points,
        "point_slots": int(mp.n_point_slots),
        "obs_rows": int(mp.n_obs_rows),
        "maps": slam.n_maps,
        "lost": slam.lost_frames,
        "loops": slam.loops_closed,
    }


def main() -> None:
    """Parse options, run, print one line per checkpoint and a summary."""
    import psutil

    from vslam.io import open_sequence
    from vslam.slam.backend.local_mapping import LocalMappingOptions
    from vslam.slam.settings import Settings, apply_overrides
    from vslam.slam.system import Slam

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--source", default="synthetic:lemniscate?laps=3")
    ap.add_argument("--frames", type=int, default=0, help="stop after N frames (0 = all)")
    ap.add_argument("--every", type=int, default=1000)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--no-loop-closure", action="store_true")
    ap.add_argument("--sync", action="store_true", help="local mapping inline (not threaded)")
    ap.add_argument("--jsonl", help="also append each checkpoint as a JSON line to this file")
    args = ap.parse_args()
    settings = apply_overrides(Settings(), args.overrides)
    if args.no_loop_closure:
        settings = apply_overrides(settings, ["System.LoopClosing=0"])
    proc = psutil.Process()
    rows = []
    with open_sequence(args.source) as seq:
        total = len(seq) if not args.frames else min(len(seq), args.frames)
        print(f"source={args.source} frames={total} ({total / 20.0 / 60.0:.1f} min at 20 Hz) "
              f"mapping={'inline' if args.sync else 'thread'} "
              f"loop_closing={not args.no_loop_closure} {' '.join(args.overrides)}", flush=True)
        slam = Slam(settings, seq.camera,
                    mapping_options=LocalMappingOptions(threaded=not args.sync))
        t0 = time.perf_counter()
        for i, f in enumerate(seq):
            if i >= total:
                break
            slam.track(f)
            n = i + 1
            if n % args.every == 0 or n == total:
                if n == total:
                    slam.flush()
                row = _row(slam, n, time.perf_counter() - t0, proc)
                rows.append(row)
                print(" ".join(f"{k}={v}" for k, v in row.items()), flush=True)
                if args.jsonl:
                    with open(args.jsonl, "a") as fh:
                        fh.write(json.dumps(row) + "\n")
        slam.close()
    if len(rows) >= 2:
        a, b = rows[(len(rows) - 1) // 2], rows[-1]
        print(f"second half: frames x{b['frames'] / a['frames']:.2f}, RSS "
              f"{a['rss_mib']} -> {b['rss_mib']} MiB, live keyframes {a['keyframes']} -> "
              f"{b['keyframes']}, map points {a['map_points']} -> {b['map_points']}", flush=True)
    print(f"(machine: {psutil.cpu_count()} logical cores, load {psutil.getloadavg()[0]:.1f}; "
          "timing figures are pessimistic when other jobs share the cores)", file=sys.stdout)


if __name__ == "__main__":
    main()
