"""The sweep runner: claims each (cell, sequence, repetition) run in the store, runs it, records it.

Executors decide only *where* the runs (one ``vslam run`` process each, :mod:`tuning.jobs`)
happen: :class:`LocalExecutor`, a local thread pool waiting on subprocesses (default), or
:class:`~tuning.ray_executor.RayExecutor`, Ray tasks on a cluster. The driver alone writes the
results store: it claims each run just before it starts (so sweeps sharing a database split
the work instead of repeating it), refreshes the leases of its in-flight runs, and on
Ctrl-C/SIGTERM stops its runs and marks them ``interrupted``.
"""

from __future__ import annotations

import hashlib
import logging
import os
import signal
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Protocol

from tuning.grid import Value, settings_hash
from tuning.jobs import (
    DEFAULT_CPUS_PER_RUN,
    DEFAULT_LAUNCHER,
    ArgvBuilder,
    JobOutcome,
    RunCommand,
    RunJob,
    _Children,
    execute_job,
    variant_of,
    vslam_run_argv,
)
from tuning.ray_executor import NodeResult, RayExecutor, check_ship_sizes
from tuning.store import ClaimResult, Owner, ResultsStore, RunKey
from vslam.errors import SettingsError, SweepError

__all__ = [
    "DEFAULT_CPUS_PER_RUN",
    "DEFAULT_LAUNCHER",
    "ArgvBuilder",
    "Executor",
    "JobOutcome",
    "LocalExecutor",
    "NodeResult",
    "RayExecutor",
    "RunCommand",
    "RunCounts",
    "RunJob",
    "check_ship_sizes",
    "execute_job",
    "local_workers",
    "make_jobs",
    "run_jobs",
    "run_jobs_counted",
    "variant_of",
    "vslam_run_argv",
]

log = logging.getLogger(__name__)


class Executor(Protocol):
    """Runs jobs somewhere and yields their outcomes as they finish.

    ``jobs`` may be lazy: a job is taken from it only when it can start (the runner claims
    each job in the store as it is taken)."""

    def run(self, jobs: Iterable[RunJob]) -> Iterator[JobOutcome]: ...


@dataclass
class LocalExecutor:
    """``workers`` concurrent subprocesses on this machine (threads only wait on them)."""

    workers: int = 1
    argv_builder: ArgvBuilder = field(default=vslam_run_argv)

    def __post_init__(self) -> None:
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) \
                or self.workers < 1:
            raise SweepError(f"--workers: expected an integer >= 1, got {self.workers!r}")

    def run(self, jobs: Iterable[RunJob]) -> Iterator[JobOutcome]:
        """Yield outcomes in completion order, keeping at most ``workers`` runs in flight;
        if the consumer stops (interrupt, error) the runs in flight are stopped."""
        todo = iter(jobs)
        children = _Children()
        exhausted = False
        with ThreadPoolExecutor(max_workers=self.workers) as pool:
            active: set[Future[JobOutcome]] = set()
            try:
                while not exhausted or active:
                    while not exhausted and len(active) < self.workers:
                        job = next(todo, None)
                        if job is None:
                            exhausted = True
                        else:
                            active.add(pool.submit(execute_job, job, self.argv_builder,
                                                   children))
                    if not active:
                        break
                    done, active = wait(active, return_when=FIRST_COMPLETED)
                    for fut in done:
                        yield fut.result()
            except BaseException:
                children.stop_all()
                raise


