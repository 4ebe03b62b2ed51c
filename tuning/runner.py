"""The sweep runner: one ``vslam run`` process per (cell, sequence, repetition).

Each run is its own OS process so its CPU % and memory % are its own. Executors decide only
*where* the processes run: a local thread pool waiting on subprocesses (default) or Ray tasks
on a cluster. The driver alone writes the results store: it claims each run just before it
starts (so sweeps sharing a database split the work instead of repeating it), refreshes the
leases of its in-flight runs, and on Ctrl-C/SIGTERM stops its runs and marks them
``interrupted``.

On Ray no shared filesystem is assumed: a task runs the *node's own* ``python -m vslam.cli``
into a node-local temporary folder and returns the files the run wrote (size-bounded) as
bytes; the driver writes them under its own output folder. A task lost with its node is
submitted again (bounded attempts, counted in the store).
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import FrameType
from typing import Any, Protocol

from tuning.grid import Value, settings_hash
from tuning.store import ClaimResult, Owner, ResultsStore, RunKey
from vslam.errors import SettingsError, SweepError

__all__ = [
    "Executor",
    "JobOutcome",
    "LocalExecutor",
    "RayExecutor",
    "RunCommand",
    "RunCounts",
    "RunJob",
    "execute_job",
    "local_workers",
    "make_jobs",
    "run_jobs",
    "run_jobs_counted",
    "variant_of",
    "vslam_run_argv",
]

log = logging.getLogger(__name__)

DEFAULT_LAUNCHER: tuple[str, ...] = (sys.executable, "-m", "vslam.cli")
#: CPUs one SLAM run uses (tracking thread + mapping thread + BA worker process).
DEFAULT_CPUS_PER_RUN = 2
#: The files a run writes that travel back from a Ray node (``*.rrd`` only when asked);
#: ``ground_truth.tum`` / ``ins.tum`` (when the sequence has them) so ``vslam report`` works
#: on the driver's copy as on a local run folder.
RESULT_FILES: tuple[str, ...] = ("run.json", "frames.tum", "keyframes.tum", "frames_final.tum",
                                 "stderr.log", "ground_truth.tum", "ins.tum")
#: A run whose files exceed this many bytes is refused (stored failed), not truncated.
DEFAULT_RETURN_MAX_BYTES = 256 * 2**20
#: ``stderr.log`` keeps its last this many bytes when it travels back (a marked cut).
STDERR_MAX_BYTES = 2**20
#: ``--ship-data`` refuses a sequence folder larger than this.
DEFAULT_SHIP_MAX_BYTES = 2 * 2**30
#: Attempts per run on Ray when its node or worker dies (then it is stored failed).
DEFAULT_MAX_ATTEMPTS = 2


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
    attempts: int = 1
    node: str | None = None


@dataclass(frozen=True)
class RunCommand:
    """Builds one run's command line: ``LAUNCHER run URI --out DIR --seed S --set K=V …``.

    The launcher is the job's own when it has one, else this builder's; None (default) is
    ``sys.executable -m vslam.cli`` evaluated where the command is built — on a Ray node, that
    node's interpreter and package, not the driver's path. Picklable, so Ray tasks carry it.
    """

    launcher: tuple[str, ...] | None = None

    def __call__(self, job: RunJob) -> list[str]:
        prefix = job.launcher or self.launcher or (sys.executable, "-m", "vslam.cli")
        argv = [*prefix, "run", job.sequence, "--out", job.out_dir,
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


def _die_with_parent() -> None:
    """In a run process before exec (Linux): SIGKILL it when the process that started it dies,
    so a cancelled or killed Ray worker leaves no orphan run eating its node's CPUs."""
    import ctypes

    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def execute_job(job: RunJob, argv_builder: ArgvBuilder = vslam_run_argv,
                children: _Children | None = None,
                die_with_parent: bool = False) -> JobOutcome:
    """Run one job in a subprocess and read its ``run.json``; never raises for a failed run.
    ``die_with_parent`` (Linux): the run is killed if this process dies."""
    start = time.perf_counter()
    out = Path(job.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "run.json").unlink(missing_ok=True)
    try:
        pre = _die_with_parent if die_with_parent and sys.platform.startswith("linux") \
            else None
        proc = subprocess.Popen(argv_builder(job), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, preexec_fn=pre)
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


