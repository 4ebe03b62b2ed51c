"""Monte-Carlo safety figures of the closed loop: N seeds × terrain × configuration for each
pose source, summarised as ``vslam closed-loop --monte-carlo N`` prints them (max E measured
and true, P(barrier stop) with its Wilson 95 % interval, other stops, worst seed).

    python benchmarks/bench_monte_carlo.py [--n 8] [--laps 0.25] [--sources truth,ins]
        [--workers 2] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rich.console import Console

from control_loop.monte_carlo import McProgress, MonteCarloParams, RunOptions, run_monte_carlo
from control_loop.scenarios import CONFIGS, TERRAINS
from vslam.cli.closed_loop import monte_carlo_table


def main() -> None:
    """Run every pose source's grid and print its table and wall time."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=8, help="seeds per cell")
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--laps", type=float, default=0.25)
    ap.add_argument("--sources", default="truth,ins")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None, help="write monte_carlo_<source>.json here")
    a = ap.parse_args()
    console = Console(width=200)
    for source in a.sources.split(","):
        params = MonteCarloParams(n=a.n, seed=a.seed, terrains=TERRAINS, configs=CONFIGS,
                                  workers=a.workers)
        t0 = time.perf_counter()
        total = len(TERRAINS) * len(CONFIGS) * a.n
        done = 0

        def finished(ev: McProgress, source: str = source, total: int = total) -> None:
            nonlocal done
            if ev.run is not None:
                done += 1
                r = ev.run
                print(f"{source} {done}/{total}: {r.terrain} / {r.config} seed {r.seed} "
                      f"max E {r.max_E:.3f} m, true {r.max_E_true:.3f} m, {r.wall_s:.0f} s",
                      file=sys.stderr, flush=True)

        res = run_monte_carlo(params, RunOptions(pose_source=source, laps=a.laps),
                              on_progress=finished)
        wall = time.perf_counter() - t0
        console.print(monte_carlo_table(res))
        per_run = sum(r.wall_s for r in res.runs) / len(res.runs)
        console.print(f"{source}: {len(res.runs)} runs in {wall:.0f} s wall "
                      f"({per_run:.1f} s per run, {a.workers} workers)\n")
        if a.out:
            Path(a.out).mkdir(parents=True, exist_ok=True)
            res.save(Path(a.out) / f"monte_carlo_{source}.json")


if __name__ == "__main__":
    main()
