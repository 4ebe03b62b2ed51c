"""``tuning.ray_executor`` without starting Ray: the driver's task loop (``RayExecutor.run``)
against a stand-in ``ray`` whose tasks succeed, are lost with their node or fail as scripted,
so retries, attempt counts, the in-flight bound, cancellation on an early stop and the CPU
check can be checked exactly; the node side (``run_on_node``) with a stand-in runtime context
and the fake ``vslam run``; and the ``--ship-data`` helpers (sizes against ``os.walk``, the
packed folder against the original bytes). Real-Ray runs are in ``test_runner.py`` and
``test_ray_cluster.py`` (slow)."""

from __future__ import annotations

import hashlib
import io
import json
import os
import sys
import tarfile
import tempfile
import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

import tuning.ray_executor as rx
from tests.support.tuning_fake_run import figures
from tuning.jobs import JobOutcome, RunCommand, RunJob
from tuning.ray_executor import (
    NodeResult,
    RayExecutor,
    check_ship_sizes,
    run_on_node,
    shippable_path,
)
from vslam.errors import SettingsError, SweepError

FAKE_CMD = RunCommand((sys.executable, str(Path(__file__).resolve().parents[1] / "support"
                                           / "tuning_fake_run.py")))
CELL = (("ORBextractor.nFeatures", 1000),)


class LostError(Exception):
    """Stands in for Ray's node/worker-died errors (``_system_failures``)."""


def _job(tmp_path: Path, name: str, sequence: str = "synthetic:a") -> RunJob:
    return RunJob(sequence, CELL, 0, 1, str(tmp_path / "driver" / name))


def _ok(job: RunJob) -> NodeResult:
    body = json.dumps({"job": Path(job.out_dir).name}).encode()
    out = JobOutcome(job, True, {"job": Path(job.out_dir).name}, None, 0.1, node="n1")
    return NodeResult(out, {"run.json": body, "stderr.log": b""}, "n1", "host", "/tmp/x")


class _Ref:
    def __init__(self, n: int, job: RunJob, shipped: list[Any] | None) -> None:
        self.n, self.job, self.shipped = n, job, shipped


class FakeRay:
    """What the task loop calls on the ``ray`` module. ``plan[out_dir name]`` lists, per
    attempt, an exception to raise or a NodeResult maker; ``wait`` hands back the newest
    task first, so completion order is not submission order."""

    def __init__(self, plan: dict[str, list[Any]], cpus: float = 4.0) -> None:
        self.plan = plan
        self.cpus = cpus
        self.fn: Any = None
        self.opts: dict[str, Any] = {}
        self.submitted: list[_Ref] = []
        self.done: list[_Ref] = []
        self.cancelled: list[tuple[_Ref, bool]] = []
        self.puts: list[bytes] = []
        self.peak = 0

    # ray.remote(fn).options(...).remote(*args)
    def remote(self, fn: Any) -> FakeRay:
        self.fn = fn
        return self

    def options(self, **kw: Any) -> Any:
        self.opts = kw
        ray = self

        class Task:
            @staticmethod
            def remote(job: RunJob, argv: Any, rerun: bool, max_bytes: int,
                       shipped: list[Any] | None) -> _Ref:
                ref = _Ref(len(ray.submitted), job, shipped)
                ray.submitted.append(ref)
                ray.peak = max(ray.peak, len(ray.submitted) - len(ray.done))
                return ref

        return Task

    def wait(self, refs: list[_Ref], num_returns: int = 1) -> tuple[list[_Ref], list[_Ref]]:
        assert num_returns == 1
        newest = max(refs, key=lambda r: r.n)
        return [newest], [r for r in refs if r is not newest]

    def get(self, ref: _Ref) -> NodeResult:
        self.done.append(ref)
        act = self.plan[Path(ref.job.out_dir).name].pop(0)
        if isinstance(act, BaseException):
            raise act
        result: NodeResult = act(ref.job)
        return result

    def cancel(self, ref: _Ref, force: bool = False) -> None:
        self.cancelled.append((ref, force))

    def put(self, blob: bytes) -> tuple[str, int]:
        self.puts.append(blob)
        return ("object", len(self.puts))

    def nodes(self) -> list[dict[str, Any]]:
        return [{"Alive": True, "Resources": {"CPU": self.cpus}},
                {"Alive": False, "Resources": {"CPU": 64.0}}]  # dead: does not count