def local_workers(cpus_per_run: int = DEFAULT_CPUS_PER_RUN, workers: int | None = None,
                  cpu_count: int | None = None) -> int:
    """Concurrent local runs: ``workers`` when given (it wins), else
    floor(CPUs / ``cpus_per_run``) (at least 1); warns when workers × cpus-per-run exceeds the
    CPUs, because every run's CPU % and fps are then measured on an oversubscribed machine."""
    if isinstance(cpus_per_run, bool) or not isinstance(cpus_per_run, int) or cpus_per_run < 1:
        raise SettingsError(f"--cpus-per-run: expected an integer >= 1, got {cpus_per_run!r}")
    cpus = cpu_count if cpu_count is not None else (os.cpu_count() or 1)
    n = workers if workers is not None else max(1, cpus // cpus_per_run)
    if n * cpus_per_run > cpus:
        log.warning("%d workers x %d CPUs per run = %d CPUs > the %d of this machine: runs "
                    "share CPUs, so their CPU %% and fps are not those of a free machine",
                    n, cpus_per_run, n * cpus_per_run, cpus)
    return n


def run_seed(key: RunKey) -> int:
    """Deterministic per-run seed from its cell, sequence and repetition (so repetitions
    differ, reruns and other frame limits do not)."""
    digest = hashlib.sha1(f"{key.settings_hash}|{key.sequence}|{key.repetition}".encode())
    return int.from_bytes(digest.digest()[:4], "little") & 0x7FFFFFFF


def make_jobs(
    sequences: Sequence[str],
    cells: Sequence[Mapping[str, Value]],
    repeat: int,
    runs_dir: Path,
    max_frames: int | None = None,
    timeout_s: float | None = None,
    extra_args: Sequence[str] = (),
    launcher: Sequence[str] | None = None,
    frame_counts: Mapping[str, int] | None = None,
) -> list[RunJob]:
    """One job per cell × sequence × repetition, each with its own seed and output folder
    ``runs_dir/HASH/VARIANT/seq-SEQHASH_repR`` (unique per key, so sweeps never share one)."""
    variant, _ = variant_of(max_frames, extra_args, launcher)
    launch = tuple(launcher) if launcher is not None else None
    jobs = []
    for cell in cells:
        h = settings_hash(cell)
        for seq in sequences:
            seq_tag = hashlib.sha256(seq.encode()).hexdigest()[:8]
            n = (frame_counts or {}).get(seq)
            expected = None if n is None else (n if max_frames is None else min(n, max_frames))
            for rep in range(repeat):
                key = RunKey(h, seq, rep, variant)
                out = runs_dir / h / variant / f"seq-{seq_tag}_rep{rep}"
                jobs.append(RunJob(seq, tuple(sorted(cell.items())), rep, run_seed(key),
                                   str(out), max_frames, timeout_s, tuple(extra_args), launch,
                                   expected))
    return jobs


@dataclass(frozen=True)
class RunCounts:
    """How a call to :func:`run_jobs_counted` went: runs executed here, runs already finished
    in the store, runs another live sweep holds."""

    ran: int
    skipped: int
    elsewhere: int


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """In the main thread, SIGTERM raises KeyboardInterrupt (so runs are released)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_jobs_counted(
    jobs: Iterable[RunJob],
    store: ResultsStore,
    executor: Executor,
    retry_failed: bool = False,
    on_outcome: Callable[[JobOutcome], None] | None = None,
    heartbeat_s: float | None = None,
) -> RunCounts:
    """Claim and run every job the store has not finished; record each outcome as it arrives.

    A failing run is stored as failed and never stops the sweep. A run another live sweep
    holds is left to it. If this call is interrupted (Ctrl-C, SIGTERM, an error), the runs it
    holds are stopped and stored as 'interrupted'.
    """
    seen: set[RunKey] = set()  # deduplicated lazily: ``jobs`` may be a generator (search)
    owner = Owner.here()
    skipped = elsewhere = ran = 0

    def claimed() -> Iterator[RunJob]:
        nonlocal skipped, elsewhere
        for job in jobs:
            key = job.key
            if key in seen:
                continue
            seen.add(key)
            spec = job.variant[1]
            got = store.claim(key, settings=job.settings_dict, seed=job.seed,
                              out_dir=job.out_dir, owner=owner, variant_json=spec,
                              retry_failed=retry_failed, expected_frames=job.expected_frames)
            if got == ClaimResult.CLAIMED:
                yield job
            elif got == ClaimResult.DONE:
                skipped += 1
            else:
                elsewhere += 1
                log.info("run %s on %s is running in another sweep", key.settings_hash,
                         key.sequence)

    beat_every = heartbeat_s if heartbeat_s is not None else store.lease_timeout_s / 5
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(beat_every):
            try:
                store.heartbeat(owner)
            except Exception as err:  # a missed beat only shortens the lease
                log.warning("lease heartbeat failed: %s", err)

    beater = threading.Thread(target=beat, name="sweep-heartbeat", daemon=True)
    beater.start()
    try:
        with _sigterm_as_interrupt():
            outcomes = executor.run(claimed())
            try:
                for outcome in outcomes:
                    store.mark_finished(outcome.job.key, ok=outcome.ok,
                                        metrics=outcome.metrics, error=outcome.error,
                                        wall_s=outcome.wall_s, owner=owner,
                                        attempts=outcome.attempts)
                    ran += 1
                    if not outcome.ok:
                        log.warning("run failed: %s on %s: %s", outcome.job.key.settings_hash,
                                    outcome.job.sequence, outcome.error)
                    if on_outcome is not None:
                        on_outcome(outcome)
            except BaseException:
                close = getattr(outcomes, "close", None)
                if close is not None:
                    close()  # stops the runs still in flight before they are released
                store.release(owner)
                raise
    finally:
        stop.set()
        beater.join()
    return RunCounts(ran, skipped, elsewhere)


def run_jobs(
    jobs: Iterable[RunJob],
    store: ResultsStore,
    executor: Executor,
    retry_failed: bool = False,
    on_outcome: Callable[[JobOutcome], None] | None = None,
) -> tuple[int, int]:
    """:func:`run_jobs_counted` returning ``(ran, skipped)``; skipped counts runs finished in
    the store and runs another live sweep holds."""
    counts = run_jobs_counted(jobs, store, executor, retry_failed, on_outcome)
    return counts.ran, counts.skipped + counts.elsewhere
