"""Timing of ORB extraction and stereo matching at nFeatures 2000 (752×480 and KITTI 1226×370).

Prints the median milliseconds per stage over repeated runs, next to OpenCV's own
``cv2.ORB_create(2000)`` for scale, and the load average (the machine may be shared).
Run: ``.venv/bin/python benchmarks/bench_features.py [--repeats N] [--cv-threads K]``.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from vslam.camera import StereoCamera
from vslam.slam.frontend.features import OrbExtractor, OrbParams
from vslam.slam.frontend.stereo import match_stereo

__all__ = ["main"]

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def textured_pair(shape: tuple[int, int], disparity: float) -> tuple[np.ndarray, np.ndarray]:
    """Multi-scale noise image and its copy shifted by a sub-pixel disparity."""
    rng = np.random.default_rng(0)
    h, w = shape
    acc = np.zeros(shape)
    for cell in (2, 4, 8, 16, 32):
        small = rng.standard_normal((h // cell + 2, w // cell + 2))
        acc += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC) * math.sqrt(cell)
    left = np.clip(128 + 40 * (acc - acc.mean()) / acc.std(), 0, 255).astype(np.uint8)
    m = np.array([[1.0, 0.0, disparity], [0.0, 1.0, 0.0]])
    right = cv2.warpAffine(left, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    return left, right


def median_ms(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median wall and process-CPU time of ``fn`` in ms, after two warm-up calls.

    CPU time counts every thread of the process, so for the 2-thread pair it is the sum of
    both threads' work; on a loaded machine it is the steadier of the two figures.
    """
    fn()
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        c0 = time.process_time()
        t0 = time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def bench(name: str, left: np.ndarray, right: np.ndarray, cam: StereoCamera, repeats: int) -> None:
    """Print the per-stage figures for one stereo pair."""
    ex = OrbExtractor(OrbParams(n_features=2000), left.shape)
    fl, fr = ex.extract_pair(left, right)
    m = match_stereo(fl, fr, None, None, cam, ex.scale_factors)
    t_one = median_ms(lambda: ex.extract(left), repeats)
    t_pair = median_ms(lambda: ex.extract_pair(left, right), repeats)
    t_stereo = median_ms(lambda: match_stereo(fl, fr, None, None, cam, ex.scale_factors), repeats)
    orb = cv2.ORB_create(2000)
    orb_r = cv2.ORB_create(2000)
    pool = ThreadPoolExecutor(1)

    def cv_pair() -> None:
        fut = pool.submit(orb_r.detectAndCompute, right, None)
        orb.detectAndCompute(left, None)
        fut.result()

    t_cv_one = median_ms(lambda: orb.detectAndCompute(left, None), repeats)
    t_cv_pair = median_ms(cv_pair, repeats)
    pool.shutdown()
    print(
        f"-- {name} {left.shape[1]}x{left.shape[0]}: {len(fl)}/{len(fr)} keypoints, "
        f"{m.n_matched} stereo matches   [median wall ms / process CPU ms]"
    )
    rows = [
        ("extract one image", t_one, t_cv_one),
        ("extract pair, 2 threads", t_pair, t_cv_pair),
        ("stereo matching", t_stereo, None),
    ]
    for label, ours, ref in rows:
        line = f"   {label:24s} {ours[0]:7.2f} / {ours[1]:7.2f}"
        if ref is not None:
            line += f"    cv2.ORB_create(2000): {ref[0]:7.2f} / {ref[1]:7.2f}"
        print(line)
    print(f"   {'extract pair + stereo':24s} {t_pair[0] + t_stereo[0]:7.2f} (wall)")
    ex.close()


def main() -> None:
    """Run the benchmark on a synthetic 752×480 pair and, when present, the KITTI clip."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument(
        "--cv-threads",
        type=int,
        default=None,
        help="cv2.setNumThreads for this run (default: keep)",
    )
    args = ap.parse_args()
    if args.cv_threads is not None:
        cv2.setNumThreads(args.cv_threads)
    print(
        f"cpus={os.cpu_count()} cv2 threads={cv2.getNumThreads()} "
        f"load average (1/5/15 min) before: {os.getloadavg()}"
    )
    left, right = textured_pair((480, 752), 17.4)
    cam = StereoCamera(458.654, 457.296, 367.215, 248.375, 0.11, 752, 480)
    bench("synthetic", left, right, cam, args.repeats)
    euroc = SHARED / "euroc_v101_start/mav0"
    if euroc.is_dir():
        name = sorted((euroc / "cam0/data").glob("*.png"))[0].name
        el = cv2.imread(str(euroc / "cam0/data" / name), cv2.IMREAD_GRAYSCALE)
        er = cv2.imread(str(euroc / "cam1/data" / name), cv2.IMREAD_GRAYSCALE)
        bench("EuRoC V1_01 (unrectified, extraction figures only)", el, er, cam, args.repeats)
    kitti = SHARED / "kitti_clip/sequences/90"
    if kitti.is_dir():
        kl = cv2.imread(str(kitti / "image_0/000000.png"), cv2.IMREAD_GRAYSCALE)
        kr = cv2.imread(str(kitti / "image_1/000000.png"), cv2.IMREAD_GRAYSCALE)
        kcam = StereoCamera(
            707.0912, 707.0912, 601.8873, 183.1104, 379.8145 / 707.0912, kl.shape[1], kl.shape[0]
        )
        bench("KITTI 90", kl, kr, kcam, args.repeats)
    print(f"load average (1/5/15 min) after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
