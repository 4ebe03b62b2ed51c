"""Wall time of ``vslam sweep --search optuna --trials 12 --objectives ape,cpu`` with
``--parallel 1`` against ``--parallel K`` (issue 17 item 4: about half with K = 2).

    .venv/bin/python benchmarks/bench_search_parallel.py [--trials 12] [--parallel 2]
        [--run-s 1.0] [--real --max-frames 60]

By default every trial is the tuning tests' fake run (``tests/support/tuning_fake_run.py``) sleeping
``--run-s`` seconds, so the figure measures the search's scheduling (ask/tell, store, optuna
storage), not the machine's spare cores. ``--real`` runs the SLAM itself on a synthetic
sequence: then the ratio also depends on free CPUs (a run uses about two), so the load average
is printed before and after. Each mode runs in a fresh folder; both Pareto fronts are printed.
Asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SEQ = "synthetic:lemniscate?laps=0.2&speed=1&rate=10&width=480&height=320"
SPACE = ("ORBextractor.nFeatures: {low: 500, high: 2000, int: true}\n"
         "ORBextractor.iniThFAST: {low: 7, high: 25, int: true}\n")


def _search(tmp: Path, parallel: int, args: argparse.Namespace) -> tuple[float, str]:
    """One search in its own --out; returns (wall seconds, the front as the CLI printed it)."""
    out = tmp / f"p{parallel}"
    grid = tmp / "space.yaml"
    grid.write_text(SPACE)
    cmd = [sys.executable, "-m", "vslam.cli", "sweep", SEQ, "--grid", str(grid), "--search",
           "optuna", "--trials", str(args.trials), "--parallel", str(parallel),
           "--objectives", "ape,cpu", "--out", str(out)]
    env = dict(os.environ)
    if args.real:
        cmd += ["--max-frames", str(args.max_frames)]
    else:
        cmd += ["--launcher", f"{sys.executable} {ROOT / 'tests/support/tuning_fake_run.py'}"]
        env["TUNING_FAKE_SLEEP"] = str(args.run_s)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"search failed ({done.returncode}): {done.stderr.strip()}")
    front = done.stdout[done.stdout.find("Pareto front"):].strip()
    assert (out / "pareto.png").exists() and (out / "pareto.csv").exists()
    return wall, front


def main() -> int:
    """Run both searches and print their wall times, ratio and the load average."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=12)
    p.add_argument("--parallel", type=int, default=2)
    p.add_argument("--run-s", type=float, default=1.0, help="fake run duration (s)")
    p.add_argument("--real", action="store_true", help="run the real SLAM per trial")
    p.add_argument("--max-frames", type=int, default=60, help="with --real")
    args = p.parse_args()
    mode = f"real SLAM, {args.max_frames} frames" if args.real else f"fake run {args.run_s} s"
    print(f"{args.trials} trials, ape,cpu, {mode}; {os.cpu_count()} CPUs; "
          f"load average before {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        walls = {}
        for k in (1, args.parallel):
            walls[k], front = _search(Path(tmp), k, args)
            print(f"--parallel {k}: {walls[k]:.1f} s wall; load average "
                  f"{os.getloadavg()[0]:.2f}")
            print("  " + front.replace("\n", "\n  "))
    print(f"ratio parallel {args.parallel} / parallel 1: "
          f"{walls[args.parallel] / walls[1]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