@pytest.fixture
def fake_ray(monkeypatch: pytest.MonkeyPatch) -> Callable[..., FakeRay]:
    """Make ``RayExecutor.run`` use a FakeRay (returned by the factory) instead of Ray."""
    made: dict[str, FakeRay] = {}

    def factory(plan: dict[str, list[Any]], cpus: float = 4.0) -> FakeRay:
        made["ray"] = FakeRay(plan, cpus)
        return made["ray"]

    @contextmanager
    def start_ray(address: Any, **kw: Any) -> Iterator[FakeRay]:
        assert kw["error"] is SweepError and "pip install" in kw["missing"]
        yield made["ray"]

    monkeypatch.setattr(rx, "start_ray", start_ray)
    monkeypatch.setattr(rx, "_system_failures", lambda: (LostError,))
    return factory


# --------------------------------------------------------------------------- task loop
def test_lost_tasks_are_retried_and_counted_failures_are_not(
    tmp_path: Path, fake_ray: Callable[..., FakeRay]
) -> None:
    """Job a is lost once then succeeds (2 attempts, its files written to its driver
    folder, ``on_node_result`` called); b is lost twice with max_attempts 2 (failed, reason
    = first line of the error, 2 attempts); c's task raises another error (failed at once,
    never resubmitted). Tasks reserve ``cpus_per_run`` CPUs and Ray's own retries are off."""
    a, b, c = (_job(tmp_path, n) for n in "abc")
    ray = fake_ray({"a": [LostError("node died"), _ok],
                    "b": [LostError(""), LostError("worker crashed\nx")],
                    "c": [ValueError("boom")]})
    seen: list[NodeResult] = []
    ex = RayExecutor(argv_builder=FAKE_CMD, cpus_per_run=1.5, max_attempts=2,
                     on_node_result=seen.append)
    outs = {Path(o.job.out_dir).name: o for o in ex.run([a, b, c])}
    assert ray.fn is run_on_node and ray.opts == {"num_cpus": 1.5, "max_retries": 0}
    assert outs["a"].ok and outs["a"].attempts == 2 and outs["a"].job is a
    assert json.loads((Path(a.out_dir) / "run.json").read_text()) == {"job": "a"}
    assert [r.outcome.job for r in seen] == [a]
    assert not outs["b"].ok and outs["b"].attempts == 2
    assert outs["b"].error == "lost with its Ray worker or node 2 times: LostError: worker crashed"
    assert not outs["c"].ok and outs["c"].attempts == 1
    assert outs["c"].error == "ray task failed: boom"
    assert [Path(r.job.out_dir).name for r in ray.submitted].count("c") == 1
    assert [Path(r.job.out_dir).name for r in ray.submitted].count("b") == 2
    assert not Path(b.out_dir).exists() and not Path(c.out_dir).exists()
    assert ray.cancelled == []


@pytest.mark.parametrize(("limit", "peak"), [(2, 2), (None, 5)])
def test_in_flight_tasks_never_exceed_max_in_flight(
    tmp_path: Path, fake_ray: Callable[..., FakeRay], limit: int | None, peak: int
) -> None:
    """With ``max_in_flight`` 2, at most 2 tasks are outstanding at any time; without it,
    all 5 are submitted at once; either way every job gives one outcome."""
    jobs = [_job(tmp_path, f"j{i}") for i in range(5)]
    ray = fake_ray({f"j{i}": [_ok] for i in range(5)})
    outs = list(RayExecutor(argv_builder=FAKE_CMD, cpus_per_run=1,
                            max_in_flight=limit).run(jobs))
    assert sorted(Path(o.job.out_dir).name for o in outs) == [f"j{i}" for i in range(5)]
    assert ray.peak == peak and len(ray.submitted) == 5


def test_stopping_early_cancels_the_pending_tasks(
    tmp_path: Path, fake_ray: Callable[..., FakeRay]
) -> None:
    """The consumer takes one outcome and closes the iterator: the two tasks still pending
    are cancelled (forcefully); nothing else is fetched."""
    jobs = [_job(tmp_path, f"j{i}") for i in range(3)]
    ray = fake_ray({f"j{i}": [_ok] for i in range(3)})
    gen = RayExecutor(argv_builder=FAKE_CMD, cpus_per_run=1).run(jobs)
    first = next(gen)
    gen.close()
    assert first.job is jobs[2]  # the newest finished first
    assert sorted((r.job.out_dir, force) for r, force in ray.cancelled) == [
        (jobs[0].out_dir, True), (jobs[1].out_dir, True)]
    assert len(ray.done) == 1


