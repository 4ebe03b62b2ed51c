"""Issue 17: a sweep on a real two-node Ray cluster on this machine, no shared filesystem.

A head node (1 CPU) and a worker node (2 CPUs) start with their own Ray temp dirs and their own
``TMPDIR`` (the node-local folders runs write into). ``vslam sweep --executor ray`` runs as a
separate driver process, with ``tests/support/tuning_fake_run.py`` as the run (``--launcher``): it
writes into the folder the Ray task gives it, so the node-local folder and the return of the
files through Ray are exercised exactly as for ``vslam run``. In order: ``--cpus-per-run``
larger than any node is refused; with 2 CPUs a run only the worker node fits and runs one at a
time; then the worker node is killed mid-sweep and the sweep must still store every cell
exactly once, with the lost runs' attempts; finally the driver is killed and the same command
resumes with nothing lost or duplicated.
"""

from __future__ import annotations

import contextlib
import itertools
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tuning.grid import Grid, settings_hash
from tuning.store import ResultsStore

#: `make test` runs the suite on two xdist workers; Ray clusters share one worker.
pytestmark = pytest.mark.xdist_group("ray")

FAKE = str(Path(__file__).resolve().parents[1] / "support" / "tuning_fake_run.py")
SEQ = "synthetic:lemniscate?laps=0.05&speed=1&rate=10&width=480&height=320"
GRID = Grid((("ORBextractor.nFeatures", (1000, 2000)), ("ORBextractor.iniThFAST", (12, 20))))
GRID_YAML = "ORBextractor.nFeatures: [1000, 2000]\nORBextractor.iniThFAST: [12, 20]\n"
#: Node-local run folders: ``vslam-run-<node8>-<settings hash 12>-rep<r>-XXXX`` (runner).
NODE_DIR = re.compile(r"vslam-run-([0-9a-f]{8})-([0-9a-f]{12})-rep(\d+)-")


@dataclass
class TwoNodes:
    """The running cluster: its address, the worker node handle, each node's TMPDIR."""

    cluster: Any
    address: str
    worker: Any
    head_tmp: Path
    worker_tmp: Path


@pytest.fixture(scope="module")
def two_nodes() -> Iterator[TwoNodes]:
    """Head + one worker node on this machine (Ray's own node address), each with its own
    temp dirs; always torn down."""
    pytest.importorskip("ray", reason="ray is in the [cluster] extra")
    from ray.cluster_utils import Cluster

    root = Path(tempfile.mkdtemp(prefix="vrc-", dir="/tmp"))  # short: Ray's socket paths
    head_tmp, worker_tmp = root / "head_tmp", root / "worker_tmp"
    head_tmp.mkdir()
    worker_tmp.mkdir()
    cluster = None
    try:
        try:
            cluster = Cluster(initialize_head=True, head_node_args={
                "num_cpus": 1, "temp_dir": str(root / "ray"),
                "include_dashboard": False, "env_vars": {"TMPDIR": str(head_tmp)},
                "_system_config": {"health_check_initial_delay_ms": 0,
                                   "health_check_period_ms": 500,
                                   "health_check_timeout_ms": 500,
                                   "health_check_failure_threshold": 3}})
            worker = cluster.add_node(num_cpus=2, env_vars={"TMPDIR": str(worker_tmp)})
        except Exception as err:  # any failure to start is a visible skip
            pytest.skip(f"Ray cannot start a two-node cluster here: {type(err).__name__}: "
                        f"{err}")
        yield TwoNodes(cluster, cluster.address, worker, head_tmp, worker_tmp)
    finally:
        if cluster is not None:
            cluster.shutdown()
        shutil.rmtree(root, ignore_errors=True)


