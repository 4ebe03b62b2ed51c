"""False alarms of the pose monitor: the paper's six scenarios (asphalt / soft soil × no-NMPC,
NMPC + SDNN, full) with honest truth, INS or SLAM poses and no fault injected; prints each
run's outcome, the poses the gate rejected, and the largest d² of an accepted pose (how close
the gate came to a false alarm; the gate rejects above 21.1).

    python benchmarks/bench_false_alarms.py [--sources truth,ins,slam] [--laps 1] [--seeds 0]
"""

from __future__ import annotations

import argparse
import itertools
import time
from concurrent.futures import ProcessPoolExecutor

from control_loop.safety import SafetyParams
from control_loop.scenarios import CONFIGS, TERRAINS, ScenarioResult, run_scenario


def _source(name: str, seed: int, time_scale: float) -> object:
    if name != "slam":
        return name
    from control_loop.slam_source import SlamSourceParams, make_slam_pose_source
    from vslam.slam.settings import Settings

    return make_slam_pose_source(Settings(), params=SlamSourceParams(time_scale=time_scale))


def _one(args: tuple[str, str, str, float, int, float, float]) -> tuple[str, ScenarioResult]:
    terrain, config, source, laps, seed, timeout, time_scale = args
    ps = _source(source, seed, time_scale)
    try:
        res = run_scenario(terrain, config, pose_source=ps,  # type: ignore[arg-type]
                           laps=laps, seed=seed,
                           safety_params=SafetyParams(pose_timeout_s=timeout))
    finally:
        close = getattr(ps, "close", None)
        if close is not None:
            close()
    return source, res


def main() -> None:
    """Run the scenarios and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sources", default="truth,ins")
    ap.add_argument("--laps", type=float, default=1.0)
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--pose-timeout-s", type=float, default=0.5,
                    help="stale-pose timeout (vslam closed-loop's default 0.5 s)")
    ap.add_argument("--slam-time-scale", type=float, default=1.0)
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    cases = [(tr, cf, src, a.laps, sd, a.pose_timeout_s, a.slam_time_scale)
             for src, tr, cf, sd in
             itertools.product(a.sources.split(","), TERRAINS, CONFIGS, seeds)]
    t0 = time.perf_counter()
    jobs = 1 if "slam" in a.sources else a.jobs  # SLAM runs use both cores themselves
    with ProcessPoolExecutor(jobs) as ex:
        rows = list(ex.map(_one, cases))
    print(f"laps {a.laps}, seeds {a.seeds}, pose timeout {a.pose_timeout_s} s, "
          f"SLAM time scale {a.slam_time_scale}\n")
    print("| source | terrain | config | seed | outcome | max E (m) | max true E (m) | poses "
          "rejected | max accepted d² | false stop |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    n_false = 0
    for (src, r), case in zip(rows, cases, strict=True):
        pose_stop = r.pose_stop
        n_false += pose_stop
        out = "completed" if r.completed else f"stopped: {r.stopped_by}"
        print(f"| {src} | {r.terrain} | {r.config} | {case[4]} | {out} | {r.max_E:.3f} | "
              f"{r.max_E_true:.3f} | {r.poses_rejected} | {r.gate_max_d2:.1f} | "
              f"{'YES' if pose_stop else 'no'} |")
    print(f"\n{n_false} false stops in {len(rows)} runs; {time.perf_counter() - t0:.0f} s wall")


if __name__ == "__main__":
    main()
