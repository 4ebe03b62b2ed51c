"""Map file size and save/load time (issue 16 groundwork, vslam.slam.backend.map_io).

    .venv/bin/python benchmarks/bench_map_io.py [--uri URI] [--repeat 5]

Builds a map with the SLAM system (local mapping inline, deterministic) on a short synthetic
sequence, then saves and loads it ``--repeat`` times. Prints the map's size (keyframes,
features, points, observation rows), the file size, the median save and load wall and CPU
times, and, as the reference timed in the same process, the median time of one tracked frame
of that run. Asserts nothing; states the 1-minute load average (the machine is shared).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vslam.io import open_sequence
from vslam.slam.backend.local_mapping import LocalMappingOptions
from vslam.slam.backend.map_io import MapMeta, load_map, save_map
from vslam.slam.settings import Settings
from vslam.slam.system import Slam


def _timed(fn: object, repeat: int) -> tuple[float, float]:
    """(median wall s, median CPU s) of ``repeat`` calls of ``fn()``."""
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()  # type: ignore[operator]
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def main() -> None:
    """Build the map, time save and load, print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uri", default="synthetic:lemniscate?laps=0.05&width=320&height=240")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    seq = open_sequence(args.uri)
    settings = Settings()
    slam = Slam(settings, seq.camera, mapping_options=LocalMappingOptions(threaded=False))
    for frame in seq:
        slam.track(frame)
    slam.close()
    db = slam.mapper.database
    assert db is not None
    meta = MapMeta.of(seq.camera, settings, db, slam.map.map_id, {"uri": args.uri})
    mp = slam.map
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "map.vmap"
        save_w, save_c = _timed(lambda: save_map(path, slam.tracker.maps, meta, db.vocab),
                                args.repeat)
        load_w, load_c = _timed(lambda: load_map(path, expect_camera=seq.camera,
                                                 vocabulary=db.vocab), args.repeat)
        size = path.stat().st_size
    n_feat = sum(k.xy.shape[0] for k in mp.keyframes.values())
    frame_ms = statistics.median(slam.timings["total"])
    print(f"{args.uri}: {len(slam.tracker.maps)} map(s), {mp.n_keyframes} keyframes, "
          f"{n_feat} features, {mp.n_points} live points ({mp.n_point_slots} slots), "
          f"{mp.n_obs_rows} observation rows")
    print(f"file: {size} bytes ({size / 1024:.1f} KiB)")
    print(f"save: {save_w * 1e3:.1f} ms wall, {save_c * 1e3:.1f} ms CPU (median of "
          f"{args.repeat})")
    print(f"load: {load_w * 1e3:.1f} ms wall, {load_c * 1e3:.1f} ms CPU (median of "
          f"{args.repeat}, all checks, BoWs attached)")
    print(f"reference: one tracked frame of this run, median {frame_ms:.1f} ms")
    print(f"load average (1 min): {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
