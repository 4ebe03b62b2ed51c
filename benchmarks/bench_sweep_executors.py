"""Sweep executors: local-pool parallel efficiency (1 → 2 workers) and the Ray overhead per
task on a two-node Ray cluster started on this machine (scheduling + file return vs the run).

    python benchmarks/bench_sweep_executors.py local [--cells 12] [--sleep 1.0] [--real]
    python benchmarks/bench_sweep_executors.py ray [--tasks 12] [--sleep 0] [--real]

Without ``--real`` each run is ``tests/support/tuning_fake_run.py`` (a Python start-up plus
``--sleep`` seconds, no CPU), which measures the executors' own cost; ``--real`` runs ``vslam run``
on a short synthetic sequence (the CPU-bound truth, meaningful only on an otherwise idle machine).
Prints the load average next to every figure: the machine may be shared.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from tuning.grid import load_grid
from tuning.runner import (
    JobOutcome,
    LocalExecutor,
    NodeResult,
    RayExecutor,
    RunCommand,
    make_jobs,
    run_jobs,
)
from tuning.store import ResultsStore

ROOT = Path(__file__).resolve().parents[1]
FAKE = str(ROOT / "tests" / "support" / "tuning_fake_run.py")
SEQ = "synthetic:lemniscate?laps=0.05&speed=1&rate=10&width=480&height=320"


def _load() -> str:
    """The 1/5/15-minute load averages and the CPU count, as one string."""
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} CPUs"


def _builder(real: bool) -> RunCommand:
    return RunCommand() if real else RunCommand((sys.executable, FAKE))


def bench_local(cells: int, sleep: float, real: bool) -> None:
    """Wall time of ``cells`` runs with 1 then 2 local workers; efficiency T1 / (2 T2)."""
    grid = load_grid("paper").cells()[:cells]
    extra = () if real else ("--sleep", str(sleep))
    walls = {}
    tmp = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    try:
        for workers in (1, 2):
            jobs = make_jobs([SEQ], grid, 1, tmp / f"runs{workers}", extra_args=extra)
            with ResultsStore(tmp / f"w{workers}.sqlite") as store:
                t0 = time.perf_counter()
                ran, _ = run_jobs(jobs, store, LocalExecutor(workers, _builder(real)))
                walls[workers] = time.perf_counter() - t0
                ok = len(store.rows("ok"))
            print(f"workers {workers}: {ran} runs ({ok} ok) in {walls[workers]:.2f} s  "
                  f"[{_load()}]")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    eff = walls[1] / (2 * walls[2])
    print(f"parallel efficiency 1 -> 2 workers: {100 * eff:.1f} % of ideal "
          f"({'vslam run' if real else f'fake run, sleep {sleep} s'}, {cells} cells)")


def bench_ray(tasks: int, sleep: float, real: bool) -> None:
    """One task at a time on a head (0 CPUs: the driver's node runs nothing, so every task
    goes to the other node) + worker (2 CPUs) cluster: the driver's latency per task minus the
    run's own wall time on its node is Ray's overhead (scheduling, worker lease, argument and
    file transfer, the driver's atomic write)."""
    import ray
    from ray.cluster_utils import Cluster

    tmp = Path(tempfile.mkdtemp(prefix="bench-ray-", dir="/tmp"))
    t0 = time.perf_counter()
    cluster = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 0, "temp_dir": str(tmp / "ray"), "include_dashboard": False})
    cluster.add_node(num_cpus=2)
    print(f"two-node cluster up in {time.perf_counter() - t0:.1f} s  [{_load()}]")
    try:
        ray.init(address=cluster.address, log_to_driver=False)
        extra = () if real else ("--sleep", str(sleep))
        jobs = make_jobs([SEQ], load_grid("paper").cells(), max(1, -(-tasks // 12)),
                         tmp / "runs", extra_args=extra)[:tasks]
        sent: list[int] = []
        hosts: list[str] = []

        def seen(res: NodeResult) -> None:
            sent.append(sum(len(b) for b in res.files.values()))
            hosts.append(res.node_id[:8])

        ex = RayExecutor(cpus_per_run=1, argv_builder=_builder(real), on_node_result=seen)
        rows: list[tuple[float, JobOutcome]] = []
        for job in jobs:
            t = time.perf_counter()
            (outcome,) = list(ex.run([job]))
            rows.append((time.perf_counter() - t, outcome))
        over = [lat - o.wall_s for lat, o in rows]
        runs = [o.wall_s for _, o in rows]
        print(f"{len(rows)} tasks ({sum(o.ok for _, o in rows)} ok) on nodes "
              f"{sorted(set(hosts))}; returned {statistics.mean(sent) / 1024:.1f} KiB a run")
        print(f"first task: latency {rows[0][0]:.2f} s, run {runs[0]:.2f} s, overhead "
              f"{over[0]:.2f} s (worker start-up)")
        rest = over[1:] or over
        print(f"tasks 2..{len(rows)}: overhead median {statistics.median(rest):.3f} s "
              f"(min {min(rest):.3f}, max {max(rest):.3f}); run median "
              f"{statistics.median(runs[1:] or runs):.2f} s  [{_load()}]")
    finally:
        ray.shutdown()
        cluster.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    """Parse the mode and run it."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("local", "ray"))
    ap.add_argument("--cells", type=int, default=12, help="local: runs (paper grid cells)")
    ap.add_argument("--tasks", type=int, default=12, help="ray: tasks, one at a time")
    ap.add_argument("--sleep", type=float, default=None,
                    help="fake run's sleep (default: local 1.0 s, ray 0 s)")
    ap.add_argument("--real", action="store_true", help="vslam run instead of the fake run")
    a = ap.parse_args()
    if a.mode == "local":
        bench_local(a.cells, 1.0 if a.sleep is None else a.sleep, a.real)
    else:
        bench_ray(a.tasks, 0.0 if a.sleep is None else a.sleep, a.real)


if __name__ == "__main__":
    main()
