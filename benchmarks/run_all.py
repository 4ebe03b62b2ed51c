"""Run every ``bench_*.py`` script in this folder in turn and let each print its figures.
``bench_slam_memory.py`` (a 10-minute sequence, ~50 min here) and ``bench_lemniscate_loops.py``
(two lemniscate laps with a keyframe probe, ~10 min) are left out; run them alone."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

#: Benchmarks too long for a routine `make bench`.
LONG = frozenset({"bench_slam_memory.py", "bench_lemniscate_loops.py"})


def main() -> int:
    """Run each benchmark script in a fresh module namespace, in name order."""
    here = Path(__file__).parent
    for script in sorted(here.glob("bench_*.py")):
        if script.name in LONG:
            print(f"== {script.name}: skipped (long; run it on its own)", flush=True)
            continue
        print(f"== {script.name}", flush=True)
        runpy.run_path(str(script), run_name="__main__")
    return 0


if __name__ == "__main__":
    sys.exit(main())
