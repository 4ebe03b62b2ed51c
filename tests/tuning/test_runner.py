"""Runner and store: rows land once, failures are recorded, a killed sweep resumes losslessly.

These use ``tests/support/tuning_fake_run.py`` in place of ``vslam run`` so the plumbing is tested
in seconds; the real SLAM sweep is exercised end to end in ``tests/cli/test_sweep.py``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pickle
import re
import signal
import socket
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.support.bad_input import interruptible
from tests.support.tuning_fake_run import figures
from tuning.grid import Grid, settings_hash
from tuning.runner import (
    LocalExecutor,
    RayExecutor,
    RunCommand,
    make_jobs,
    run_jobs,
    variant_of,
)
from tuning.store import SCHEMA_VERSION, ClaimResult, Owner, ResultsStore, RunKey
from tuning.sweep import SweepConfig, run_sweep

FAKE = str(Path(__file__).resolve().parents[1] / "support" / "tuning_fake_run.py")

GRID = Grid((("ORBextractor.nFeatures", (1000, 2000)), ("ORBextractor.iniThFAST", (12, 20))))
FAKE_CMD = RunCommand((sys.executable, FAKE))


def _check_rows(db: Path, sequences: list[str], repeat: int,
                extra_args: tuple[str, ...] = ()) -> None:
    variant = variant_of(None, extra_args)[0]
    with ResultsStore(db) as store:
        rows = [r for r in store.rows() if r.key.variant == variant]
    expected = {RunKey(settings_hash(c), s, r, variant) for c in GRID.cells()
                for s in sequences for r in range(repeat)}
    assert {r.key for r in rows} == expected
    assert len(rows) == len(expected)  # primary key: never duplicated
    for r in rows:
        assert r.status == "ok"
        want = figures({k: str(v) for k, v in r.settings.items()}, r.seed)
        assert r.metrics["ape_kf_rmse"] == pytest.approx(want["ape_kf_rmse"])
        assert r.metrics["seed"] == r.seed


def test_rows_once_and_failures_recorded(tmp_path: Path) -> None:
    seqs = ["synthetic:a", "broken:seq"]
    jobs = make_jobs(seqs, GRID.cells(), 2, tmp_path / "runs")
    assert len(jobs) == 16 and len({j.seed for j in jobs}) == 16
    with ResultsStore(tmp_path / "r.sqlite") as store:
        ran, skipped = run_jobs(jobs, store, LocalExecutor(2, FAKE_CMD))
        assert (ran, skipped) == (16, 0)
        failed = store.rows("failed")
        assert len(failed) == 8 and all("sequence not found" in (r.error or "") for r in failed)
        assert len(store.rows("ok")) == 8
        ran, skipped = run_jobs(jobs, store, LocalExecutor(2, FAKE_CMD))
        assert (ran, skipped) == (0, 16)
        ran, _ = run_jobs(jobs, store, LocalExecutor(2, FAKE_CMD), retry_failed=True)
        assert ran == 8 and store.count() == 16


def test_timeout_is_a_failed_run_not_a_stopped_sweep(tmp_path: Path) -> None:
    jobs = make_jobs(["synthetic:a"], GRID.cells()[:2], 1, tmp_path / "runs", timeout_s=0.5,
                     extra_args=("--sleep", "3"))
    with ResultsStore(tmp_path / "r.sqlite") as store:
        run_jobs(jobs, store, LocalExecutor(2, FAKE_CMD))
        rows = store.rows()
    assert [r.status for r in rows] == ["failed", "failed"]
    assert all("timed out" in (r.error or "") for r in rows)


def _wait_ok_rows(db: Path, n: int, deadline: float, poll_s: float) -> None:
    """Poll the store until it holds ``n`` 'ok' rows or the deadline passes (the callers then
    check what they got)."""
    done = 0
    while time.time() < deadline and done < n:
        time.sleep(poll_s)
        if db.exists():
            with ResultsStore(db) as s:
                done = len(s.rows("ok"))


def test_resume_after_kill_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    db, out = tmp_path / "r.sqlite", tmp_path / "out"
    script = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from tuning.grid import Grid
        from tuning.runner import LocalExecutor, RunCommand
        from tuning.sweep import SweepConfig, run_sweep
        grid = Grid({GRID.axes!r})
        cfg = SweepConfig(("synthetic:a", "synthetic:b"), grid, repeat=2, db=Path({str(db)!r}),
                          out=Path({str(out)!r}), extra_args=("--sleep", "0.4"))
        run_sweep(cfg, LocalExecutor(1, RunCommand((sys.executable, {FAKE!r}))), validate=None,
                  check_sequence=None)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script])
    _wait_ok_rows(db, 4, time.time() + 60, 0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with ResultsStore(db) as s:
        ok_before = {r.key for r in s.rows("ok")}
        assert 4 <= len(ok_before) < 16, "the kill should land mid-sweep"
    cfg = SweepConfig(("synthetic:a", "synthetic:b"), GRID, repeat=2, db=db, out=out,
                      extra_args=("--sleep", "0.01"))
    result = run_sweep(cfg, LocalExecutor(2, FAKE_CMD), validate=None, check_sequence=None)
    assert result.skipped == 0 and result.ran == 16  # --sleep is another run argument
    _check_rows(db, ["synthetic:a", "synthetic:b"], 2, ("--sleep", "0.01"))
    cfg = SweepConfig(("synthetic:a", "synthetic:b"), GRID, repeat=2, db=db, out=out,
                      extra_args=("--sleep", "0.4"))
    result = run_sweep(cfg, LocalExecutor(2, FAKE_CMD), validate=None, check_sequence=None)
    assert result.skipped == len(ok_before) and result.ran == 16 - len(ok_before)
    _check_rows(db, ["synthetic:a", "synthetic:b"], 2, ("--sleep", "0.4"))
    assert (out / "summary.json").exists()


@pytest.mark.slow
@pytest.mark.xdist_group("ray")
def test_ray_executor_gives_the_same_rows_as_local(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="ray is in the [cluster] extra")
    seqs = ["synthetic:a"]
    jobs = make_jobs(seqs, GRID.cells(), 1, tmp_path / "runs")
    with ResultsStore(tmp_path / "local.sqlite") as store:
        run_jobs(jobs, store, LocalExecutor(2, FAKE_CMD))
        local = {(r.key, r.status, r.seed, r.metrics["ape_kf_rmse"]) for r in store.rows()}
    jobs = make_jobs(seqs, GRID.cells(), 1, tmp_path / "runs_ray")
    with ResultsStore(tmp_path / "ray.sqlite") as store:
        run_jobs(jobs, store, RayExecutor(num_cpus=2, argv_builder=FAKE_CMD))
        remote = {(r.key, r.status, r.seed, r.metrics["ape_kf_rmse"]) for r in store.rows()}
    assert remote == local and len(local) == 4


def test_ray_missing_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from vslam.errors import SweepError

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    jobs = make_jobs(["synthetic:a"], GRID.cells()[:1], 1, tmp_path / "runs")
    with pytest.raises(SweepError, match=r"needs Ray: pip install"):
        list(RayExecutor(argv_builder=FAKE_CMD).run(jobs))


def test_every_result_changing_argument_is_in_the_key(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 13: another --max-frames (or extra args, or package version) must run anew and
    store its own rows, never report the old results as 'skipped'."""
    import vslam

    db, out = tmp_path / "r.sqlite", tmp_path / "out"

    def sweep(max_frames: int | None, extra: tuple[str, ...] = ()) -> tuple[int, int]:
        cfg = SweepConfig(("synthetic:a",), GRID, db=db, out=out, max_frames=max_frames,
                          extra_args=extra)
        res = run_sweep(cfg, LocalExecutor(2, FAKE_CMD), validate=None, check_sequence=None)
        return res.ran, res.skipped

    assert sweep(None) == (4, 0)
    assert sweep(None) == (0, 4)
    assert sweep(12) == (4, 0)
    assert sweep(12) == (0, 4)
    assert sweep(12, ("--sleep", "0")) == (4, 0)
    monkeypatch.setattr(vslam, "__version__", "999.0")
    assert sweep(12) == (4, 0)
    with ResultsStore(db) as store:
        rows = store.rows()
    assert len(rows) == 16 and len({r.key for r in rows}) == 16
    assert len({r.out_dir for r in rows}) == 16  # no two keys share an output folder
    by_frames = {r.metrics["max_frames"] for r in rows}
    assert by_frames == {None, 12}
    # the summary of the max-frames-12 sweep holds only rows run with --max-frames 12
    summary = json.loads((out / "summary.json").read_text())
    for cell in summary["cells"]:
        for run_dir in cell["run_dirs"]:
            assert json.loads((Path(run_dir) / "run.json").read_text())["max_frames"] == 12


