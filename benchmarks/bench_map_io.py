"""Map file size and save/load time, and the save → localise target (issue 16 item 3).

    .venv/bin/python benchmarks/bench_map_io.py [--uri URI] [--repeat 5]
    .venv/bin/python benchmarks/bench_map_io.py --target [--out DIR] [--reuse] [--concurrent]

Builds a map with the SLAM system (local mapping inline, deterministic) on a short synthetic
sequence, then saves and loads it ``--repeat`` times. Prints the map's size (keyframes,
features, points, observation rows), the file size, the median save and load wall and CPU
times, and, as the reference timed in the same process, the median time of one tracked frame
of that run. Asserts nothing; states the 1-minute load average (the machine is shared).

``--target`` runs the issue's pair instead, as ``vslam run`` does (``run_slam``,
``--deterministic`` unless ``--concurrent``): ``synthetic:lemniscate?laps=1 --save-map M``,
then ``synthetic:lemniscate?laps=0.2&start=0.5&noise_seed=1 --load-map M
--localization-only``, and prints the frame of the first pose, the keyframes added, and the
APE without alignment of both runs (in the map's frame) with their ratio (target ≤ 1.5),
against exact truth and against the INS; ``--reuse`` keeps a map already in ``--out``.
"""

from __future__ import annotations

import argparse
import json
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
from vslam.slam.run import run_slam
from vslam.slam.run_map import MapRunOptions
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


MAPPING = "synthetic:lemniscate?laps=1"
LOCALISE = "synthetic:lemniscate?laps=0.2&start=0.5&noise_seed=1"
FIGURES = ("ape_odom_rmse_noalign_truth", "ape_kf_rmse_noalign_truth", "ape_odom_rmse_noalign",
           "ape_odom_rmse_truth")


def target(out: Path, reuse: bool, deterministic: bool) -> None:
    """The issue's save → localise pair; prints its figures."""
    settings = Settings(deterministic=deterministic)
    path = out / "lemniscate_lap1.vmap"
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    if not (reuse and path.is_file() and (out / "map" / "run.json").is_file()):
        run_slam(MAPPING, settings, out / "map", progress=False, maps=MapRunOptions(save=path))
    t_map = time.perf_counter() - t0
    loc = run_slam(LOCALISE, settings, out / "loc", progress=False,
                   maps=MapRunOptions(load=path, localization_only=True)).summary
    mapping = json.loads((out / "map" / "run.json").read_text())
    print(f"mapping: {MAPPING} ({'deterministic' if deterministic else 'concurrent'}): "
          f"{mapping['frames']} frames, {mapping['keyframes']} keyframes, "
          f"{mapping['map_points']} points, map file {path.stat().st_size / 2**20:.1f} MiB, "
          f"{t_map:.0f} s wall (0 when reused)")
    print(f"localisation: {LOCALISE}: first pose at frame {loc['first_pose_frame']}, "
          f"{loc['tracked_frames']}/{loc['frames']} frames tracked, {loc['lost_frames']} lost, "
          f"{loc['keyframes_created']} keyframes added, {loc['maps']} map(s)")
    for key in FIGURES:
        a, b = mapping.get(key), loc.get(key)
        ratio = f"{b / a:.2f}" if a and b is not None else "n/a"
        print(f"  {key}: mapping {a}, localisation {b}, ratio {ratio}")
    print(f"load average (1 min): {load0:.2f} at the start, {os.getloadavg()[0]:.2f} at the end")


def main() -> None:
    """Build the map, time save and load, print the figures (or run the target pair)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uri", default="synthetic:lemniscate?laps=0.05&width=320&height=240")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--target", action="store_true", help="the save -> localise target pair")
    ap.add_argument("--out", default="bench_map_target", help="with --target: output folder")
    ap.add_argument("--reuse", action="store_true", help="with --target: keep a built map")
    ap.add_argument("--concurrent", action="store_true", help="with --target: default mode")
    args = ap.parse_args()
    if args.target:
        target(Path(args.out), args.reuse, not args.concurrent)
        return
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
