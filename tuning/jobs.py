"""One sweep run: what it is (:class:`RunJob`), its command line, and running it as a process.

Each run is its own OS process (``vslam run``) so its CPU % and memory % are its own;
:func:`execute_job` runs one and reads its ``run.json``. The executors in
:mod:`tuning.runner` (local) and :mod:`tuning.ray_executor` (Ray) decide only where.
"""

from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tuning.grid import Value, settings_hash
from tuning.store import RunKey

__all__ = [
    "DEFAULT_CPUS_PER_RUN",
    "DEFAULT_LAUNCHER",
    "ArgvBuilder",
    "JobOutcome",
    "RunCommand",
    "RunJob",
    "execute_job",
    "variant_of",
    "vslam_run_argv",
]

DEFAULT_LAUNCHER: tuple[str, ...] = (sys.executable, "-m", "vslam.cli")
#: CPUs one SLAM run uses (tracking thread + mapping thread + BA worker process).
DEFAULT_CPUS_PER_RUN = 2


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
