"""Monte-Carlo safety figures of the closed loop (``vslam closed-loop --monte-carlo N``).

Run i of N uses seed ``seed + i`` for everything random in it: the terrain's slip field, the
robot and drives, the INS noise (``--pose-source ins``), the injected fault's noise, and,
with ``--pose-source slam``, the synthetic camera's sensor noise (a fresh SLAM per run, on
the same scene). Each selected terrain × configuration gets the N runs; :func:`summarise`
turns them into the distribution of max E (measured and true), the probability of a barrier
stop with its Wilson 95 % interval (N is small), the other stops by reason, and the worst
case. Runs go to a local process pool (``spawn``) or to Ray tasks; the per-run function is a
parameter so the aggregation can be checked on made-up runs."""

from __future__ import annotations

import json
import logging
import math
import re
import socket
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vslam.errors import ControlError, FormatError

__all__ = [
    "Distribution",
    "McCell",
    "McProgress",
    "McRun",
    "McRunSpec",
    "MonteCarloParams",
    "MonteCarloResult",
    "RunOptions",
    "check_ray_address",
    "make_specs",
    "run_monte_carlo",
    "run_one",
    "stop_kind",
    "summarise",
    "wilson_interval",
]

log = logging.getLogger(__name__)

#: z for a two-sided 95 % interval (the normal's 0.975 quantile).
Z95 = 1.959963984540054
SCHEMA = 1
Executor = Literal["local", "ray"]


@dataclass(frozen=True)
class RunOptions:
    """Everything a run needs besides terrain, configuration and seed (picklable, so it
    travels to pool and Ray workers). ``slam_settings`` (a :class:`vslam.slam.settings.
    Settings`) is used with ``pose_source="slam"``; ``fault`` is a ``KIND@T`` text."""

    pose_source: str = "truth"
    laps: float = 0.25
    horizon_s: float = 4.0
    dt_ocp: float = 0.2
    nmpc_period_s: float = 1e-3
    solver: Literal["rti", "ipopt"] = "rti"
    predict_pose: bool = False
    pose_timeout_s: float = 0.5
    rsdnn_ki: float | None = None
    fault: str | None = None
    slam_settings: Any = None
    slam_time_scale: float = 1.0


