"""The fps cost of ``--deterministic``: the same frames tracked in both modes, twice each.

    .venv/bin/python benchmarks/bench_deterministic.py                   # lemniscate, 0.05 lap
    .venv/bin/python benchmarks/bench_deterministic.py --source kitti:../shared/data/kitti_clip#90
    .venv/bin/python benchmarks/bench_deterministic.py --rounds 3 --frames 100

The sequence is decoded (or rendered) once into memory, then tracked by a fresh ``Slam`` in
the order concurrent, deterministic, concurrent, deterministic, … (interleaved, so a change of
machine load hits both modes alike). Per run: frames/s over ``track`` alone and over
``track`` + ``close`` (the concurrent mapper's and global BA's queued work finished), this
process's CPU seconds (the concurrent mode's BA worker process not counted), the 1-min load
average before the run, keyframes, and the digest of the ``frames.tum`` bytes the run writes
(``run_slam``'s writer; the deterministic runs' must agree, the concurrent runs' may not).
Asserts nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import logging
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from vslam.io import open_sequence, write_trajectory
from vslam.slam.settings import Settings
from vslam.slam.system import Slam


def _frames(source: str, n: int) -> tuple[list[Any], Any]:
    """The first ``n`` frames (0: all) of ``source`` in memory, and its camera."""
    with open_sequence(source) as seq:
        frames = [f for i, f in zip(range(n or len(seq)), seq, strict=False)]
        return frames, seq.camera


def _one_run(frames: list[Any], camera: Any, deterministic: bool, seed: int) -> dict[str, Any]:
    """Track ``frames`` with a fresh system in one mode; its figures."""
    settings = dataclasses.replace(Settings(), deterministic=deterministic)
    load = os.getloadavg()[0]
    cpu0 = time.process_time()
    slam = Slam(settings, camera, seed=seed)
    t0 = time.perf_counter()
    for f in frames:
        slam.track(f)
    t_track = time.perf_counter() - t0
    slam.close(global_ba_wait=300.0)
    t_all = time.perf_counter() - t0
    online = slam.online_trajectory("frames")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frames.tum"
        write_trajectory(online, path, "tum")
        digest = hashlib.sha1(path.read_bytes()).hexdigest()[:12]
    return {
        "mode": slam.mode,
        "fps_track": len(frames) / t_track,
        "fps_with_close": len(frames) / t_all,
        "cpu_s": time.process_time() - cpu0,
        "load1": load,
        "keyframes": slam.n_keyframes_created,
        "tracked": len(online),
        "digest": digest,
    }


def main() -> None:
    """Parse the arguments, run the interleaved rounds, print one line a run and the ratio."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", default="synthetic:lemniscate?laps=0.05")
    ap.add_argument("--frames", type=int, default=0, help="first N frames (0: all)")
    ap.add_argument("--rounds", type=int, default=2, help="runs per mode (default 2)")
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    frames, camera = _frames(args.source, args.frames)
    print(f"{args.source}: {len(frames)} frames in memory, {os.cpu_count()} CPUs")
    runs: list[dict[str, Any]] = []
    for _ in range(args.rounds):
        for det in (False, True):
            r = _one_run(frames, camera, det, args.seed)
            runs.append(r)
            print(f"  {r['mode']:13s} track {r['fps_track']:6.2f} fps, with close "
                  f"{r['fps_with_close']:6.2f} fps, CPU {r['cpu_s']:6.1f} s, load {r['load1']:5.2f}"
                  f", {r['keyframes']} keyframes, {r['tracked']} tracked, frames.tum "
                  f"{r['digest']}")
    by = {m: [r for r in runs if r["mode"] == m] for m in ("concurrent", "deterministic")}
    for key in ("fps_track", "fps_with_close", "cpu_s"):
        c = float(np.median([r[key] for r in by["concurrent"]]))
        d = float(np.median([r[key] for r in by["deterministic"]]))
        print(f"median {key}: concurrent {c:.2f}, deterministic {d:.2f} "
              f"(deterministic / concurrent = {d / c:.2f})")
    digests = {r["digest"] for r in by["deterministic"]}
    print(f"deterministic runs' frames.tum byte-identical: {len(digests) == 1} "
          f"({len(by['deterministic'])} runs)")


if __name__ == "__main__":
    main()