def _old_settings_hash(settings: dict[str, object]) -> str:
    """The schema-1 key function (sha1 of the canonical cell), reproduced as the truth."""
    canon = {k: (float(v) if isinstance(v, int) and not isinstance(v, bool) else v)
             for k, v in sorted(settings.items())}
    blob = json.dumps(canon, sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(blob.encode()).hexdigest()[:12]


_OLD_SCHEMA = """
CREATE TABLE runs (
    settings_hash TEXT NOT NULL, sequence TEXT NOT NULL, repetition INTEGER NOT NULL,
    settings_json TEXT NOT NULL, seed INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('running', 'ok', 'failed')),
    error TEXT, metrics_json TEXT, started_at REAL, finished_at REAL, wall_s REAL,
    out_dir TEXT, PRIMARY KEY (settings_hash, sequence, repetition));
"""


def test_database_of_the_old_schema_still_resumes(tmp_path: Path) -> None:
    """A schema-1 database (old sha1 keys, no variant) is migrated: its finished rows whose
    frame count proves the configuration are reused, the rest (unprovable frame count, stale
    'running') are run again; the tables hold the old figures for the reused rows."""
    db, out = tmp_path / "old.sqlite", tmp_path / "out"
    cells = GRID.cells()
    con = sqlite3.connect(db)
    con.executescript(_OLD_SCHEMA)
    legacy_ape = {}
    for i, cell in enumerate(cells):
        status = "running" if i == 3 else "ok"
        frames = 25 if i == 2 else 30  # cell 2 was run with --max-frames 25
        ape = 0.5 + i  # far from the fake run's figures: reuse is visible
        legacy_ape[i] = ape
        con.execute("INSERT INTO runs VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                    (_old_settings_hash(cell), "synthetic:a", 0, json.dumps(cell), 7, status,
                     None, json.dumps({"frames": frames, "ape_kf_rmse": ape})
                     if status == "ok" else None, 1.0, 2.0, 1.0, str(tmp_path / f"old{i}")))
    con.commit()
    con.close()
    assert _old_settings_hash(cells[0]) != settings_hash(cells[0])  # the key really changed

    cfg = SweepConfig(("synthetic:a",), GRID, db=db, out=out)
    res = run_sweep(cfg, LocalExecutor(2, FAKE_CMD), validate=None,
                    check_sequence=lambda uri: 30)
    assert (res.ran, res.skipped) == (2, 2)  # cells 0, 1 reused; 2 (25 frames), 3 (running)
    with ResultsStore(db) as store:
        rows = store.rows()
        assert int(store._conn.execute("PRAGMA user_version").fetchone()[0]) == SCHEMA_VERSION == 3
    variant = variant_of(None, ())[0]
    current = {r.key.settings_hash: r for r in rows if r.key.variant == variant}
    assert set(current) == {settings_hash(c) for c in cells}
    for i, cell in enumerate(cells):
        row = current[settings_hash(cell)]
        assert row.status == "ok"
        if i < 2:
            assert row.metrics["ape_kf_rmse"] == legacy_ape[i] and row.seed == 7
        else:
            assert row.metrics["ape_kf_rmse"] == pytest.approx(
                figures({k: str(v) for k, v in cell.items()}, row.seed)["ape_kf_rmse"])
    # the 25-frame legacy row is kept (unproven, not deleted) and proves itself for 25 frames
    legacy = [r for r in rows if r.key.variant == "legacy"]
    assert {(r.status, r.metrics.get("frames")) for r in legacy} == {("ok", 25),
                                                                     ("interrupted", None)}
    cfg25 = SweepConfig(("synthetic:a",), GRID, db=db, out=out, max_frames=25)
    res = run_sweep(cfg25, LocalExecutor(2, FAKE_CMD), validate=None,
                    check_sequence=lambda uri: 30)
    assert (res.ran, res.skipped) == (3, 1)


