"""Render speed of the synthetic stereo world: median/p95 per stereo pair at 752×480, 1920×1200.

Prints wall-clock and process-CPU milliseconds per pair (left + right + sensor effects) over
poses along the lemniscate, plus world build time and the machine load, since the machine may
be shared. Run: ``.venv/bin/python benchmarks/bench_render.py [--frames N]``.

With ``--uri`` (repeatable) it times a synthetic sequence's ``frame(i)`` instead (everything a
user pays per pair: terrain pose, light, haze, vibration blur, sensor), e.g.
``--uri 'synthetic:lemniscate' --uri 'synthetic:lemniscate?preset=rough-site'``; the URIs are
timed interleaved, round after round, so machine load hits them alike and their ratio holds.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import cv2
import numpy as np

from vslam.io.sequences import open_sequence
from vslam.io.synthetic import SyntheticWorld, WorldParams, default_camera, lemniscate


def bench(width: int, height: int, frames: int) -> None:
    """Build a world for one resolution and time ``frames`` stereo renders, with the right
    image in a helper thread and without."""
    path = lemniscate()
    t0, c0 = time.perf_counter(), time.process_time()
    first = SyntheticWorld(WorldParams(seed=0), camera=default_camera(width, height))
    build_wall, build_cpu = time.perf_counter() - t0, time.process_time() - c0
    for threads in (True, False):
        world = SyntheticWorld(WorldParams(seed=0), camera=first.camera, scene=first.scene,
                               threads=threads)
        _time(world, path, frames, f"{width}x{height} {'2 threads' if threads else '1 thread '}",
              f"world build {build_wall:.1f} s wall, {build_cpu:.1f} s CPU; "
              f"{world.scene.n_quads} quads")
        world.close()


def _time(world: SyntheticWorld, path: object, frames: int, label: str, extra: str) -> None:
    mats = path.camera_matrices(world.mount)  # type: ignore[attr-defined]
    idx = np.linspace(0, len(mats) - 1, frames).astype(int)
    world.render(mats[0], index=0)  # warm-up
    wall, cpu = [], []
    for i in idx:
        t, c = time.perf_counter(), time.process_time()
        world.render(mats[i], index=int(i))
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    _report(label, wall, cpu, f"{frames} poses; {extra}")


def _report(label: str, wall: list[float], cpu: list[float], extra: str) -> None:
    """Print median and p95 of per-pair wall and process-CPU times (seconds in, ms out)."""
    w, c = np.array(wall) * 1e3, np.array(cpu) * 1e3
    print(f"{label}: stereo pair wall median {np.median(w):.1f} ms, p95 "
          f"{np.percentile(w, 95):.1f} ms | process CPU median {np.median(c):.1f} ms, p95 "
          f"{np.percentile(c, 95):.1f} ms  ({extra})", flush=True)


def bench_uris(uris: list[str], frames: int) -> None:
    """Time ``frame(i)`` of each sequence over ``frames`` indices, the URIs interleaved."""
    seqs = [open_sequence(u) for u in uris]
    calls: list[Callable[[int], object]] = [s.frame for s in seqs]  # type: ignore[attr-defined]
    n = min(len(s) for s in seqs)
    idx = np.linspace(0, n - 1, frames).astype(int)
    wall: list[list[float]] = [[] for _ in uris]
    cpu: list[list[float]] = [[] for _ in uris]
    for k, frame in enumerate(calls):
        t0 = time.perf_counter()
        frame(0)  # builds the world
        print(f"{uris[k]}: world build + first frame {time.perf_counter() - t0:.1f} s",
              flush=True)
    for i in idx:
        for k, frame in enumerate(calls):
            t, c = time.perf_counter(), time.process_time()
            frame(int(i))
            wall[k].append(time.perf_counter() - t)
            cpu[k].append(time.process_time() - c)
    for k, u in enumerate(uris):
        _report(u, wall[k], cpu[k], f"{frames} frames")
    if len(uris) > 1:
        ref = np.median(cpu[0])
        for k in range(1, len(uris)):
            print(f"CPU ratio {uris[k]} / {uris[0]}: {np.median(cpu[k]) / ref:.2f}; wall ratio "
                  f"{np.median(wall[k]) / np.median(wall[0]):.2f}")
    for s in seqs:
        s.close()  # type: ignore[attr-defined]


def main() -> int:
    """Parse options, print load, run the URIs or both resolutions."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--threads", type=int, default=None,
                    help="cv2.setNumThreads value (default: OpenCV's own)")
    ap.add_argument("--uri", action="append", default=[],
                    help="time frame(i) of this synthetic: sequence (repeatable; the first "
                         "is the reference of the printed ratios)")
    args = ap.parse_args()
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    la = os.getloadavg()
    print(f"cpus {os.cpu_count()}, OpenCV threads {cv2.getNumThreads()}, load average "
          f"{la[0]:.2f} {la[1]:.2f} {la[2]:.2f} (figures are pessimistic on a shared machine)")
    if args.uri:
        bench_uris(args.uri, args.frames)
    else:
        bench(752, 480, args.frames)
        bench(1920, 1200, max(20, args.frames // 4))
    la = os.getloadavg()
    print(f"load average after: {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