def test_a_run_bigger_than_every_node_is_refused_before_submitting(
    tmp_path: Path, fake_ray: Callable[..., FakeRay]
) -> None:
    """8 CPUs per run when the largest live node has 4 (a dead one of 64 does not count):
    SweepError, and no task is submitted (it would wait forever)."""
    ray = fake_ray({"a": [_ok]}, cpus=4.0)
    with pytest.raises(SweepError, match=r"--cpus-per-run 8: the largest Ray node has 4 CPUs"):
        list(RayExecutor(argv_builder=FAKE_CMD, cpus_per_run=8).run([_job(tmp_path, "a")]))
    assert ray.submitted == []


@pytest.mark.parametrize("kw", [{"cpus_per_run": 0}, {"cpus_per_run": -1.0},
                                {"cpus_per_run": True}, {"cpus_per_run": "2"},
                                {"max_attempts": 0}, {"max_attempts": 1.5},
                                {"max_attempts": True}])
def test_bad_executor_settings_are_refused(kw: dict[str, Any]) -> None:
    """CPUs per run must be a number > 0, attempts an integer >= 1 (bools are neither)."""
    with pytest.raises(SettingsError, match=r"expected (a number > 0|an integer >= 1)"):
        RayExecutor(**kw)


# --------------------------------------------------------------------------- ship data
def _sequence(tmp_path: Path) -> Path:
    seq = tmp_path / "my_seq"
    (seq / "mav0" / "cam0").mkdir(parents=True)
    (seq / "mav0" / "cam0" / "data.csv").write_text("1,a.png\n2,b.png\n")
    (seq / "mav0" / "img.bin").write_bytes(bytes(range(256)) * 40)
    return seq


def _walk_bytes(path: Path) -> dict[str, bytes]:
    out = {}
    for root, _, names in os.walk(path):
        for n in names:
            p = Path(root) / n
            out[str(p.relative_to(path))] = p.read_bytes()
    return out


def test_ship_sizes_and_the_shippable_path(tmp_path: Path) -> None:
    """A folder URI ships its folder (size = the sum of its files per ``os.walk``); a
    synthetic URI ships nothing, nor does a missing path; over the cap is a SettingsError
    naming the URI and both sizes in MiB, before anything runs."""
    seq = _sequence(tmp_path)
    uri = f"euroc:{seq}"
    assert shippable_path(uri) == seq and shippable_path("synthetic:lemniscate?laps=1") is None
    total = sum(len(b) for b in _walk_bytes(seq).values())
    assert total == 16 + 10240  # the two files as written
    sizes = check_ship_sizes([uri, "synthetic:a", f"euroc:{tmp_path / 'absent'}"], total)
    assert sizes == {uri: total}
    with pytest.raises(SettingsError) as err:
        check_ship_sizes([uri], 1000)
    msg = str(err.value)
    assert msg.startswith(f"{uri}: --ship-data: the sequence is {total / 2**20:.3g} MiB")
    assert f"over the {1000 / 2**20:.3g} MiB cap" in msg


def test_ship_data_puts_each_sequence_once_as_a_tar_of_the_folder(
    tmp_path: Path, fake_ray: Callable[..., FakeRay]
) -> None:
    """Two jobs on one folder sequence and one synthetic: the folder goes into the object
    store once, as a tar whose files are the folder's bytes under its name; both its tasks
    get ``[ref, sha256(tar)[:16], name, location]``; the synthetic job gets None."""
    seq = _sequence(tmp_path)
    uri = f"euroc:{seq}"
    jobs = [_job(tmp_path, "a", uri), _job(tmp_path, "b", uri), _job(tmp_path, "c")]
    ray = fake_ray({n: [_ok] for n in "abc"})
    list(RayExecutor(argv_builder=FAKE_CMD, cpus_per_run=1, ship_data=True).run(jobs))
    (blob,) = ray.puts
    shipped = {Path(r.job.out_dir).name: r.shipped for r in ray.submitted}
    assert shipped["c"] is None
    assert shipped["a"] == shipped["b"] == [("object", 1), hashlib.sha256(blob).hexdigest()[:16],
                                            "my_seq", str(seq)]
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        members = {m.name: tar.extractfile(m) for m in tar.getmembers() if m.isfile()}
        got = {name: fh.read() for name, fh in members.items() if fh is not None}
    assert got == {f"my_seq/{k}": v for k, v in _walk_bytes(seq).items()}