#: A store as the sweep code at commit 7c4da78 (one settings hash, schema 3) wrote it; made
#: there by ``.venv/bin/python tests/data/make_sweep_schema3.py`` (2 x 2 grid, fake runs).
SCHEMA3_FIXTURE = Path(__file__).resolve().parents[1] / "data" / "sweep_schema3.sql"


def test_database_of_todays_keys_resumes_without_rerunning(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same sweep on a store written before issue 18 runs nothing: every run key the
    current code computes (settings hash, variant) is one the store already holds, and the
    tables hold the stored figures."""
    import vslam

    db = tmp_path / "results.sqlite"
    con = sqlite3.connect(db)
    con.executescript(SCHEMA3_FIXTURE.read_text())
    stored = {r[0]: (json.loads(r[1]), json.loads(r[2])) for r in con.execute(
        "SELECT settings_hash, settings_json, metrics_json FROM runs")}
    (version,) = {json.loads(r[0])["version"] for r in con.execute(
        "SELECT variant_json FROM runs")}
    con.close()
    assert len(stored) == len(GRID) == 4
    monkeypatch.setattr(vslam, "__version__", version)  # the version is part of the key
    cfg = SweepConfig(("synthetic:a",), GRID, db=db, out=tmp_path / "out")
    res = run_sweep(cfg, LocalExecutor(2, FAKE_CMD), validate=None,
                    check_sequence=lambda uri: 30)
    assert (res.ran, res.skipped) == (0, 4)
    assert {settings_hash(c) for c in GRID.cells()} == set(stored)
    with ResultsStore(db) as store:
        assert store.count() == 4
    for cell in res.cells:
        settings, metrics = stored[settings_hash(cell.settings)]
        assert cell.settings == settings
        assert cell.get("ape_kf_mm") == pytest.approx(metrics["ape_kf_rmse"] * 1000)


def test_database_of_a_newer_schema_is_refused(tmp_path: Path) -> None:
    from vslam.errors import SweepError

    db = tmp_path / "new.sqlite"
    con = sqlite3.connect(db)
    con.execute("PRAGMA user_version=9")
    con.close()
    with pytest.raises(SweepError, match=r"new\.sqlite: results schema 9 is newer"):
        ResultsStore(db)


def test_claims_respect_live_leases_and_take_over_dead_ones(tmp_path: Path) -> None:
    """A run leased by a live process is busy; by a dead pid on this host, or with a heartbeat
    older than the lease timeout, it is taken over."""
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    try:
        with ResultsStore(tmp_path / "r.sqlite", lease_timeout_s=30.0) as store:
            host = socket.gethostname()
            keys = [RunKey(f"h{i}", "s", 0, "v") for i in range(3)]
            for key, pid in zip(keys, (live.pid, dead.pid, live.pid), strict=True):
                other = Owner(host, pid)
                got = store.claim(key, settings={}, seed=1, out_dir="o", owner=other)
                assert got == ClaimResult.CLAIMED
            store._conn.execute("UPDATE runs SET heartbeat_at=heartbeat_at-60 WHERE "
                                "settings_hash='h2'")
            me = Owner.here()
            got = [store.claim(k, settings={}, seed=1, out_dir="o", owner=me) for k in keys]
            assert got == [ClaimResult.BUSY, ClaimResult.CLAIMED, ClaimResult.CLAIMED]
            owners = {r.key.settings_hash: r.owner for r in store.rows()}
            assert owners == {"h0": f"{host}:{live.pid}", "h1": f"{host}:{os.getpid()}",
                              "h2": f"{host}:{os.getpid()}"}
            assert store.release(me) == 2
            assert [r.status for r in store.rows()] == ["running", "interrupted",
                                                        "interrupted"]
            assert store.claim(keys[1], settings={}, seed=1, out_dir="o",
                               owner=me) == ClaimResult.CLAIMED
    finally:
        live.kill()
        live.wait()


def _cli_sweep(tmp_path: Path, db: Path, out: Path, count: Path, sleep: float,
               workers: int = 2) -> subprocess.Popen[str]:
    grid = tmp_path / "g.yaml"
    grid.write_text("ORBextractor.nFeatures: [1000, 2000]\nORBextractor.iniThFAST: [12, 20]\n")
    launcher = f"{sys.executable} {FAKE} --count-dir {count}"
    return subprocess.Popen(
        [sys.executable, "-m", "vslam.cli", "sweep", CLI_SEQ, "--grid", str(grid),
         "--repeat", "3", "--workers", str(workers), "--db", str(db), "--out", str(out),
         "--launcher", launcher, "--no-plot"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "TUNING_FAKE_SLEEP": str(sleep)},
        preexec_fn=interruptible)


CLI_SEQ = "synthetic:lemniscate?laps=0.05&speed=1&rate=10&width=480&height=320"


def _wait_in_flight(count: Path, deadline: float, total: int = 12, unstarted: int = 2) -> None:
    """Block until some fake run has written its start file and not its end file while at
    least ``unstarted`` of the ``total`` runs have not started: a signal sent then cannot
    arrive after the sweep's last run (on a loaded machine the last run could be the one seen
    in flight, and the sweep end before the signal is handled)."""
    while time.time() < deadline:
        starts = {f.stem for f in count.glob("*.start")}
        if len(starts) > total - unstarted:
            pytest.fail(f"the sweep ran ahead of the test: {len(starts)} of {total} started")
        if starts - {f.stem for f in count.glob("*.end")}:
            return
        time.sleep(0.05)
    pytest.fail("no run was in flight before the deadline")


def _counts(stderr: str) -> tuple[int, int, int]:
    m = re.search(r"ran (\d+), skipped (\d+) finished, (\d+) running elsewhere", stderr)
    assert m, stderr
    return int(m[1]), int(m[2]), int(m[3])


def test_two_sweeps_on_one_db_execute_every_run_exactly_once(tmp_path: Path) -> None:
    db, count = tmp_path / "r.sqlite", tmp_path / "count"
    count.mkdir()
    procs = [_cli_sweep(tmp_path, db, tmp_path / "out", count, 0.3) for _ in range(2)]
    results = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], results
    starts = [f.read_text() for f in count.glob("*.start")]
    assert len(starts) == 12 and len(set(starts)) == 12  # 4 cells x 3 reps, each once
    ran = [_counts(err)[0] for _, err in results]
    assert sum(ran) == 12
    with ResultsStore(db) as store:
        rows = store.rows()
    assert len(rows) == 12 and len({r.key for r in rows}) == 12
    assert {r.status for r in rows} == {"ok"}
    assert {r.out_dir for r in rows} == set(starts)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupted_sweep_leaves_nothing_running_and_rerun_completes(
    tmp_path: Path, signum: int
) -> None:
    """Ctrl-C or SIGTERM mid-sweep: finished rows stay, in-flight runs are stopped and stored
    'interrupted' (never 'running'), and a rerun does exactly the rest."""
    db, out, count = tmp_path / "r.sqlite", tmp_path / "out", tmp_path / "count"
    count.mkdir()
    proc = _cli_sweep(tmp_path, db, out, count, 1.5)
    deadline = time.time() + 60
    _wait_ok_rows(db, 2, deadline, 0.1)
    _wait_in_flight(count, deadline)  # (a fixed sleep is not enough on a loaded machine)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "Traceback" not in err, err
    with ResultsStore(db) as s:
        status = [r.status for r in s.rows()]
        done_before = {r.key for r in s.rows("ok")}
    assert "running" not in status and status.count("interrupted") >= 1, status
    assert 2 <= len(done_before) < 12
    ends_at_stop = {f.stem for f in count.glob("*.end")}
    time.sleep(2.0)  # an orphaned run would finish within its 1.5 s sleep
    starts = {f.stem for f in count.glob("*.start")}
    ends = {f.stem for f in count.glob("*.end")}
    assert ends == ends_at_stop, "a run went on after the sweep stopped"
    # Each run cut mid-way is stored 'interrupted' (so is one launched but not yet started).
    assert 1 <= len(starts - ends) <= status.count("interrupted")
    rerun = _cli_sweep(tmp_path, db, out, count, 0.0)
    _, err = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, err
    ran, skipped, elsewhere = _counts(err)
    assert (ran, skipped, elsewhere) == (12 - len(done_before), len(done_before), 0)
    with ResultsStore(db) as s:
        rows = s.rows()
    assert len(rows) == 12 and {r.status for r in rows} == {"ok"}
    assert done_before <= {r.key for r in rows}


def test_a_running_sweep_keeps_its_leases_fresh(tmp_path: Path) -> None:
    """While a run is in flight its heartbeat advances, so a long run is never taken over."""
    from collections.abc import Iterable, Iterator

    from tuning.runner import JobOutcome, RunJob, run_jobs_counted

    db = tmp_path / "r.sqlite"
    beats: list[float] = []

    def heartbeat() -> float:
        con = sqlite3.connect(db)
        try:
            return float(con.execute("SELECT heartbeat_at FROM runs").fetchone()[0])
        finally:
            con.close()

    class SlowExecutor:
        def run(self, jobs: Iterable[RunJob]) -> Iterator[JobOutcome]:
            for job in jobs:
                beats.append(heartbeat())
                time.sleep(0.8)
                beats.append(heartbeat())
                yield JobOutcome(job, True, {"ape_kf_rmse": 0.1}, None, 0.8)

    jobs = make_jobs(["synthetic:a"], GRID.cells()[:1], 1, tmp_path / "runs")
    with ResultsStore(db) as store:
        counts = run_jobs_counted(jobs, store, SlowExecutor(), heartbeat_s=0.1)
        assert [r.status for r in store.rows()] == ["ok"]
    assert (counts.ran, counts.skipped, counts.elsewhere) == (1, 0, 0)
    assert beats[1] - beats[0] > 0.4


_V2_SCHEMA = """
CREATE TABLE runs (
    settings_hash TEXT NOT NULL, sequence TEXT NOT NULL, repetition INTEGER NOT NULL,
    variant TEXT NOT NULL, variant_json TEXT NOT NULL, settings_json TEXT NOT NULL,
    seed INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('running', 'ok', 'failed', 'interrupted')),
    error TEXT, metrics_json TEXT, started_at REAL, finished_at REAL, wall_s REAL,
    out_dir TEXT, owner_host TEXT, owner_pid INTEGER, owner_token TEXT, heartbeat_at REAL,
    PRIMARY KEY (settings_hash, sequence, repetition, variant));
