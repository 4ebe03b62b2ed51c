"""Cost of the SLAM in the closed loop: per-capture render ms and track ms at 752×480 for
nFeatures 1000 and 2000, the projected wall time of a closed-loop lap with SLAM in the loop,
a demo-sized lap fraction, (``--loop-laps``) one short real closed-loop run fed by SLAM, and
(``--compare-workers``) the demo's closed loop (config full, 0.12 laps, asphalt and soft soil)
with the SLAM inline vs on its background thread: real-time factor, NMPC p50/p99, outcome.

Captures drive the closed loop's lemniscate (``control_loop.reference``) at the cruise speed
from its start. The machine may be shared: the load average is printed, figures are
pessimistic then. Run: ``.venv/bin/python benchmarks/bench_slam_in_loop.py [--captures N]
[--loop-laps F] [--compare-workers [--laps 0.12]]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from control_loop.reference import LemniscateParams, lemniscate_path
from control_loop.slam_source import (
    SlamPoseSource,
    SlamSourceParams,
    control_world,
    received_pose_metrics,
)
from vslam.io.synthetic import SyntheticWorld
from vslam.slam.settings import Settings
from vslam.slam.system import Slam

LP = LemniscateParams()
CURVE = LP.curve()


def _pose(t: float, speed: float = 0.27) -> np.ndarray:
    x, y, a = CURVE.evaluate(np.array([speed * t]))
    return np.array([x[0], y[0], a[0]])


def bench_capture(world: SyntheticWorld, n_features: int, captures: int) -> dict[str, float]:
    """Time ``captures`` frames (every one rendered and tracked) at one nFeatures."""
    src = SlamPoseSource(Slam(Settings(n_features=n_features), world.camera), world, _pose(0.0),
                         SlamSourceParams(queue="independent"))
    c0 = time.process_time()
    w0 = time.perf_counter()
    for k in range(captures):
        t = k / 20.0
        src.measure(t, _pose(t))
    wall = time.perf_counter() - w0
    cpu = time.process_time() - c0
    src.slam.close()
    recs = [r for r in src.records if r.status != "busy"]
    render = np.array([r.render_ms for r in recs])
    track = np.array([r.track_ms for r in recs])
    proc = np.array([r.proc_ms for r in recs])
    m = received_pose_metrics(src)
    return {
        "render_p50": float(np.median(render)), "render_p95": float(np.percentile(render, 95)),
        "track_p50": float(np.median(track)), "track_p95": float(np.percentile(track, 95)),
        "track_mean": float(track.mean()), "render_mean": float(render.mean()),
        "proc_p50": float(np.median(proc)), "proc_p95": float(np.percentile(proc, 95)),
        "proc_mean": float(proc.mean()),
        "wall_per_capture_ms": 1e3 * wall / captures, "cpu_per_capture_ms": 1e3 * cpu / captures,
        "lost": m["lost"], "keyframes": m["keyframes"],
        "pose_ape_rmse_mm": 1e3 * (m["pose_ape_rmse"] or float("nan")),
    }


def short_loop(world: SyntheticWorld, laps: float, config: str, terrain: str,
               pose_timeout_s: float, time_scale: float) -> None:
    """One real closed-loop run with SLAM in the loop (queue "latest")."""
    from control_loop.safety import SafetyParams
    from control_loop.scenarios import run_scenario

    src = SlamPoseSource(Slam(Settings(n_features=2000), world.camera), world,
                         lemniscate_path(LP).start_pose, SlamSourceParams(time_scale=time_scale))
    w0 = time.perf_counter()
    res = run_scenario(terrain, config, pose_source=src, laps=laps,
                       safety_params=SafetyParams(pose_timeout_s=pose_timeout_s))
    wall = time.perf_counter() - w0
    src.slam.close()
    m = received_pose_metrics(src)
    print(f"\nclosed loop {terrain}/{config}, {laps} lap, SLAM nFeatures 2000, queue latest: "
          f"time_scale {time_scale}, pose_timeout {pose_timeout_s} s: "
          f"{res.sim_time_s:.1f} s robot time in {wall:.1f} s wall; completed={res.completed} "
          f"stopped_by={res.stopped_by} max_E={res.max_E:.3f} m rms_E={res.rms_E:.3f} m")
    keys = ("pose_ape_rmse", "pose_ape_se3_rmse", "pose_rpe_rmse", "pose_yaw_rmse_deg",
            "slam_ape_se3_rmse", "captures", "frames", "dropped_busy", "lost", "delivered",
            "keyframes", "maps", "track_ms_p50", "track_ms_p95", "delay_ms_p50", "delay_ms_p95",
            "delay_ms_max")
    print(json.dumps({k: m[k] for k in keys}, indent=1))


def compare_workers(laps: float, configs: list[str], terrains: list[str], time_scale: float,
                    workers: list[str]) -> None:
    """The demo's closed loop fed by SLAM, render + track inline / on a thread / in a worker
    process, one after the other in the same conditions."""
    from control_loop.safety import SafetyParams
    from control_loop.scenarios import run_scenario
    from control_loop.slam_source import make_slam_pose_source

    print(f"\nclosed loop with SLAM ({laps} laps, SLAM defaults, queue latest, time scale "
          f"{time_scale:g}, pose timeout 0.5 s as the CLI):")
    for terrain in terrains:
        for config in configs:
            for worker in workers:
                load0 = os.getloadavg()[0]
                src = make_slam_pose_source(Settings(), params=SlamSourceParams(
                    worker=worker, time_scale=time_scale))  # type: ignore[arg-type]
                w0 = time.perf_counter()
                res = run_scenario(terrain, config, pose_source=src, laps=laps,
                                   safety_params=SafetyParams(pose_timeout_s=0.5))
                wall = time.perf_counter() - w0
                src.close()
                st = src.stats()
                print(f"  {terrain:9s} {config:8s} {worker:6s}: {res.sim_time_s:5.1f} s sim in "
                      f"{wall:5.1f} s wall = {res.sim_time_s / wall:.2f}x real time; NMPC ms "
                      f"p50 {res.nmpc_ms_p50 or float('nan'):.2f} p99 "
                      f"{res.nmpc_ms_p99 or float('nan'):.2f}; completed={res.completed} "
                      f"stopped_by={res.stopped_by} max_E={res.max_E:.3f} m; frames {st.frames}"
                      f"/{st.captures}, delay p50 {st.delay_ms_p50 or float('nan'):.0f} ms, "
                      f"late {st.late} (max {st.late_ms_max:.0f} ms); load "
                      f"{load0:.1f}->{os.getloadavg()[0]:.1f}"
                      + (f"; process start-up {src.slam.startup_s:.1f} s" if worker == "process"
                         else ""), flush=True)


def main() -> None:
    """Parse options, run the benchmarks, print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--captures", type=int, default=150, help="frames per nFeatures setting")
    ap.add_argument("--loop-laps", type=float, default=0.0,
                    help="also run one closed loop of this many laps with SLAM (0: skip)")
    ap.add_argument("--loop-config", default="full")
    ap.add_argument("--loop-terrain", default="asphalt")
    ap.add_argument("--pose-timeout", type=float, default=0.25,
                    help="supervisor's stale-pose timeout for the loop run (s)")
    ap.add_argument("--time-scale", type=float, default=1.0,
                    help="scale on the measured track time for the loop run")
    ap.add_argument("--skip-capture", action="store_true", help="only the loop run")
    ap.add_argument("--compare-workers", action="store_true",
                    help="only the demo loop, SLAM inline vs on its background thread")
    ap.add_argument("--laps", type=float, default=0.12, help="laps for --compare-workers")
    ap.add_argument("--configs", default="full", help="comma list for --compare-workers")
    ap.add_argument("--terrains", default="asphalt,soft-soil",
                    help="comma list for --compare-workers")
    ap.add_argument("--workers", default="inline,thread,process",
                    help="comma list for --compare-workers")
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()}, cpus: {os.cpu_count()}")
    if args.compare_workers:
        compare_workers(args.laps, args.configs.split(","), args.terrains.split(","),
                        args.time_scale, args.workers.split(","))
        return
    w0 = time.perf_counter()
    world = control_world(LP)
    print(f"world build (around the control lemniscate): {time.perf_counter() - w0:.1f} s")
    lap_s = lemniscate_path(LP).duration
    rows = {}
    for nf in () if args.skip_capture else (1000, 2000):
        rows[nf] = r = bench_capture(world, nf, args.captures)
        print(f"\nnFeatures {nf}, 752x480, {args.captures} captures (every frame tracked):")
        print(f"  render ms p50 {r['render_p50']:.1f} p95 {r['render_p95']:.1f}; "
              f"track ms p50 {r['track_p50']:.1f} p95 {r['track_p95']:.1f} "
              f"(mean {r['track_mean']:.1f}); wall/capture {r['wall_per_capture_ms']:.1f} ms, "
              f"process CPU/capture {r['cpu_per_capture_ms']:.1f} ms")
        print(f"  pose-publishing part (track minus keyframe/local BA) ms p50 "
              f"{r['proc_p50']:.1f} p95 {r['proc_p95']:.1f} (mean {r['proc_mean']:.1f})")
        print(f"  lost {r['lost']}, keyframes {r['keyframes']}, received-pose APE "
              f"{r['pose_ape_rmse_mm']:.1f} mm")
    print(f"\nload average after: {os.getloadavg()}")
    print("\nprojection (SLAM work only, excludes the control loop itself; queue 'all'/"
          "'independent' = every capture tracked, 'latest' = at most one frame per "
          "max(50 ms, publishing part)):")
    for nf, r in rows.items():
        per = (r["render_mean"] + r["track_mean"]) / 1e3
        for label, dur in (("3 min lap (3600 captures)", 180.0),
                           (f"reference lap {lap_s:.0f} s ({round(lap_s * 20)} captures)", lap_s)):
            n_all = dur * 20.0
            n_latest = dur / max(0.05, r["proc_mean"] / 1e3)
            print(f"  nF {nf} {label}: every frame {n_all * per / 60:.1f} min; "
                  f"'latest' {n_latest * per / 60:.1f} min")
        frac6 = 300.0 / 6 / (lap_s * 20.0 * per)
        frac6_l = 300.0 / 6 / (lap_s / max(0.05, r["proc_mean"] / 1e3) * per)
        print(f"  nF {nf}: lap fraction for 6 runs in 5 min (SLAM work only): "
              f"{frac6:.3f} of the reference lap (every frame), {frac6_l:.3f} ('latest')")
    if args.loop_laps > 0:
        short_loop(world, args.loop_laps, args.loop_config, args.loop_terrain,
                   args.pose_timeout, args.time_scale)
    world.close()


if __name__ == "__main__":
    main()
