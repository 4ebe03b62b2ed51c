"""A stand-in for ``vslam run`` used only by the tuning tests: exercises the runner's plumbing.

It parses the same arguments, optionally sleeps or fails on request, and writes a ``run.json``
whose figures are a deterministic function of its settings and seed, so tests can check that
every row landed where it belongs. With ``--count-dir DIR`` every execution leaves
``DIR/<token>.start`` (its output folder) before sleeping and ``DIR/<token>.end`` after, so tests
count how often each run really executed and whether a stopped run was cut short.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def figures(settings: dict[str, str], seed: int) -> dict[str, float]:
    """Deterministic fake figures from settings and seed (what the tests re-derive)."""
    nf = float(settings.get("ORBextractor.nFeatures", 1000))
    fast = float(settings.get("ORBextractor.iniThFAST", 20))
    return {
        "ape_kf_rmse": nf / 1e6 + fast / 1e5,
        "ape_odom_rmse": 2 * nf / 1e6 + (seed % 7) / 1e4,
        "rpe_odom_rmse": fast / 1e4,
        "cpu_percent": nf / 100.0,
        "mem_percent": 1.5,
        "fps": 30.0 - nf / 1000.0,
        "loops_closed": 1,
        "seed": seed,
    }


def main() -> int:
    """Parse ``run URI --out DIR --seed S --set K=V …`` and write run.json."""
    p = argparse.ArgumentParser()
    p.add_argument("cmd")
    p.add_argument("uri")
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--max-frames", type=int)
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--sleep", type=float,  # env default: a sleep that is not in the run key
                   default=float(os.environ.get("TUNING_FAKE_SLEEP", "0")))
    p.add_argument("--count-dir", default=None)
    args = p.parse_args()
    settings = dict(s.split("=", 1) for s in args.set)
    count = Path(args.count_dir) if args.count_dir else None
    token = f"{os.getpid()}-{time.time_ns()}"
    if count is not None:
        (count / f"{token}.start").write_text(args.out)
    time.sleep(args.sleep)
    if count is not None:
        (count / f"{token}.end").write_text(args.out)
    if "broken" in args.uri:
        print(f"vslam: error: {args.uri}: sequence not found", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frames = args.max_frames if args.max_frames is not None else 30
    (out / "run.json").write_text(json.dumps({"sequence": args.uri, "frames": frames,
                                              "max_frames": args.max_frames,
                                              **figures(settings, args.seed)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
