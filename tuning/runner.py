"""The sweep runner: one ``vslam run`` process per (cell, sequence, repetition).

Each run is its own OS process so its CPU % and memory % are its own. Executors decide only
*where* the processes run: a local thread pool waiting on subprocesses (default) or Ray tasks
on a cluster. The driver alone writes the results store: it claims each run just before it
starts (so sweeps sharing a database split the work instead of repeating it), refreshes the
leases of its in-flight runs, and on Ctrl-C/SIGTERM stops its runs and marks them
``interrupted``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Protocol

from tuning.grid import Value, settings_hash
from tuning.store import ClaimResult, Owner, ResultsStore, RunKey
from vslam.errors import SweepError

__all__ = [
    "Executor",
    "JobOutcome",
    "LocalExecutor",
    "RayExecutor",
    "RunCommand",
    "RunCounts",
    "RunJob",
    "execute_job",
    "make_jobs",
    "run_jobs",
    "run_jobs_counted",
    "variant_of",
    "vslam_run_argv",
]

log = logging.getLogger(__name__)

DEFAULT_LAUNCHER: tuple[str, ...] = (sys.executable, "-m", "vslam.cli")


def variant_of(max_frames: int | None, extra_args: Sequence[str],
               launcher: Sequence[str] | None = None) -> tuple[str, dict[str, Any]]:
    """The run-key variant: a 12-hex hash of every non-settings argument that changes a
    result (frame limit, extra run arguments, package version, a non-default launcher), and
    the mapping it covers. The per-run timeout is left out: it decides only ok vs failed,
    which ``--retry-failed`` revisits."""
    import vslam

    spec: dict[str, Any] = {"max_frames": max_frames, "extra_args": list(extra_args),
                            "version": vslam.__version__}
    if launcher is not None:
        spec["launcher"] = list(launcher)
    blob = json.dumps(spec, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:12], spec


@dataclass(frozen=True)
class RunJob:
    """Everything one run needs: which sequence, which settings, where to write.

    ``launcher`` (None: this interpreter's ``-m vslam.cli``) is part of the key; so are
    ``max_frames`` and ``extra_args``. ``expected_frames`` (frames the run will process, when
    known) only lets a migrated row of unknown frame limit be recognised."""

    sequence: str
    settings: tuple[tuple[str, Value], ...]
    repetition: int
    seed: int
    out_dir: str
    max_frames: int | None = None
    timeout_s: float | None = None
    extra_args: tuple[str, ...] = ()
    launcher: tuple[str, ...] | None = None
    expected_frames: int | None = None

    @property
    def settings_dict(self) -> dict[str, Value]:
        """The cell's settings as a mapping."""
        return dict(self.settings)

    @property
    def variant(self) -> tuple[str, dict[str, Any]]:
        """The variant hash and what it covers (see :func:`variant_of`)."""
        return variant_of(self.max_frames, self.extra_args, self.launcher)

    @property
    def key(self) -> RunKey:
        """The store key of this run."""
        return RunKey(settings_hash(self.settings_dict), self.sequence, self.repetition,
                      self.variant[0])


@dataclass(frozen=True)
class JobOutcome:
    """What came back from one run: its ``run.json`` figures or its error."""

    job: RunJob
    ok: bool
    metrics: dict[str, Any] | None
    error: str | None
    wall_s: float


@dataclass(frozen=True)
class RunCommand:
    """Builds one run's command line: ``LAUNCHER run URI --out DIR --seed S --set K=V …``.

    The launcher is the job's own when it has one, else this builder's (default: this
    interpreter's ``-m vslam.cli``); a picklable value so Ray workers can rebuild it.
    """

    launcher: tuple[str, ...] = DEFAULT_LAUNCHER

    def __call__(self, job: RunJob) -> list[str]:
        argv = [*(job.launcher or self.launcher), "run", job.sequence, "--out", job.out_dir,
                "--seed", str(job.seed), "--quiet"]
        for key, value in job.settings:
            argv += ["--set", f"{key}={value}"]
        if job.max_frames is not None:
            argv += ["--max-frames", str(job.max_frames)]
        return argv + list(job.extra_args)


vslam_run_argv = RunCommand()

ArgvBuilder = Callable[[RunJob], list[str]]


class _Children:
    """The run processes this driver started, so an interrupt can stop them."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._procs: set[subprocess.Popen[str]] = set()
        self.stopping = False

    def add(self, proc: subprocess.Popen[str]) -> None:
        with self._lock:
            self._procs.add(proc)
            stop = self.stopping
        if stop:
            proc.kill()

    def discard(self, proc: subprocess.Popen[str]) -> None:
        with self._lock:
            self._procs.discard(proc)

    def stop_all(self, grace_s: float = 3.0) -> None:
        """SIGTERM every live run, SIGKILL those still alive after ``grace_s``."""
        with self._lock:
            self.stopping = True
            procs = list(self._procs)
        for p in procs:
            if p.poll() is None:
                p.terminate()
        deadline = time.monotonic() + grace_s
        for p in procs:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()


def execute_job(job: RunJob, argv_builder: ArgvBuilder = vslam_run_argv,
                children: _Children | None = None) -> JobOutcome:
    """Run one job in a subprocess and read its ``run.json``; never raises for a failed run."""
    start = time.perf_counter()
    out = Path(job.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "run.json").unlink(missing_ok=True)
    try:
        proc = subprocess.Popen(argv_builder(job), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    except OSError as err:
        return JobOutcome(job, False, None, f"could not start run: {err}",
                          time.perf_counter() - start)
    if children is not None:
        children.add(proc)
    try:
        _, stderr = proc.communicate(timeout=job.timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return JobOutcome(job, False, None, f"timed out after {job.timeout_s:.0f} s",
                          time.perf_counter() - start)
    finally:
        if children is not None:
            children.discard(proc)
    wall = time.perf_counter() - start
    (out / "stderr.log").write_text(stderr)
    if proc.returncode != 0:
        lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
        msg = lines[-1] if lines else f"exit code {proc.returncode}"
        return JobOutcome(job, False, None, f"exit {proc.returncode}: {msg}", wall)
    try:
        metrics = json.loads((out / "run.json").read_text())
    except (OSError, json.JSONDecodeError) as err:
        return JobOutcome(job, False, None, f"run.json missing or unreadable: {err}", wall)
    return JobOutcome(job, True, metrics, None, wall)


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


@dataclass
class RayExecutor:
    """The same jobs as Ray tasks (one CPU each) on a cluster at ``address`` (or a local Ray)."""

    address: str | None = None
    num_cpus: int | None = None
    argv_builder: ArgvBuilder = field(default=vslam_run_argv)

    def run(self, jobs: Iterable[RunJob]) -> Iterator[JobOutcome]:
        """Submit every job as a task and yield outcomes as they complete."""
        try:
            import ray
        except ImportError as err:
            raise SweepError(
                "--executor ray needs Ray: pip install 'vslam-workbench[cluster]'"
            ) from err
        started_here = False
        if not ray.is_initialized():
            try:
                if self.address:
                    ray.init(address=self.address, log_to_driver=False)
                else:
                    ray.init(num_cpus=self.num_cpus, log_to_driver=False,
                             include_dashboard=False)
            except (ConnectionError, RuntimeError, ValueError) as err:
                where = self.address or "a local Ray"
                raise SweepError(f"cannot connect to Ray at {where}: {err}") from err
            started_here = True
        try:
            task = ray.remote(num_cpus=1)(execute_job)
            pending = {task.remote(job, self.argv_builder): job for job in jobs}
            try:
                while pending:
                    ready, _ = ray.wait(list(pending), num_returns=1)
                    for ref in ready:
                        job = pending.pop(ref)
                        try:
                            yield ray.get(ref)
                        except Exception as err:
                            yield JobOutcome(job, False, None, f"ray task failed: {err}", 0.0)
            except BaseException:
                for ref in pending:
                    ray.cancel(ref, force=True)
                raise
        finally:
            if started_here:
                ray.shutdown()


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
    unique: dict[RunKey, RunJob] = {}
    for job in jobs:
        unique.setdefault(job.key, job)
    owner = Owner.here()
    skipped = elsewhere = ran = 0

    def claimed() -> Iterator[RunJob]:
        nonlocal skipped, elsewhere
        for key, job in unique.items():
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
                                        wall_s=outcome.wall_s, owner=owner)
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
