"""Back-end timings: local BA per keyframe, BoW transform and place-index query, pose graph,
loop verification, global BA (inline and in its background worker process). Prints figures;
nothing is asserted.

    .venv/bin/python benchmarks/bench_backend.py [--quick]

Figures on a shared 2-core machine are pessimistic; the CPU column is process CPU time (what
single-threaded code would take without contention; gtsam/OpenBLAS may use a second thread).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vslam.camera import StereoCamera
from vslam.slam.backend.ba_problem import BAProblem
from vslam.slam.backend.local_ba import bundle_adjust, invert_poses
from vslam.slam.backend.pose_graph import (
    EDGE_COVIS,
    EDGE_LOOP,
    EDGE_TREE,
    optimize_essential_graph,
    relative_poses,
)
from vslam.slam.places.loop_verify import LoopKeyframe, verify_loop
from vslam.slam.places.place_index import PlaceIndex
from vslam.slam.places.vocabulary import Vocabulary

CAM = StereoCamera(fx=450.0, fy=450.0, cx=376.0, cy=240.0, baseline=0.32, width=752, height=480)
SIGMA2 = 1.2 ** (2 * np.arange(8))


def timeit(fn: Callable[[], object], repeat: int) -> tuple[float, float, float]:
    """(median wall, min wall, median process CPU) time in ms over ``repeat`` runs.

    On a shared machine the CPU time is the fairer figure for single-threaded code: it is what
    the wall time would be without contention.
    """
    ts, cs = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
        cs.append((time.process_time() - c0) * 1e3)
    return float(np.median(ts)), float(np.min(ts)), float(np.median(cs))


def ba_problem(n_kf: int, n_pts: int, seed: int = 0) -> dict:
    """Keyframes 0.3 m apart looking at random points, 1 px noise, 20 % mono, 5 % outliers."""
    rng = np.random.default_rng(seed)
    T_wc = np.tile(np.eye(4), (n_kf, 1, 1))
    T_wc[:, 0, 3] = np.arange(n_kf) * 0.3
    pts = np.column_stack(
        [
            rng.uniform(-6, 6 + 0.3 * n_kf, n_pts),
            rng.uniform(-3, 3, n_pts),
            rng.uniform(3, 15, n_pts),
        ]
    )
    T_cw = invert_poses(T_wc)
    kf = np.repeat(np.arange(n_kf), n_pts)
    pt = np.tile(np.arange(n_pts), n_kf)
    pc = np.einsum("mij,mj->mi", T_cw[kf, :3, :3], pts[pt]) + T_cw[kf, :3, 3]
    uvr = CAM.project(pc)
    vis = (pc[:, 2] > 0.5) & (uvr[:, 0] > 0) & (uvr[:, 0] < CAM.width)
    vis &= (uvr[:, 1] > 0) & (uvr[:, 1] < CAM.height) & (uvr[:, 2] > 0)
    kf, pt, uvr = kf[vis], pt[vis], uvr[vis]
    octave = rng.integers(0, 3, len(kf))
    uvr = uvr + rng.normal(0.0, 1.0, uvr.shape) * np.sqrt(SIGMA2[octave])[:, None]
    uvr[rng.random(len(kf)) < 0.2, 2] = -1.0
    bad = rng.random(len(kf)) < 0.05
    uvr[bad, :2] += rng.uniform(20, 40, (bad.sum(), 2))
    T0 = T_wc.copy()
    T0[n_kf // 2, :3, 3] += 0.05
    fixed = np.zeros(n_kf, dtype=bool)
    fixed[:2] = True
    return {
        "camera": CAM,
        "kf_poses_cw": invert_poses(T0),
        "kf_fixed": fixed,
        "points_w": pts + rng.normal(0, 0.05, pts.shape),
        "obs_kf": kf,
        "obs_pt": pt,
        "obs_uvr": uvr,
        "obs_octave": octave,
        "inv_level_sigma2": 1.0 / SIGMA2,
    }


def bench_local_ba(quick: bool) -> None:
    print("## local BA (gtsam LM, 5 + 10 iterations max, Schur ordering)")
    sizes = [(10, 1000)] if quick else [(5, 500), (10, 1000), (15, 1500)]
    for n_kf, n_pts in sizes:
        prob = BAProblem(**{k: v for k, v in ba_problem(n_kf, n_pts).items() if k != "camera"})
        res = bundle_adjust(CAM, prob)
        med, mn, cpu = timeit(lambda p=prob: bundle_adjust(CAM, p), 3 if quick else 5)
        print(
            f"  {n_kf:2d} KF x {n_pts} pts ({prob.n_obs} obs): wall median {med:.0f} ms "
            f"(min {mn:.0f}), CPU {cpu:.0f} ms, {res.iterations} LM iterations, "
            f"rms {res.initial_rms_px:.2f} -> {res.final_rms_px:.2f} px"
        )


def bench_place_index(quick: bool) -> None:
    print("## place index (default vocabulary)")
    vocab = Vocabulary.default()
    rng = np.random.default_rng(0)
    # Keyframe-like descriptor sets: real ORB descriptors are clustered, so draw each keyframe's
    # descriptors near the vocabulary's own words (a few bit flips), 1000 per keyframe.
    leaf_desc = vocab.node_desc[vocab.node_word >= 0]

    def keyframe_desc(n: int = 1000) -> np.ndarray:
        d = leaf_desc[rng.integers(0, len(leaf_desc), n)].copy()
        bits = np.unpackbits(d, axis=1)
        flip = rng.random(bits.shape) < 0.03
        return np.packbits(bits ^ flip, axis=1)

    d = keyframe_desc()
    med, mn, cpu = timeit(lambda: vocab.transform(d), 10)
    print(
        f"  transform 1000 descriptors ({vocab}): wall median {med:.2f} ms (min {mn:.2f}), "
        f"CPU {cpu:.2f} ms"
    )
    d2 = keyframe_desc(2000)
    med, mn, cpu = timeit(lambda: vocab.transform(d2), 10)
    print(
        f"  transform 2000 descriptors: wall median {med:.2f} ms (min {mn:.2f}), CPU {cpu:.2f} ms"
    )
    n_kf = 300 if quick else 1000
    index = PlaceIndex(vocab.n_words)
    bows = [vocab.transform(keyframe_desc())[0] for _ in range(n_kf)]
    t0 = time.perf_counter()
    for i, b in enumerate(bows):
        index.add(i, b)
    add_ms = (time.perf_counter() - t0) * 1e3 / n_kf
    q = vocab.transform(keyframe_desc())[0]
    med, mn, cpu = timeit(lambda: index.query(q, exclude={1, 2, 3}, top=10), 20)
    print(
        f"  {n_kf} keyframes: add {add_ms:.3f} ms/KF; query wall median {med:.2f} ms (min "
        f"{mn:.2f}), CPU {cpu:.2f} ms = {1e3 * med / n_kf:.2f} us per indexed keyframe"
    )


def bench_pose_graph(quick: bool) -> None:
    print("## essential graph (gtsam LM, BetweenFactorPose3, Huber)")
    for n in [40] if quick else [40, 200, 1000]:
        th = np.linspace(0, 2 * np.pi, n, endpoint=False)
        T = np.tile(np.eye(4), (n, 1, 1))
        T[:, 0, 3], T[:, 1, 3] = 20 * np.sin(th), 20 * (1 - np.cos(th))
        T[:, :3, :3] = Rotation.from_euler("z", th[:, None]).as_matrix()
        i = np.arange(n - 1)
        odo = relative_poses(T, i, i + 1)
        odo[:, :3, :3] = odo[:, :3, :3] @ Rotation.from_euler("z", 0.3, degrees=True).as_matrix()
        drift = [T[0]]
        for R in odo:
            drift.append(drift[-1] @ R)
        drift = np.array(drift)
        ci = np.arange(n - 2)
        ei = np.concatenate([i, ci, [n - 1]])
        ej = np.concatenate([i + 1, ci + 2, [0]])
        rel = np.concatenate(
            [odo, relative_poses(drift, ci, ci + 2), relative_poses(T, [n - 1], [0])]
        )
        kind = np.concatenate([np.full(n - 1, EDGE_TREE), np.full(n - 2, EDGE_COVIS), [EDGE_LOOP]])
        args = (drift, ei, ej, rel, kind)
        med, mn, cpu = timeit(lambda a=args: optimize_essential_graph(*a), 3)
        print(
            f"  {n} keyframes, {len(ei)} edges: wall median {med:.1f} ms (min {mn:.1f}), "
            f"CPU {cpu:.1f} ms"
        )


def bench_loop_verify(quick: bool) -> None:
    print("## loop verification (500 points, 100 clutter keypoints per keyframe)")
    rng = np.random.default_rng(0)
    pts = np.column_stack(
        [rng.uniform(-8, 8, 500), rng.uniform(-3, 3, 500), rng.uniform(4, 16, 500)]
    )
    desc = rng.integers(0, 256, (500, 32), dtype=np.uint8)

    def kf(x: float) -> LoopKeyframe:
        pc = pts - np.array([x, 0.0, 0.0])
        uvr = CAM.project(pc) + rng.normal(0, 0.5, (500, 3))
        ok = (uvr[:, 0] > 0) & (uvr[:, 0] < CAM.width) & (uvr[:, 1] > 0) & (uvr[:, 1] < CAM.height)
        z = CAM.bf / (uvr[ok, 0] - uvr[ok, 2])
        return LoopKeyframe(
            uvr[ok, :2], np.zeros(ok.sum(), int), desc[ok], CAM.backproject(uvr[ok, :2], z)
        )

    a, b = kf(0.0), kf(0.5)
    med, mn, cpu = timeit(lambda: verify_loop(CAM, a, b), 3 if quick else 5)
    print(
        f"  verify_loop: wall median {med:.0f} ms (min {mn:.0f}), CPU {cpu:.0f} ms "
        f"(accepted={verify_loop(CAM, a, b).accepted})"
    )


def bench_global_ba(quick: bool) -> None:
    print("## global BA (gtsam LM over every keyframe and point; background = worker process)")
    from vslam.slam.backend.global_ba import GlobalBAParams

    for n_kf, n_pts in [(30, 3000)] if quick else [(30, 3000), (100, 10000)]:
        p = ba_problem(n_kf, n_pts)
        prob = BAProblem(
            iterations=GlobalBAParams().iterations,
            kf_ids=np.arange(n_kf),
            kf_poses_cw=p["kf_poses_cw"],
            kf_fixed=np.arange(n_kf) == 0,
            point_ids=np.arange(n_pts),
            points_w=p["points_w"],
            obs_kf=p["obs_kf"],
            obs_pt=p["obs_pt"],
            obs_uvr=p["obs_uvr"],
            obs_octave=p["obs_octave"],
            obs_row=np.arange(len(p["obs_kf"])),
            inv_level_sigma2=p["inv_level_sigma2"],
        )
        med, _mn, cpu = timeit(lambda pr=prob: bundle_adjust(CAM, pr), 1 if quick else 2)
        print(
            f"  {n_kf} KF x {n_pts} pts ({len(prob.obs_kf)} obs): inline wall {med:.0f} ms, "
            f"CPU {cpu:.0f} ms"
        )
    # Background: what the calling (tracking/mapping) thread pays is the process start and the
    # polls; the problem is sent from a helper thread, the worker's imports and solve run
    # beside it. (GlobalBundleAdjuster.start does the same after map_problem; no Map here.)
    import multiprocessing as mp_
    import threading

    from vslam.slam.backend import global_ba as gmod

    t0 = time.perf_counter()
    ctx = mp_.get_context("spawn")
    parent, child = ctx.Pipe(duplex=True)
    proc = ctx.Process(target=gmod._worker, args=(child,), daemon=True)
    proc.start()
    child.close()
    payload = (CAM, prob)
    threading.Thread(target=gmod._send, args=(parent, payload), daemon=True).start()
    t_start = (time.perf_counter() - t0) * 1e3
    n_polls, worst = 0, 0.0
    while True:
        t1 = time.perf_counter()
        ready = parent.poll(0.0)
        worst = max(worst, (time.perf_counter() - t1) * 1e3)
        n_polls += 1
        if ready:
            break
        time.sleep(0.05)
    t2 = time.perf_counter()
    status, _res = parent.recv()
    recv_ms = (time.perf_counter() - t2) * 1e3
    proc.join()
    print(
        f"  background ({len(prob.kf_ids)} KF): start {t_start:.0f} ms in the caller, result "
        f"after {time.perf_counter() - t0:.1f} s ({status}), worst poll {worst:.2f} ms, "
        f"receive {recv_ms:.1f} ms"
    )


def main() -> None:
    """Run every section."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    args = ap.parse_args()
    bench_local_ba(args.quick)
    bench_place_index(args.quick)
    bench_pose_graph(args.quick)
    bench_loop_verify(args.quick)
    bench_global_ba(args.quick)


if __name__ == "__main__":
    main()
