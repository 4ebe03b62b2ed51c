"""Start-up of ``vslam run``: seconds from the process's start to the import, the parser, the
SLAM built, the first frame read and the first pose (issue 19: ≤ 2 s on a warm cache).

Each repeat is a fresh process running the real CLI (``vslam.cli.main.main``) on a short run;
an import hook stamps the moments inside it without changing what is imported when. The first
repeat may pay numba's compilation (``--cold`` points numba at an empty cache to measure that);
the later ones are the warm-cache figure. ``first_pose_s`` is also read back from the run's
``run.json``. The load average is printed beside the figures (the machine is shared).
Run: ``.venv/bin/python benchmarks/bench_startup.py [--uri URI] [--repeats N] [--cold]
[--root TREE]`` (``--root``: another source tree, e.g. a ``git worktree`` of an older commit,
for a before/after in the same session).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["main"]

ROOT = Path(__file__).resolve().parents[1]
KITTI = ROOT.parent / "shared" / "data" / "kitti_clip"

#: What runs in the child: stamps (seconds since the process was created) at each moment.
_DRIVER = r'''
import json, sys, time
import os
def _age():
    """Seconds since this process started (/proc: uptime minus the start tick, 10 ms steps)."""
    with open("/proc/self/stat") as f:
        start = int(f.read().rsplit(")", 1)[1].split()[19]) / os.sysconf("SC_CLK_TCK")
    with open("/proc/uptime") as f:
        return float(f.read().split()[0]) - start
T0 = time.time() - _age()
marks = {"interpreter": round(time.time() - T0, 3)}
def mark(name):
    marks.setdefault(name, round(time.time() - T0, 3))
import importlib.abc, importlib.machinery
class _Hook(importlib.abc.MetaPathFinder):
    """Wraps Slam once vslam.slam.system is loaded (its import stays where the CLI puts it)."""
    def find_spec(self, name, path, target=None):
        if name != "vslam.slam.system":
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        run = spec.loader.exec_module
        def exec_module(module):
            mark("slam_import_start")
            run(module)
            mark("slam_imported")
            cls = module.Slam
            init, track = cls.__init__, cls.track
            def init_(self, *a, **k):
                mark("slam_init_start")
                init(self, *a, **k)
                mark("slam_built")
            def track_(self, frame):
                mark("first_frame_read")
                pose = track(self, frame)
                if pose is not None and "first_pose" not in marks:
                    mark("first_pose")
                    t = os.times()
                    marks["cpu_first_pose"] = round(t.user + t.system, 3)
                return pose
            cls.__init__, cls.track = init_, track_
        spec.loader.exec_module = exec_module
        return spec
sys.meta_path.insert(0, _Hook())
import importlib
cli = importlib.import_module("vslam.cli.main")
mark("cli_imported")
build = cli.build_parser
def build_(*a, **k):
    p = build(*a, **k)
    mark("parser_built")
    return p
cli.build_parser = build_
code = cli.main(sys.argv[1:])
mark("exit")
print("MARKS " + json.dumps(marks))
sys.exit(code)
'''

ORDER = ["interpreter", "cli_imported", "parser_built", "slam_import_start", "slam_imported",
         "slam_init_start", "slam_built", "first_frame_read", "first_pose", "cpu_first_pose",
         "exit"]


def run_once(uri: str, frames: int, env: dict[str, str], root: Path) -> dict[str, float]:
    """One fresh ``vslam run`` process; its marks, ``first_pose_s`` from run.json, wall and CPU."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-c", _DRIVER, "run", uri, "--out", str(out),
               "--max-frames", str(frames), "--quiet"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=root, check=False)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise SystemExit(f"bench_startup: the run failed:\n{proc.stderr}")
        line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("MARKS "))
        marks: dict[str, float] = json.loads(line[len("MARKS "):])
        summary = json.loads((out / "run.json").read_text())
    marks["run_json_first_pose_s"] = summary.get("first_pose_s", float("nan"))
    marks["wall_outside"] = round(wall, 3)
    return marks


def main(argv: list[str] | None = None) -> None:
    """Print each repeat's marks and the median of the warm repeats."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uri", default=f"kitti:{KITTI}#90")
    ap.add_argument("--frames", type=int, default=5, help="frames per run")
    ap.add_argument("--repeats", type=int, default=4, help="processes (the first may be cold)")
    ap.add_argument("--cold", action="store_true",
                    help="first repeat with an empty numba cache (compiles every kernel)")
    ap.add_argument("--root", type=Path, default=ROOT, help="source tree to run")
    args = ap.parse_args(argv)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(args.root.resolve()) + os.pathsep + env.get("PYTHONPATH", "")
    cache = tempfile.mkdtemp(prefix="numba-cache-") if args.cold else None
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = cache
    runs = []
    print(f"tree: {args.root.resolve()}  load average before: {os.getloadavg()[0]:.2f}  "
          f"cpus: {os.cpu_count()}")
    for i in range(args.repeats):
        marks = run_once(args.uri, args.frames, env, args.root)
        runs.append(marks)
        shown = "  ".join(f"{k}={marks[k]:.2f}" for k in ORDER if k in marks)
        print(f"run {i} ({'cold' if cache and i == 0 else 'warm'}): {shown}  "
              f"run.json first_pose_s={marks['run_json_first_pose_s']}  "
              f"load={os.getloadavg()[0]:.2f}")
    warm = runs[1:] if len(runs) > 1 else runs
    print("median of warm runs (s since the process started):")
    for key in [*ORDER, "run_json_first_pose_s", "wall_outside"]:
        vals = [r[key] for r in warm if key in r and r[key] == r[key]]
        if vals:
            print(f"  {key:22s} {statistics.median(vals):6.2f}  (min {min(vals):.2f}, "
                  f"max {max(vals):.2f})")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