"""


def test_database_of_schema_2_gains_attempts_and_resumes(tmp_path: Path) -> None:
    """Schema 2 → 3: the rows stay (attempts NULL: not recorded), finished ones are not run
    again, the rest run and store attempts = 1."""
    db, out = tmp_path / "v2.sqlite", tmp_path / "out"
    cells = GRID.cells()
    variant, spec = variant_of(None, ())
    con = sqlite3.connect(db)
    con.executescript(_V2_SCHEMA)
    con.execute("PRAGMA user_version=2")
    for i, cell in enumerate(cells[:2]):
        con.execute("INSERT INTO runs (settings_hash, sequence, repetition, variant,"
                    " variant_json, settings_json, seed, status, metrics_json, wall_s, out_dir)"
                    " VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                    (settings_hash(cell), "synthetic:a", 0, variant, json.dumps(spec),
                     json.dumps(cell), 7, "ok", json.dumps({"ape_kf_rmse": 0.5 + i}), 1.0,
                     str(tmp_path / f"old{i}")))
    con.commit()
    con.close()
    cfg = SweepConfig(("synthetic:a",), GRID, db=db, out=out)
    res = run_sweep(cfg, LocalExecutor(2, FAKE_CMD), validate=None, check_sequence=None)
    assert (res.ran, res.skipped) == (2, 2)
    with ResultsStore(db) as store:
        assert int(store._conn.execute("PRAGMA user_version").fetchone()[0]) == 3
        rows = {r.key.settings_hash: r for r in store.rows()}
    assert len(rows) == 4
    for i, cell in enumerate(cells):
        row = rows[settings_hash(cell)]
        assert row.status == "ok"
        if i < 2:
            assert row.attempts is None and row.metrics["ape_kf_rmse"] == 0.5 + i
        else:
            assert row.attempts == 1


def test_default_launcher_is_the_interpreter_where_the_command_is_built(
    monkeypatch: pytest.MonkeyPatch
) -> None:
    """A Ray node builds the command with its own ``sys.executable`` (not the driver's path,
    which a pickled default would carry); an explicit launcher is kept as given."""
    job = make_jobs(["synthetic:a"], GRID.cells()[:1], 1, Path("/x"))[0]
    cmd = pickle.loads(pickle.dumps(RunCommand()))  # what a Ray task receives
    monkeypatch.setattr(sys, "executable", "/node/venv/bin/python")
    assert cmd(job)[:4] == ["/node/venv/bin/python", "-m", "vslam.cli", "run"]
    assert RunCommand(("docker", "run", "img"))(job)[:4] == ["docker", "run", "img", "run"]


def test_local_workers_follow_cpus_per_run_unless_workers_given(
    caplog: pytest.LogCaptureFixture
) -> None:
    from tuning.runner import local_workers
    from vslam.errors import SettingsError

    assert [local_workers(2, None, n) for n in (2, 3, 8)] == [1, 1, 4]
    assert local_workers(1, None, 8) == 8 and local_workers(3, None, 8) == 2
    assert not caplog.records
    assert local_workers(2, 3, 8) == 3 and not caplog.records  # --workers wins
    assert local_workers(2, 3, 4) == 3
    assert "3 workers x 2 CPUs per run = 6 CPUs > the 4" in caplog.text
    caplog.clear()
    assert local_workers(2, None, 1) == 1  # at least one run, even oversubscribed...
    assert "1 workers x 2 CPUs per run = 2 CPUs > the 1" in caplog.text  # ...and said so
    for bad in (0, -1, 1.5, True):
        with pytest.raises(SettingsError, match="--cpus-per-run: expected an integer >= 1"):
            local_workers(bad, None, 8)  # type: ignore[arg-type]


def test_returned_files_are_capped_and_written_atomically(tmp_path: Path) -> None:
    from tuning.ray_executor import STDERR_MAX_BYTES, _collect, write_run_files

    node = tmp_path / "node"
    node.mkdir()
    (node / "run.json").write_text('{"frames": 3}')
    (node / "frames.tum").write_text("0 0 0 0 0 0 0 1\n")
    (node / "stderr.log").write_bytes(b"a" * (STDERR_MAX_BYTES + 10) + b"LAST")
    (node / "rec.rrd").write_bytes(b"r" * 100)
    (node / "scratch.bin").write_bytes(b"x" * 10)  # not a result file: stays on the node
    files, err = _collect(node, include_rerun=False, max_bytes=10 * STDERR_MAX_BYTES)
    assert err is None and set(files) == {"run.json", "frames.tum", "stderr.log"}
    log_bytes = files["stderr.log"]
    assert log_bytes.startswith(b"[first 14 bytes cut on the node]\n")
    assert log_bytes.endswith(b"LAST") and len(log_bytes.split(b"\n", 1)[1]) == STDERR_MAX_BYTES
    files, err = _collect(node, include_rerun=True, max_bytes=10 * STDERR_MAX_BYTES)
    assert err is None and files["rec.rrd"] == b"r" * 100
    files, err = _collect(node, include_rerun=False, max_bytes=100)
    assert err is not None and "over the 9.54e-05 MiB that may return" in err
    assert set(files) == {"stderr.log"}  # the reason still travels
    out = tmp_path / "driver" / "run0"
    write_run_files(out, {"run.json": b"old", "frames.tum": b"old"})
    write_run_files(out, {"run.json": b'{"frames": 3}'})
    assert sorted(p.name for p in out.iterdir()) == ["run.json"]  # replaced whole
    assert (out / "run.json").read_bytes() == b'{"frames": 3}'
    assert [p.name for p in out.parent.iterdir()] == ["run0"]  # no staging left behind


@pytest.mark.slow
@pytest.mark.xdist_group("ray")
def test_ray_ship_data_runs_on_the_node_local_copy(tmp_path: Path) -> None:
    """--ship-data: each run reads the sequence from a copy extracted on its node (the URI
    the run saw points there), identical to the driver's folder; the key keeps the driver's
    URI."""
    pytest.importorskip("ray", reason="ray is in the [cluster] extra")
    seq_dir = tmp_path / "my_seq"
    (seq_dir / "mav0").mkdir(parents=True)
    (seq_dir / "mav0" / "data.csv").write_text("1,2,3\n")
    uri = f"euroc:{seq_dir}"
    jobs = make_jobs([uri], GRID.cells()[:2], 1, tmp_path / "runs")
    seen: list[str] = []
    with ResultsStore(tmp_path / "r.sqlite") as store:
        ex = RayExecutor(num_cpus=2, argv_builder=FAKE_CMD, cpus_per_run=1, ship_data=True,
                         on_node_result=lambda res: seen.append(res.node_dir))
        run_jobs(jobs, store, ex)
        rows = store.rows()
    assert [r.status for r in rows] == ["ok", "ok"] and {r.key.sequence for r in rows} == {uri}
    assert len(seen) == 2
    for r in rows:
        ran_on = json.loads((Path(r.out_dir or "") / "run.json").read_text())["sequence"]
        assert ran_on.startswith("euroc:") and "vslam-shipped-" in ran_on
        assert Path(ran_on[len("euroc:"):]).name == "my_seq" and ran_on != uri
        assert r.attempts == 1


@pytest.mark.slow
@pytest.mark.xdist_group("ray")
def test_ray_run_lost_twice_is_stored_failed_and_the_sweep_goes_on(tmp_path: Path) -> None:
    """A run whose Ray worker dies under it (its command kills its parent, the worker
    process) is submitted again, then stored failed with the reason and 2 attempts; the other
    run of the sweep is stored ok after 1 attempt."""
    pytest.importorskip("ray", reason="ray is in the [cluster] extra")
    killer = ("sh", "-c", "kill -9 $PPID; sleep 5", "sh")
    jobs = [*make_jobs(["synthetic:a"], GRID.cells()[:1], 1, tmp_path / "runs",
                       launcher=killer),
            *make_jobs(["synthetic:a"], GRID.cells()[1:2], 1, tmp_path / "runs")]
    with ResultsStore(tmp_path / "r.sqlite") as store:
        ran, _ = run_jobs(jobs, store, RayExecutor(num_cpus=2, argv_builder=FAKE_CMD,
                                                   cpus_per_run=1))
        rows = {r.key: r for r in store.rows()}
    assert ran == 2 and len(rows) == 2
    lost, fine = rows[jobs[0].key], rows[jobs[1].key]
    assert lost.status == "failed" and lost.attempts == 2
    assert "lost with its Ray worker or node 2 times" in (lost.error or "")
    assert fine.status == "ok" and fine.attempts == 1
    assert (Path(fine.out_dir or "") / "run.json").is_file()


@pytest.mark.parametrize(("cpus", "cpus_per_run", "workers", "expected"),
                         [(4, 2, None, 2), (4, 1, None, 4), (4, 2, 1, 1)],
                         ids=["4cpu-2per", "4cpu-1per", "workers-wins"])
def test_cli_local_pool_runs_cpus_over_cpus_per_run_at_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cpus: int, cpus_per_run: int,
    workers: int | None, expected: int
) -> None:
    """``vslam sweep --cpus-per-run N`` on a machine of C CPUs keeps floor(C / N) runs in
    flight (counted from the runs' own start/end marks), ``--workers`` overriding it."""
    from vslam.cli.main import main

    monkeypatch.setattr(os, "cpu_count", lambda: cpus)
    count = tmp_path / "count"
    count.mkdir()
    grid = tmp_path / "g.yaml"
    grid.write_text("ORBextractor.nFeatures: [1000, 1500, 2000, 2500]\n")
    argv = ["sweep", CLI_SEQ, "--grid", str(grid), "--cpus-per-run", str(cpus_per_run),
            "--out", str(tmp_path / "out"), "--no-plot", "--launcher",
            f"{sys.executable} {FAKE} --count-dir {count} --sleep 1.5"]
    if workers is not None:
        argv += ["--workers", str(workers)]
    assert main(argv) == 0
    marks = sorted([(f.stat().st_mtime_ns, 1) for f in count.glob("*.start")]
                   + [(f.stat().st_mtime_ns, -1) for f in count.glob("*.end")])
    assert len(marks) == 8
    in_flight = peak = 0
    for _, step in marks:
        in_flight += step
        peak = max(peak, in_flight)
    assert peak == expected


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux")
@pytest.mark.parametrize("die_with_parent", [True, False], ids=["dies", "control-survives"])
def test_a_node_run_dies_with_the_process_that_started_it(
    tmp_path: Path, die_with_parent: bool
) -> None:
    """On a Ray node the run is started with ``die_with_parent``: SIGKILL the process that
    started it (a Ray worker, here a stand-in) and the run dies too; without it (the
    control) the run is orphaned and lives on."""
    import psutil

    count = tmp_path / "count"
    count.mkdir()
    script = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from tuning.runner import RunCommand, execute_job, make_jobs
        from tuning.grid import Grid
        cmd = RunCommand((sys.executable, {FAKE!r}, "--count-dir", {str(count)!r},
                          "--sleep", "30"))
        job = make_jobs(["synthetic:a"], Grid({GRID.axes!r}).cells()[:1], 1,
                        Path({str(tmp_path / "runs")!r}))[0]
        execute_job(job, cmd, die_with_parent={die_with_parent!r})
    """)
    parent = subprocess.Popen([sys.executable, "-c", script])
    try:
        deadline = time.time() + 30
        while time.time() < deadline and not list(count.glob("*.start")):
            time.sleep(0.05)
        (start,) = list(count.glob("*.start"))
        run = psutil.Process(int(start.stem.split("-")[0]))  # the fake's token is PID-TIME
        assert run.ppid() == parent.pid
        parent.kill()
        parent.wait()
        gone, _ = psutil.wait_procs([run], timeout=5)
        assert bool(gone) == die_with_parent
    finally:
        parent.kill()
        for leftover in list(count.glob("*.start")):
            with contextlib.suppress(psutil.NoSuchProcess, ValueError):
                psutil.Process(int(leftover.stem.split("-")[0])).kill()
