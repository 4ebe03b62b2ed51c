"""Sweep runs as Ray tasks on a cluster, with no shared filesystem assumed.

A task runs the *node's own* ``python -m vslam.cli`` into a node-local temporary folder and
returns the files the run wrote (size-bounded) as bytes; the driver writes them under its own
output folder. ``--ship-data`` sends a sequence folder through Ray's object store once per
node. A task lost with its node is submitted again (bounded attempts, counted in the store).
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import shutil
import tarfile
import tempfile
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tuning.jobs import (
    DEFAULT_CPUS_PER_RUN,
    ArgvBuilder,
    JobOutcome,
    RunJob,
    execute_job,
    vslam_run_argv,
)
from vslam.cluster import start_ray
from vslam.errors import SettingsError, SweepError

__all__ = [
    "DEFAULT_MAX_ATTEMPTS",
    "DEFAULT_RETURN_MAX_BYTES",
    "DEFAULT_SHIP_MAX_BYTES",
    "RESULT_FILES",
    "STDERR_MAX_BYTES",
    "NodeResult",
    "RayExecutor",
    "check_ship_sizes",
    "run_on_node",
    "shippable_path",
    "write_run_files",
]

log = logging.getLogger(__name__)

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
        with start_ray(self.address, num_cpus=self.num_cpus, error=SweepError,
                       missing="--executor ray needs Ray: pip install "
                               "'vslam-workbench[cluster]'") as ray:
            self._check_fits(ray)
            yield from _RayTasks(self, ray, jobs).outcomes()


class _RayTasks:
    """The tasks of one :meth:`RayExecutor.run`: those in flight (job, attempt, start time),
    the sequences shipped so far, and what to do with each one that finishes."""

    def __init__(self, executor: RayExecutor, ray: Any, jobs: Iterable[RunJob]) -> None:
        self.executor = executor
        self.ray = ray
        self.task = ray.remote(run_on_node).options(num_cpus=executor.cpus_per_run,
                                                     max_retries=0)
        self.lost = _system_failures()
        self.shipped: dict[str, list[Any]] = {}
        self.pending: dict[Any, tuple[RunJob, int, float]] = {}
        self.todo = iter(jobs)

    def ship(self, job: RunJob) -> list[Any] | None:
        """The ``run_on_node`` ``shipped`` argument of ``job`` (the sequence is put in Ray's
        object store on first use), or None without ``--ship-data`` or for a synthetic URI."""
        if not self.executor.ship_data:
            return None
        if job.sequence not in self.shipped:
            path = shippable_path(job.sequence)
            if path is None:
                return None
            check_ship_sizes([job.sequence], self.executor.ship_max_bytes)
            blob = _pack(path)
            digest = hashlib.sha256(blob).hexdigest()[:16]
            from vslam.io.sequences import parse_uri

            self.shipped[job.sequence] = [self.ray.put(blob), digest, path.name,
                                          parse_uri(job.sequence).location]
            log.info("shipped %s (%.1f MiB) to Ray's object store", job.sequence,
                     len(blob) / 2**20)
        return self.shipped[job.sequence]

    def submit(self, job: RunJob, attempt: int, t0: float) -> None:
        """Start one attempt of ``job`` as a task."""
        ex = self.executor
        ref = self.task.remote(job, ex.argv_builder, ex.include_rerun, ex.return_max_bytes,
                               self.ship(job))
        self.pending[ref] = (job, attempt, t0)

    def fill(self) -> None:
        """Submit jobs until ``max_in_flight`` are pending (all of them when it is None)."""
        limit = self.executor.max_in_flight
        while limit is None or len(self.pending) < limit:
            job = next(self.todo, None)
            if job is None:
                return
            self.submit(job, 1, time.perf_counter())

    def settle(self, ref: Any) -> JobOutcome | None:
        """The outcome of a finished task (its files written first), or None when the task
        was lost with its node or worker and has been submitted again."""
        job, attempt, t0 = self.pending.pop(ref)
        try:
            res: NodeResult = self.ray.get(ref)
        except self.lost as err:
            reason = str(err).strip().splitlines()[0] if str(err).strip() \
                else type(err).__name__
            if attempt < self.executor.max_attempts:
                log.warning("run %s on %s: lost with its Ray worker/node (attempt %d of %d): "
                            "%s; submitting it again", job.key.settings_hash, job.sequence,
                            attempt, self.executor.max_attempts, reason)
                self.submit(job, attempt + 1, t0)
                return None
            return JobOutcome(job, False, None, f"lost with its Ray worker or node {attempt} "
                              f"times: {type(err).__name__}: {reason}",
                              time.perf_counter() - t0, attempt)
        except Exception as err:
            return JobOutcome(job, False, None, f"ray task failed: {err}",
                              time.perf_counter() - t0, attempt)
        write_run_files(Path(job.out_dir), res.files)
        if self.executor.on_node_result is not None:
            self.executor.on_node_result(res)
        return replace(res.outcome, attempts=attempt)

    def outcomes(self) -> Iterator[JobOutcome]:
        """Yield outcomes in completion order; on any exit before the end (interrupt,
        error, the consumer closing) the tasks still pending are cancelled."""
        self.fill()
        try:
            while self.pending:
                ready, _ = self.ray.wait(list(self.pending), num_returns=1)
                for ref in ready:
                    outcome = self.settle(ref)
                    if outcome is not None:
                        yield outcome
                self.fill()
        except BaseException:
            for ref in self.pending:
                self.ray.cancel(ref, force=True)
            raise