@dataclass(frozen=True)
class NodeResult:
    """What a Ray task sends back: the outcome (keyed to the driver's job), the bytes of the
    files the run wrote in its node-local folder, and where that folder was."""

    outcome: JobOutcome
    files: dict[str, bytes]
    node_id: str
    host: str
    node_dir: str


def _dir_bytes(path: Path) -> int:
    """Total size of the regular files under ``path`` (a file: its size)."""
    if path.is_file():
        return path.stat().st_size
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def shippable_path(uri: str) -> Path | None:
    """The folder (or bag file) ``--ship-data`` would send for ``uri``; None for a
    ``synthetic:`` URI, which every node renders itself."""
    from vslam.io.sequences import parse_uri

    spec = parse_uri(uri)
    if spec.scheme == "synthetic":
        return None
    return spec.path()


def check_ship_sizes(sequences: Iterable[str], max_bytes: int) -> dict[str, int]:
    """Sizes of the sequence folders ``--ship-data`` would send; refuses the first one over
    ``max_bytes`` (one line naming it) before anything runs."""
    sizes: dict[str, int] = {}
    for uri in sequences:
        path = shippable_path(uri)
        if path is None or not path.exists():
            continue
        n = _dir_bytes(path)
        if n > max_bytes:
            raise SettingsError(
                f"{uri}: --ship-data: the sequence is {n / 2**20:.3g} MiB, over the "
                f"{max_bytes / 2**20:.3g} MiB cap (--ship-data-max-mb); put it on every node "
                f"at the same path instead")
        sizes[uri] = n
    return sizes


