"""Fault-injection matrix: every pose fault × configuration × terrain, judged by
:func:`control_loop.faults.run_fault_case` (true error below O, no non-finite command, a
safe stop where the pose cannot be trusted); prints one row per case with the detection time.

    python benchmarks/bench_faults.py [--laps 0.12] [--at 10] [--base truth|ins] [--jobs 2]
"""

from __future__ import annotations

import argparse
import itertools
import time
from concurrent.futures import ProcessPoolExecutor

from control_loop.faults import FAULT_KINDS, FaultCase, FaultSpec, run_fault_case
from control_loop.scenarios import CONFIGS, TERRAINS


def _one(args: tuple[str, str, str, str, float, float]) -> FaultCase:
    terrain, config, kind, base, laps, at = args
    fault = None if kind == "none" else FaultSpec(kind, at)
    return run_fault_case(terrain, config, fault, base=base, laps=laps)


def main() -> None:
    """Run the matrix and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=float, default=0.12)
    ap.add_argument("--at", type=float, default=10.0, help="fault time (s)")
    ap.add_argument("--base", default="truth", choices=("truth", "ins"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--faults", default=",".join(("none", *FAULT_KINDS)))
    a = ap.parse_args()
    kinds = a.faults.split(",")
    cases = [(tr, cf, k, a.base, a.laps, a.at)
             for tr, cf, k in itertools.product(TERRAINS, CONFIGS, kinds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(_one, cases))
    print(f"{a.base} poses, laps {a.laps}, fault at {a.at} s\n")
    print("| terrain | config | fault | expected | outcome | max true E (m) | detected after (s) "
          "| poses rejected | pass |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        det = "–" if r.detection_delay_s is None else f"{r.detection_delay_s:.2f}"
        out = "completed" if r.completed else f"stopped: {r.stopped_by}"
        print(f"| {r.terrain} | {r.config} | {r.fault} | {r.expected} | {out} | "
              f"{r.max_E_true:.3f} | {det} | {r.poses_rejected} | "
              f"{'yes' if r.passed else 'NO: ' + r.why} |")
    n_ok = sum(r.passed for r in rows)
    print(f"\n{n_ok}/{len(rows)} cases pass; {time.perf_counter() - t0:.0f} s wall")


if __name__ == "__main__":
    main()