def _sweep(tmp: Path, name: str, address: str, sleep: float, cpus_per_run: int = 1,
           ) -> tuple[subprocess.Popen[str], Path, Path, Path]:
    """Start ``vslam sweep --executor ray`` as its own driver process (the same ``name``: the
    same command, so a rerun resumes)."""
    out, count = tmp / f"out_{name}", tmp / f"count_{name}"
    count.mkdir(exist_ok=True)
    grid = tmp / "g.yaml"
    grid.write_text(GRID_YAML)
    # the sleep is an argument: the driver's environment does not reach a Ray node's runs
    launcher = f"{sys.executable} {FAKE} --count-dir {count} --sleep {sleep}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "vslam.cli", "sweep", SEQ, "--grid", str(grid), "--executor",
         "ray", "--ray-address", address, "--cpus-per-run", str(cpus_per_run), "--out",
         str(out),
         "--launcher", launcher, "--no-plot"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, out, out / "results.sqlite", count


def _executions(count: Path) -> list[tuple[str, str, int, Path]]:
    """Every execution of a run: (node id prefix, settings hash 12, repetition, its folder)."""
    found = []
    for f in count.glob("*.start"):
        node_dir = Path(f.read_text())
        m = NODE_DIR.match(node_dir.name)
        assert m, f"run folder not made by a Ray task: {node_dir}"
        found.append((m[1], m[2], int(m[3]), node_dir))
    return found


def _kill_node(nodes: TwoNodes) -> None:
    """The worker machine dies: SIGKILL its raylet and every process under it (Ray workers and
    the runs they started), then let the cluster forget the node."""
    import psutil

    raylet = psutil.Process(nodes.worker.all_processes["raylet"][0].process.pid)
    victims = [*raylet.children(recursive=True), raylet]
    for proc in victims:
        with contextlib.suppress(psutil.NoSuchProcess):
            proc.kill()
    psutil.wait_procs(victims, timeout=10)
    nodes.cluster.remove_node(nodes.worker, allow_graceful=False)