def _pack(path: Path) -> bytes:
    """A tar of ``path`` (folder or file) with the path's name as its only top entry."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(str(path), arcname=path.name)
    return buf.getvalue()


def _unpack_cached(blob_ref: Any, digest: str, name: str) -> Path:
    """The shipped sequence on this node: extracted once per node into the node's temporary
    folder (concurrent tasks race to one atomic rename), then reused."""
    import ray

    root = Path(tempfile.gettempdir()) / f"vslam-shipped-{digest}"
    if not root.exists():
        staging = Path(tempfile.mkdtemp(prefix=f".vslam-shipped-{digest}-"))
        with tarfile.open(fileobj=io.BytesIO(ray.get(blob_ref)), mode="r") as tar:
            tar.extractall(staging, filter="data")
        try:
            os.rename(staging, root)
        except OSError:  # another task of this node got there first
            shutil.rmtree(staging, ignore_errors=True)
    return root / name


def _collect(node_dir: Path, include_rerun: bool, max_bytes: int) -> tuple[dict[str, bytes],
                                                                             str | None]:
    """The result files of a run folder as bytes (``stderr.log`` cut to its last
    :data:`STDERR_MAX_BYTES`), or an error when they exceed ``max_bytes`` together."""
    names = [n for n in RESULT_FILES if (node_dir / n).is_file()]
    if include_rerun:
        names += sorted(f.name for f in node_dir.glob("*.rrd") if f.is_file())
    files: dict[str, bytes] = {}
    for name in names:
        data = (node_dir / name).read_bytes()
        if name == "stderr.log" and len(data) > STDERR_MAX_BYTES:
            cut = len(data) - STDERR_MAX_BYTES
            data = f"[first {cut} bytes cut on the node]\n".encode() + data[cut:]
        files[name] = data
    total = sum(len(b) for b in files.values())
    if total > max_bytes:
        return {"stderr.log": files.get("stderr.log", b"")}, (
            f"the run wrote {total / 2**20:.3g} MiB, over the {max_bytes / 2**20:.3g} MiB "
            f"that may return from a Ray node")
    return files, None


def run_on_node(job: RunJob, argv_builder: ArgvBuilder, include_rerun: bool, max_bytes: int,
                shipped: list[Any] | None) -> NodeResult:
    """The body of a Ray task: run ``job`` into a folder of this node's temporary directory
    (never the driver's path), collect its files, remove the folder.

    ``shipped`` is ``[ObjectRef, digest, name, location]`` of a ``--ship-data`` sequence (in a
    list so Ray does not fetch it for tasks of nodes that already hold it)."""
    import ray

    node_id = ray.get_runtime_context().get_node_id()
    tag = f"{job.key.settings_hash[:12]}-rep{job.repetition}"
    node_dir = Path(tempfile.mkdtemp(prefix=f"vslam-run-{node_id[:8]}-{tag}-"))
    try:
        local = replace(job, out_dir=str(node_dir))
        if shipped is not None:
            ref, digest, name, location = shipped
            here = _unpack_cached(ref, digest, name)
            local = replace(local, sequence=job.sequence.replace(location, str(here), 1))
        outcome = execute_job(local, argv_builder, die_with_parent=True)
        files, too_big = _collect(node_dir, include_rerun, max_bytes)
        if too_big is not None:
            outcome = JobOutcome(job, False, None, too_big, outcome.wall_s)
        outcome = replace(outcome, job=job, node=node_id)
        return NodeResult(outcome, files, node_id, os.uname().nodename, str(node_dir))
    finally:
        shutil.rmtree(node_dir, ignore_errors=True)


def write_run_files(out_dir: Path, files: Mapping[str, bytes]) -> None:
    """Put a run's returned files at ``out_dir`` atomically: a sibling temporary folder, then
    one rename (an older folder of the same run is replaced whole)."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = out_dir.parent / f".{out_dir.name}.incoming-{uuid.uuid4().hex[:8]}"
    staging.mkdir()
    for name, data in files.items():
        (staging / Path(name).name).write_bytes(data)
    old = None
    if out_dir.exists():
        old = out_dir.parent / f".{out_dir.name}.old-{uuid.uuid4().hex[:8]}"
        os.rename(out_dir, old)
    os.rename(staging, out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _system_failures() -> tuple[type[BaseException], ...]:
    """Ray's errors for a task lost with its worker or node (retried), not raised by it."""
    import ray.exceptions as rex

    names = ("NodeDiedError", "WorkerCrashedError", "LocalRayletDiedError", "ObjectLostError",
             "OwnerDiedError", "RaySystemError", "ObjectFetchTimedOutError")
    return tuple(getattr(rex, n) for n in names if hasattr(rex, n))


@dataclass
class RayExecutor:
    """The same jobs as Ray tasks on a cluster at ``address`` (or a local Ray of
    ``num_cpus``), each reserving ``cpus_per_run`` CPUs and writing only on its own node.

    A task lost with its node or worker is submitted again until ``max_attempts`` (the
    driver counts; Ray's own ``max_retries`` is 0 so every attempt is seen and stored). A run
    that exits with an error is not retried: it would fail the same way."""

    address: str | None = None
    num_cpus: int | None = None
    argv_builder: ArgvBuilder = field(default=vslam_run_argv)
    cpus_per_run: float = DEFAULT_CPUS_PER_RUN
    max_attempts: int = DEFAULT_MAX_ATTEMPTS
    ship_data: bool = False
    ship_max_bytes: int = DEFAULT_SHIP_MAX_BYTES
    return_max_bytes: int = DEFAULT_RETURN_MAX_BYTES
    include_rerun: bool = False
    on_node_result: Callable[[NodeResult], None] | None = None
    max_in_flight: int | None = None  # None: submit every job at once; N: pull lazily

    def __post_init__(self) -> None:
        if isinstance(self.cpus_per_run, bool) or not isinstance(self.cpus_per_run, (int, float)) \
                or not self.cpus_per_run > 0:
            raise SettingsError(f"--cpus-per-run: expected a number > 0, got "
                                f"{self.cpus_per_run!r}")
        if isinstance(self.max_attempts, bool) or not isinstance(self.max_attempts, int) \
                or self.max_attempts < 1:
            raise SettingsError(f"max_attempts: expected an integer >= 1, got "
                                f"{self.max_attempts!r}")

    def _connect(self, ray: Any) -> bool:
        """Join the cluster (or start a local Ray); True when this call started it."""
        if ray.is_initialized():
            return False
        try:
            if self.address:
                ray.init(address=self.address, log_to_driver=False)
            else:
                ray.init(num_cpus=self.num_cpus, log_to_driver=False, include_dashboard=False)
        except (ConnectionError, RuntimeError, ValueError) as err:
            where = self.address or "a local Ray"
            raise SweepError(f"cannot connect to Ray at {where}: {err}") from err
        return True

    def _check_fits(self, ray: Any) -> None:
        """Refuse a ``cpus_per_run`` no live node can give (the tasks would wait forever)."""
        biggest = max((float(n.get("Resources", {}).get("CPU", 0.0)) for n in ray.nodes()
                       if n.get("Alive")), default=0.0)
        if biggest < self.cpus_per_run:
            raise SweepError(f"--cpus-per-run {self.cpus_per_run:g}: the largest Ray node has "
                             f"{biggest:g} CPUs, so no run could ever start")

    def run(self, jobs: Iterable[RunJob]) -> Iterator[JobOutcome]:
        """Submit every job as a task and yield outcomes as they complete (files written
        under each job's ``out_dir`` first)."""
        try:
            import ray
        except ImportError as err:
            raise SweepError(
                "--executor ray needs Ray: pip install 'vslam-workbench[cluster]'"
            ) from err
        started_here = self._connect(ray)
        try:
            self._check_fits(ray)
            lost = _system_failures()
            task = ray.remote(run_on_node).options(num_cpus=self.cpus_per_run, max_retries=0)
            shipped: dict[str, list[Any]] = {}

            def ship(job: RunJob) -> list[Any] | None:
                if not self.ship_data:
                    return None
                if job.sequence not in shipped:
                    path = shippable_path(job.sequence)
                    if path is None:
                        return None
                    check_ship_sizes([job.sequence], self.ship_max_bytes)
                    blob = _pack(path)
                    digest = hashlib.sha256(blob).hexdigest()[:16]
                    from vslam.io.sequences import parse_uri

                    shipped[job.sequence] = [ray.put(blob), digest, path.name,
                                             parse_uri(job.sequence).location]
                    log.info("shipped %s (%.1f MiB) to Ray's object store", job.sequence,
                             len(blob) / 2**20)
                return shipped[job.sequence]

            def submit(job: RunJob) -> Any:
                return task.remote(job, self.argv_builder, self.include_rerun,
                                   self.return_max_bytes, ship(job))

            pending: dict[Any, tuple[RunJob, int, float]] = {}
            todo = iter(jobs)

            def fill() -> None:
                while self.max_in_flight is None or len(pending) < self.max_in_flight:
                    job = next(todo, None)
                    if job is None:
                        return
                    pending[submit(job)] = (job, 1, time.perf_counter())

            fill()
            try:
                while pending:
                    ready, _ = ray.wait(list(pending), num_returns=1)
                    for ref in ready:
                        job, attempt, t0 = pending.pop(ref)
                        try:
                            res: NodeResult = ray.get(ref)
                        except lost as err:
                            reason = str(err).strip().splitlines()[0] if str(err).strip() \
                                else type(err).__name__
                            if attempt < self.max_attempts:
                                log.warning("run %s on %s: lost with its Ray worker/node "
                                            "(attempt %d of %d): %s; submitting it again",
                                            job.key.settings_hash, job.sequence, attempt,
                                            self.max_attempts, reason)
                                pending[submit(job)] = (job, attempt + 1, t0)
                                continue
                            yield JobOutcome(job, False, None,
                                             f"lost with its Ray worker or node "
                                             f"{attempt} times: "
                                             f"{type(err).__name__}: {reason}",
                                             time.perf_counter() - t0, attempt)
                            continue
                        except Exception as err:
                            yield JobOutcome(job, False, None, f"ray task failed: {err}",
                                             time.perf_counter() - t0, attempt)
                            continue
                        write_run_files(Path(job.out_dir), res.files)
                        if self.on_node_result is not None:
                            self.on_node_result(res)
                        yield replace(res.outcome, attempts=attempt)
                    fill()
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