@dataclass(frozen=True)
class MonteCarloParams:
    """What to run: ``n`` seeds from ``seed`` for every terrain × config, where
    (``executor`` local with ``workers`` processes, or ray at ``ray_address``)."""

    n: int
    seed: int = 0
    terrains: tuple[str, ...] = ("asphalt", "soft-soil")
    configs: tuple[str, ...] = ("no-nmpc", "sdnn", "full")
    workers: int = 2
    executor: Executor = "local"
    ray_address: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ControlError(f"--monte-carlo: expected an integer >= 1, got {self.n}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) \
                or self.workers < 1:
            raise ControlError(f"--workers: expected an integer >= 1, got {self.workers}")
        if self.executor not in ("local", "ray"):
            raise ControlError(f"--executor: expected local or ray, got {self.executor!r}")
        if not self.terrains or not self.configs:
            raise ControlError("monte carlo: expected at least one terrain and one config")


@dataclass(frozen=True)
class McRunSpec:
    """One run: where in the grid (``index``), terrain, config, seed and the shared options."""

    index: int
    terrain: str
    config: str
    seed: int
    options: RunOptions


@dataclass(frozen=True)
class McRun:
    """One run's figures (what the summary and the JSON need; no time series)."""

    terrain: str
    config: str
    seed: int
    completed: bool
    stopped_by: str | None
    max_E: float  # noqa: N815 - the paper's symbol, also the JSON key
    max_E_true: float  # noqa: N815
    max_path_dev_true: float
    rms_E: float = math.nan  # noqa: N815
    detected_at_s: float | None = None
    poses_rejected: int = 0
    wall_s: float = 0.0
    stop_explained: str | None = None


@dataclass(frozen=True)
class Distribution:
    """Mean, median, 95th percentile (numpy's linear interpolation) and maximum of the
    finite values; ``n`` counts them (None statistics when there are none)."""

    n: int
    mean: float | None
    p50: float | None
    p95: float | None
    max: float | None

    @classmethod
    def of(cls, values: Sequence[float]) -> Distribution:
        """The statistics of ``values`` (non-finite values are left out, and counted out)."""
        a = np.asarray(values, dtype=np.float64).reshape(-1)
        a = a[np.isfinite(a)]
        if a.size == 0:
            return cls(0, None, None, None, None)
        p50, p95 = np.percentile(a, [50.0, 95.0])
        return cls(int(a.size), float(a.mean()), float(p50), float(p95), float(a.max()))


@dataclass(frozen=True)
class McCell:
    """One terrain × configuration over its runs: distributions of max E (measured), max
    true E and the true path deviation; barrier stops (count, probability, Wilson 95 %
    interval); other stops by reason (:func:`stop_kind`); the worst run by max true E."""

    terrain: str
    config: str
    n: int
    max_E: Distribution  # noqa: N815
    max_E_true: Distribution  # noqa: N815
    max_path_dev_true: Distribution
    barrier_stops: int
    p_barrier: float
    p_barrier_ci95: tuple[float, float]
    other_stops: dict[str, int]
    completed: int
    worst_seed: int | None
    worst_max_E_true: float | None  # noqa: N815


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (no continuity correction): it
    stays inside [0, 1] and is not degenerate at k = 0 or k = n, as the normal one is."""
    if n < 1 or not 0 <= k <= n:
        raise ControlError(f"wilson interval: expected 0 <= k <= n, n >= 1, got k={k}, n={n}")
    p = k / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2.0 * n)) / den
    half = z / den * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


_NUM = re.compile(r"\s*\([^)]*\)|\s+for\s+[\d.]+\s*s$|[-+]?\d+\.\d+(e[-+]?\d+)?")


def stop_kind(stopped_by: str) -> str:
    """A stop reason without its numbers (``"stale pose (0.612 s > 0.500 s)"`` → ``"stale
    pose"``), so runs that stopped for the same reason are counted together."""
    kind = _NUM.sub("", stopped_by).strip()
    return re.sub(r"\s+", " ", kind) or stopped_by


def _is_barrier(stopped_by: str | None) -> bool:
    """Whether a stop reason is the barrier (E ≥ O) rather than a pose or sensor stop."""
    return bool(stopped_by) and "barrier crossed" in str(stopped_by)


def summarise(runs: Sequence[McRun]) -> tuple[McCell, ...]:
    """Group runs by (terrain, config) in first-seen order and summarise each group."""
    groups: dict[tuple[str, str], list[McRun]] = {}
    for r in runs:
        groups.setdefault((r.terrain, r.config), []).append(r)
    cells = []
    for (terrain, config), rs in groups.items():
        n = len(rs)
        k = sum(_is_barrier(r.stopped_by) for r in rs)
        others = Counter(
            stop_kind(r.stopped_by) for r in rs
            if not r.completed and r.stopped_by and not _is_barrier(r.stopped_by)
        )
        others.update("stopped (no reason)" for r in rs if not r.completed and not r.stopped_by)
        finite = [r for r in rs if math.isfinite(r.max_E_true)]
        worst = max(finite, key=lambda r: r.max_E_true) if finite else None
        cells.append(McCell(
            terrain=terrain,
            config=config,
            n=n,
            max_E=Distribution.of([r.max_E for r in rs]),
            max_E_true=Distribution.of([r.max_E_true for r in rs]),
            max_path_dev_true=Distribution.of([r.max_path_dev_true for r in rs]),
            barrier_stops=k,
            p_barrier=k / n,
            p_barrier_ci95=wilson_interval(k, n),
            other_stops=dict(sorted(others.items())),
            completed=sum(r.completed for r in rs),
            worst_seed=None if worst is None else worst.seed,
            worst_max_E_true=None if worst is None else worst.max_E_true,
        ))
    return tuple(cells)


def _jsonable(value: Any) -> Any:
    """Dataclass → dict with non-finite floats as None and tuples as lists (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def _nan(v: Any) -> float:
    """JSON null → NaN (``to_json`` wrote non-finite floats as null)."""
    return math.nan if v is None else float(v)


@dataclass(frozen=True)
class MonteCarloResult:
    """Every run (in grid order) and the per terrain × config summary; ``settings`` records
    what was run (N, first seed, pose source, laps, executor …)."""

    settings: dict[str, Any]
    runs: tuple[McRun, ...]
    cells: tuple[McCell, ...] = field(default=())

    def to_json(self) -> dict[str, Any]:
        """The JSON document ``save`` writes (``schema``, ``settings``, ``cells``, ``runs``)."""
        return {
            "schema": SCHEMA,
            "settings": _jsonable(self.settings),
            "cells": [_jsonable(asdict(c)) for c in self.cells],
            "runs": [_jsonable(asdict(r)) for r in self.runs],
        }

    def save(self, path: str | Path) -> Path:
        """Write ``to_json()`` to ``path`` atomically (a temporary file renamed)."""
        p = Path(path)
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=2, allow_nan=False) + "\n")
        tmp.replace(p)
        return p

    @classmethod
    def load(cls, path: str | Path) -> MonteCarloResult:
        """Read a file ``save`` wrote; the summary is recomputed from the runs (and must
        agree with the stored one, else the file was edited or is from another version)."""
        p = Path(path)
        try:
            doc = json.loads(p.read_text())
        except (OSError, ValueError) as err:
            raise FormatError(f"{p}: expected a monte_carlo.json file ({err})") from None
        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA or "runs" not in doc:
            raise FormatError(f"{p}: expected a monte_carlo.json of schema {SCHEMA}")
        names = {f.name for f in fields(McRun)}
        floats = ("max_E", "max_E_true", "max_path_dev_true", "rms_E")
        try:
            runs = tuple(
                McRun(**{k: (_nan(v) if k in floats else v) for k, v in r.items()
                         if k in names})
                for r in doc["runs"]
            )
        except TypeError as err:
            raise FormatError(f"{p}: runs: {err}") from None
        res = cls(dict(doc.get("settings") or {}), runs, summarise(runs))
        if doc.get("cells") is not None and res.to_json()["cells"] != doc["cells"]:
            raise FormatError(f"{p}: cells: do not match the runs (edited file?)")
        return res


# --------------------------------------------------------------------------- one run
def _slam_source(options: RunOptions, seed: int) -> Any:
    """A fresh SLAM on the control world, sensor noise seeded by ``seed`` (same scene)."""
    from control_loop.slam_source import (
        SlamSourceParams,
        control_site_xy,
        make_slam_pose_source,
    )
    from vslam.io.synthetic import SyntheticWorld
    from vslam.io.synthetic.render import SensorModel

    world = SyntheticWorld(path_xy=control_site_xy(), sensor=SensorModel(seed=seed), cache=True)
    return make_slam_pose_source(
        options.slam_settings, world=world,
        params=SlamSourceParams(time_scale=options.slam_time_scale),
    )


def run_one(spec: McRunSpec, progress: Callable[[float], None] | None = None) -> McRun:
    """Run one scenario as ``vslam closed-loop`` would with ``--seed spec.seed``;
    ``progress`` gets the simulated fraction done (0..1)."""
    from control_loop.nmpc import NmpcParams
    from control_loop.pose_source import make_pose_source
    from control_loop.safety import SafetyParams
    from control_loop.scenarios import CLOSED_LOOP_GAINS, run_scenario
    from control_loop.scheduler import SchedulerParams

    o = spec.options
    seed = spec.seed
    gains = CLOSED_LOOP_GAINS if o.rsdnn_ki is None else replace(CLOSED_LOOP_GAINS, ki=o.rsdnn_ki)
    inner: Any = None
    source: Any = o.pose_source
    if o.pose_source == "slam":
        inner = source = _slam_source(o, seed)
    if o.fault is not None:
        from control_loop.faults import FaultyPoseSource, parse_fault

        if isinstance(source, str):
            source = make_pose_source(source, seed)
        source = FaultyPoseSource(source, parse_fault(o.fault), seed)
    tick = None
    if progress is not None:
        def tick(t: float, t_end: float) -> None:
            progress(min(t / t_end, 1.0) if t_end > 0 else 1.0)
    wall0 = time.perf_counter()
    try:
        res = run_scenario(
            spec.terrain, spec.config, pose_source=source, laps=o.laps, seed=seed,
            nmpc_params=NmpcParams(horizon_s=o.horizon_s, dt_ocp=o.dt_ocp,
                                   period_s=o.nmpc_period_s),
            solver=o.solver,
            scheduler_params=SchedulerParams(nmpc_period_s=o.nmpc_period_s,
                                             predict_pose=o.predict_pose, seed=seed),
            safety_params=SafetyParams(pose_timeout_s=o.pose_timeout_s),
            gains=gains, progress=tick,
        )
        explained = None
        if inner is not None:
            from control_loop.slam_results import explain_stale_stop

            explained = explain_stale_stop(inner, res.stopped_by, res.brake_s,
                                           o.pose_timeout_s)
    finally:
        if inner is not None:
            inner.close()
    return McRun(
        terrain=spec.terrain, config=spec.config, seed=seed, completed=res.completed,
        stopped_by=res.stopped_by, max_E=res.max_E, max_E_true=res.max_E_true,
        max_path_dev_true=res.max_path_dev_true, rms_E=res.rms_E,
        detected_at_s=res.detected_at_s, poses_rejected=res.poses_rejected,
        wall_s=time.perf_counter() - wall0, stop_explained=explained,
    )


# --------------------------------------------------------------------------- executors
Runner = Callable[[McRunSpec, Callable[[float], None] | None], McRun]


@dataclass(frozen=True)
class McProgress:
    """A progress event: run ``spec`` is at ``fraction`` (1.0 with ``run`` when done)."""

    spec: McRunSpec
    fraction: float
    run: McRun | None = None


class _QueueReport:
    """Picklable per-run progress callback: puts (index, fraction) on a manager queue,
    at most every 0.2 s of wall time."""

    def __init__(self, queue: Any, index: int) -> None:
        self.queue = queue
        self.index = index
        self._last = 0.0

    def __call__(self, fraction: float) -> None:
        now = time.monotonic()
        if now - self._last >= 0.2:
            self._last = now
            self.queue.put((self.index, float(fraction)))


def _pool_task(runner: Runner, spec: McRunSpec, queue: Any) -> McRun:
    """One run in a worker (pool or Ray), reporting progress to ``queue`` if given."""
    return runner(spec, None if queue is None else _QueueReport(queue, spec.index))


def _run_local(specs: Sequence[McRunSpec], runner: Runner, workers: int,
               notify: Callable[[McRunSpec, float], None] | None
               ) -> Iterator[tuple[McRunSpec, McRun]]:
    """Finished runs, in this process when ``workers == 1`` (or one run), else from a
    ``spawn`` process pool; ``notify`` hears of runs' progress meanwhile."""
    if workers == 1 or len(specs) == 1:
        for spec in specs:
            report = None
            if notify is not None:
                notify(spec, 0.0)

                def report(f: float, spec: McRunSpec = spec) -> None:
                    notify(spec, f)
            yield spec, runner(spec, report)
        return
    import multiprocessing as mp
    from queue import Empty

    ctx = mp.get_context("spawn")
    manager = ctx.Manager() if notify is not None else None
    queue = manager.Queue() if manager is not None else None
    by_index = {s.index: s for s in specs}
    try:
        with ProcessPoolExecutor(max_workers=min(workers, len(specs)), mp_context=ctx) as pool:
            futs: dict[Future[McRun], McRunSpec] = {
                pool.submit(_pool_task, runner, s, queue): s for s in specs
            }
            active = set(futs)
            try:
                while active:
                    done, active = wait(active, timeout=0.25, return_when=FIRST_COMPLETED)
                    while queue is not None and notify is not None:
                        try:
                            i, f = queue.get_nowait()
                        except Empty:
                            break
                        notify(by_index[i], f)
                    for fut in done:
                        yield futs[fut], fut.result()
            except BaseException:
                for fut in active:
                    fut.cancel()
                raise
    finally:
        if manager is not None:
            manager.shutdown()


def check_ray_address(address: str, timeout_s: float = 3.0) -> None:
    """Refuse an unreachable ``HOST:PORT`` (also ``ray://HOST:PORT``) within ``timeout_s``:
    ``ray.init`` itself keeps retrying for minutes. ``auto`` and ``local`` are left to Ray."""
    if address in ("auto", "local"):
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ControlError(f"--ray-address: expected HOST:PORT, got {address!r}")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as err:
        raise ControlError(
            f"--ray-address: cannot connect to Ray at {address} ({err.strerror or err})"
        ) from None


def _run_ray(specs: Sequence[McRunSpec], runner: Runner, address: str | None
             ) -> Iterator[tuple[McRunSpec, McRun]]:
    """Each run a Ray task (one CPU); a local Ray when ``address`` is None."""
    from vslam.cluster import start_ray

    if address:
        check_ray_address(address)
    with start_ray(address, error=ControlError, prefix="--ray-address: ",
                   missing="--executor ray: needs Ray (pip install 'vslam-workbench[cluster]')"
                   ) as ray:
        task = ray.remote(num_cpus=1)(_pool_task)
        pending = {task.remote(runner, s, None): s for s in specs}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    spec = pending.pop(ref)
                    yield spec, ray.get(ref)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise


def make_specs(params: MonteCarloParams, options: RunOptions) -> tuple[McRunSpec, ...]:
    """The grid in order terrain × config × seed, seeds ``params.seed + i``."""
    specs = []
    for terrain in params.terrains:
        for config in params.configs:
            for i in range(params.n):
                specs.append(McRunSpec(len(specs), terrain, config, params.seed + i, options))
    return tuple(specs)


def run_monte_carlo(
    params: MonteCarloParams,
    options: RunOptions | None = None,
    *,
    runner: Runner = run_one,
    on_progress: Callable[[McProgress], None] | None = None,
) -> MonteCarloResult:
    """Run ``params.n`` seeds of every terrain × config with ``runner`` (default
    :func:`run_one`; for the pool and Ray it must be a picklable module-level function) and
    summarise them. ``on_progress`` is called in this process as runs advance and finish."""
    opts = options if options is not None else RunOptions()
    specs = make_specs(params, opts)
    parallel = params.executor == "ray" or min(params.workers, len(specs)) > 1
    if opts.pose_source == "slam" and parallel:
        log.warning(
            "monte carlo: the SLAM's delay is its processing time measured on this machine; "
            "runs in parallel share the CPUs and lengthen it (more stale-pose stops than "
            "one run alone would have): --workers 1 measures one SLAM at a time")
    notify = None
    if on_progress is not None:
        def notify(spec: McRunSpec, fraction: float) -> None:
            on_progress(McProgress(spec, fraction))
    if params.executor == "ray":
        stream = _run_ray(specs, runner, params.ray_address)
    else:
        stream = _run_local(specs, runner, params.workers, notify)
    runs: dict[int, McRun] = {}
    for spec, run in stream:
        runs[spec.index] = run
        log.info("monte carlo %s / %s seed %d: %s, max E %.3f m, max true E %.3f m",
                 spec.terrain, spec.config, spec.seed,
                 "completed" if run.completed else f"stopped: {run.stopped_by}",
                 run.max_E, run.max_E_true)
        if on_progress is not None:
            on_progress(McProgress(spec, 1.0, run))
    ordered = tuple(runs[s.index] for s in specs)
    settings = {
        "n": params.n, "seed": params.seed, "seeds": [params.seed + i for i in range(params.n)],
        "terrains": list(params.terrains), "configs": list(params.configs),
        "executor": params.executor, "workers": params.workers,
        "pose_source": opts.pose_source, "laps": opts.laps, "solver": opts.solver,
        "horizon_s": opts.horizon_s, "nmpc_period_s": opts.nmpc_period_s,
        "pose_timeout_s": opts.pose_timeout_s, "rsdnn_ki": opts.rsdnn_ki,
        "predict_pose": opts.predict_pose, "fault": opts.fault,
        "slam_time_scale": opts.slam_time_scale if opts.pose_source == "slam" else None,
        "barrier_O": 0.4,
    }
    return MonteCarloResult(settings, ordered, summarise(ordered))