@pytest.fixture
def drivers() -> Iterator[list[subprocess.Popen[str]]]:
    """Driver processes a test starts; killed if still alive when it ends (a failed test)."""
    procs: list[subprocess.Popen[str]] = []
    yield procs
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.slow
def test_sweep_on_two_nodes_returns_files_and_survives_a_dead_node(
    two_nodes: TwoNodes, tmp_path: Path, drivers: list[subprocess.Popen[str]]
) -> None:
    expected = {(settings_hash(c)[:12], 0) for c in GRID.cells()}
    # no node has 3 CPUs: refused in one line before any run, instead of waiting forever
    proc, out, db, count = _sweep(tmp_path, "big", two_nodes.address, 0.5, cpus_per_run=3)
    drivers.append(proc)
    _, err = proc.communicate(timeout=60)
    lines = [ln for ln in err.splitlines() if ln.startswith("vslam: error:")]
    assert proc.returncode == 2 and "Traceback" not in err, err
    assert lines == ["vslam: error: --cpus-per-run 3: the largest Ray node has 2 CPUs, so no "
                     "run could ever start"], err
    assert not list(count.iterdir())
    with ResultsStore(db) as store:
        assert store.count() == 0

    # 2 CPUs a run: only the worker node (2 CPUs) fits one, so the 4 runs go there one by one
    proc, out, db, count = _sweep(tmp_path, "a", two_nodes.address, 0.5, cpus_per_run=2)
    drivers.append(proc)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    with ResultsStore(db) as store:
        rows = store.rows()
    assert len(rows) == 4 and {r.status for r in rows} == {"ok"}
    assert {(r.key.settings_hash[:12], r.key.repetition) for r in rows} == expected
    for r in rows:  # the files are under the driver's --out, the figures those of the run
        run_dir = Path(r.out_dir or "")
        assert run_dir.is_relative_to(out) and (run_dir / "run.json").is_file()
        assert (run_dir / "stderr.log").is_file()
        assert r.attempts == 1
    execs = _executions(count)
    assert len(execs) == 4
    for _, _, _, node_dir in execs:  # ...but each run wrote into its own node's TMPDIR
        assert not node_dir.is_relative_to(out)
        assert node_dir.is_relative_to(two_nodes.head_tmp) or \
            node_dir.is_relative_to(two_nodes.worker_tmp)
        assert not node_dir.exists()  # the node-local folder is removed after the return
    assert all(e[3].is_relative_to(two_nodes.worker_tmp) for e in execs), execs
    spans = sorted((f.stat().st_mtime_ns, f.with_suffix(".end").stat().st_mtime_ns)
                   for f in count.glob("*.start"))
    assert all(a[1] <= b[0] for a, b in itertools.pairwise(spans)), spans

    # kill the worker node while its runs are in flight
    proc, out, db, count = _sweep(tmp_path, "b", two_nodes.address, 3.0)
    drivers.append(proc)
    deadline = time.time() + 60
    while time.time() < deadline:
        if any(e[3].is_relative_to(two_nodes.worker_tmp) for e in _executions(count)):
            break
        time.sleep(0.1)
    else:
        pytest.fail("no run started on the worker node within 60 s")
    time.sleep(0.5)
    _kill_node(two_nodes)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    with ResultsStore(db) as store:
        rows = store.rows()
    assert len(rows) == 4 and len({r.key for r in rows}) == 4
    assert {r.status for r in rows} == {"ok"}, [(r.status, r.error) for r in rows]
    assert {(r.key.settings_hash[:12], r.key.repetition) for r in rows} == expected
    execs = _executions(count)
    worker_node = next(e[0] for e in execs if e[3].is_relative_to(two_nodes.worker_tmp))
    for r in rows:
        mine = [e for e in execs if (e[1], e[2]) == (r.key.settings_hash[:12],
                                                     r.key.repetition)]
        assert (Path(r.out_dir or "") / "run.json").is_file()
        # an attempt is a Ray submission: one lost before its process started leaves no
        # execution, so executions <= attempts; a run executed twice was attempted twice
        assert 1 <= len(mine) <= (r.attempts or 0) <= 2, (r.key, r.attempts, mine)
        if r.attempts == 1:  # done in one go: on a node, and never on the killed one after
            assert len(mine) == 1
        else:  # retried: its delivered run was not on the killed node
            assert any(e[0] != worker_node for e in mine), mine
    assert any((r.attempts or 0) > 1 for r in rows), ("the killed node held no run", execs)

    # the driver killed mid-sweep (only the head is left): the same command resumes it
    proc, out, db, count = _sweep(tmp_path, "c", two_nodes.address, 1.0)
    drivers.append(proc)
    deadline = time.time() + 60
    done_before: set[Any] = set()
    while time.time() < deadline and not done_before:
        time.sleep(0.1)
        if db.exists():
            with ResultsStore(db) as store:
                done_before = {r.key for r in store.rows("ok")}
    proc.kill()
    proc.wait()
    with ResultsStore(db) as store:
        done_before = {r.key for r in store.rows("ok")}
    assert 1 <= len(done_before) < 4
    proc, out, db, count = _sweep(tmp_path, "c", two_nodes.address, 1.0)  # the same command
    drivers.append(proc)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert f"ran {4 - len(done_before)}, skipped {len(done_before)} finished" in err, err
    with ResultsStore(db) as store:
        rows = store.rows()
    assert len(rows) == 4 and {r.status for r in rows} == {"ok"}
    assert done_before <= {r.key for r in rows}


EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "ray-cluster-onprem.yaml"


def test_example_ray_up_yaml_is_valid_for_the_installed_ray() -> None:
    """``examples/ray-cluster-onprem.yaml`` as written, and as ``ray up`` prepares it, passes
    the installed Ray's ``autoscaler/ray-schema.json``; a misspelt field would not."""
    pytest.importorskip("ray", reason="ray is in the [cluster] extra")
    pytest.importorskip("jsonschema", reason="ray[default] brings jsonschema")
    import copy
    import json

    import jsonschema
    import ray.autoscaler
    import yaml
    from ray.autoscaler._private.util import prepare_config, validate_config

    schema = json.loads((Path(ray.autoscaler.__file__).parent / "ray-schema.json").read_text())
    config = yaml.safe_load(EXAMPLE.read_text())
    jsonschema.validate(config, schema)
    validate_config(prepare_config(copy.deepcopy(config)))
    assert config["provider"]["type"] == "local"
    assert any("vslam-workbench[cluster]" in c for c in config["setup_commands"])
    misspelt = {**config, "setup_comands": config["setup_commands"]}
    with pytest.raises(jsonschema.ValidationError, match="setup_comands"):
        jsonschema.validate(misspelt, schema)