def test_ship_data_over_the_cap_stops_the_sweep(
    tmp_path: Path, fake_ray: Callable[..., FakeRay]
) -> None:
    """A sequence over ``ship_max_bytes`` is refused when its first task would be sent."""
    seq = _sequence(tmp_path)
    ray = fake_ray({"a": [_ok]})
    ex = RayExecutor(argv_builder=FAKE_CMD, cpus_per_run=1, ship_data=True, ship_max_bytes=10)
    with pytest.raises(SettingsError, match="--ship-data"):
        list(ex.run([_job(tmp_path, "a", f"euroc:{seq}")]))
    assert ray.puts == [] and ray.submitted == []


# --------------------------------------------------------------------------- node side
@pytest.fixture
def node(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A stand-in Ray runtime (node id, object store ``get``) and a node temp folder."""
    tmp = tmp_path / "node-tmp"
    tmp.mkdir()
    mod = types.ModuleType("ray")
    ctx = types.SimpleNamespace(get_node_id=lambda: "abcdef0123456789")
    mod.get_runtime_context = lambda: ctx  # type: ignore[attr-defined]
    mod.get = lambda ref: ref[1]  # type: ignore[attr-defined]  # ("blob", bytes)
    monkeypatch.setitem(sys.modules, "ray", mod)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    return tmp


def test_run_on_node_runs_in_a_node_folder_and_returns_its_files(
    tmp_path: Path, node: Path
) -> None:
    """The run writes into a fresh folder of the node's temp dir (named by node id and run),
    never the driver's path; its run.json comes back as bytes (the fake run's known
    figures), keyed to the driver's job, and the node folder is removed."""
    job = _job(tmp_path, "a")
    res = run_on_node(job, FAKE_CMD, False, 2**20, None)
    assert res.outcome.ok and res.outcome.job is job and res.outcome.node == "abcdef0123456789"
    assert (res.node_id, res.host) == ("abcdef0123456789", os.uname().nodename)
    name = Path(res.node_dir).name
    assert Path(res.node_dir).parent == node
    assert name.startswith(f"vslam-run-abcdef01-{job.key.settings_hash[:12]}-rep0-")
    assert not Path(res.node_dir).exists() and not Path(job.out_dir).exists()
    assert set(res.files) == {"run.json", "stderr.log"}
    got = json.loads(res.files["run.json"])
    assert {k: got[k] for k in ("ape_kf_rmse", "cpu_percent", "seed")} == {
        k: figures({"ORBextractor.nFeatures": "1000"}, 1)[k]
        for k in ("ape_kf_rmse", "cpu_percent", "seed")}


def test_run_on_node_reads_a_shipped_sequence_from_one_extracted_copy(
    tmp_path: Path, node: Path
) -> None:
    """With a shipped sequence the run's URI points at the node's extracted copy (same
    bytes as the original folder); a second run on the node reuses that copy; a run whose
    files exceed the cap comes back failed with only its stderr."""
    seq = _sequence(tmp_path)
    uri = f"euroc:{seq}"
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(str(seq), arcname=seq.name)
    blob = buf.getvalue()
    digest = hashlib.sha256(blob).hexdigest()[:16]
    shipped = [("blob", blob), digest, seq.name, str(seq)]
    copy = node / f"vslam-shipped-{digest}" / "my_seq"
    for name in ("a", "b"):
        res = run_on_node(_job(tmp_path, name, uri), FAKE_CMD, False, 2**20, shipped)
        assert res.outcome.ok and res.outcome.job.sequence == uri  # the key keeps the URI
        assert json.loads(res.files["run.json"])["sequence"] == f"euroc:{copy}"
    assert _walk_bytes(copy) == _walk_bytes(seq)
    assert sorted(p.name for p in node.iterdir()) == [f"vslam-shipped-{digest}"]
    res = run_on_node(_job(tmp_path, "c"), FAKE_CMD, False, 10, None)
    assert not res.outcome.ok and "over the" in (res.outcome.error or "")
    assert set(res.files) == {"stderr.log"}


def test_system_failures_are_rays_lost_task_errors() -> None:
    """The errors retried are Ray's own for a lost worker or node (Ray installed only)."""
    rex = pytest.importorskip("ray.exceptions", reason="ray is in the [cluster] extra")
    lost = rx._system_failures()
    assert rex.WorkerCrashedError in lost and rex.NodeDiedError in lost
    assert rex.RayTaskError not in lost  # an error raised by the task itself is not retried
