"""``tuning.store``, the sweep's SQLite results store, used directly (the sweep-level resume
tests are in ``test_runner.py``): what is written reads back the same (also after reopening),
which keys count as finished, claims and leases around ``mark_finished``, heartbeats and
release, the schema-3 fixture written by an earlier version opening unchanged, the schema-1
migration merging rows that now share a key, and ``pid_alive`` on live, dead and zombie
processes. Database contents are cross-checked with plain ``sqlite3`` queries."""

from __future__ import annotations

import json
import os
import socket
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from tuning.grid import settings_hash
from tuning.store import (
    LEGACY_VARIANT,
    SCHEMA_VERSION,
    ClaimResult,
    Owner,
    ResultsStore,
    RunKey,
    pid_alive,
)
from vslam.errors import SweepError
from vslam.slam.settings import Settings

SCHEMA3 = Path(__file__).resolve().parents[1] / "data" / "sweep_schema3.sql"
ME = f"{socket.gethostname()}:{os.getpid()}"


def _sql(db: Path, query: str, *args: object) -> list[tuple[object, ...]]:
    """A query through a separate plain connection (not the store's)."""
    con = sqlite3.connect(db)
    try:
        return con.execute(query, args).fetchall()
    finally:
        con.close()


def test_rows_read_back_what_was_written_and_survive_reopening(tmp_path: Path) -> None:
    """A finished ok row keeps its settings, seed, figures (nested, None, floats), wall time,
    out dir, owner and attempts; a failed row its error and no figures; rows come back in
    key order (RunKey's own ordering), filtered by status, and the same after reopening."""
    db = tmp_path / "sub" / "r.sqlite"  # the folder is created
    metrics = {"ape_kf_rmse": 0.0123456789012345, "frames": 30, "note": None,
               "per_map": {"0": [1.5, 2.5]}}
    keys = [RunKey("b", "synthetic:a", 1, "v"), RunKey("a", "synthetic:b", 0, "v"),
            RunKey("a", "synthetic:a", 2, "w")]
    with ResultsStore(db) as store:
        assert store.count() == 0 and store.rows() == []
        for i, k in enumerate(keys):
            store.mark_running(k, {"ORBextractor.nFeatures": 1000 + i}, 10 + i, f"/o/{i}")
        assert [r.status for r in store.rows()] == ["running"] * 3
        assert store.mark_finished(keys[0], ok=True, metrics=metrics, error=None, wall_s=1.25,
                                   attempts=2)
        assert store.mark_finished(keys[1], ok=False, metrics=None, error="exit 2: boom",
                                   wall_s=0.5)
    with ResultsStore(db) as store:
        rows = store.rows()
        assert [r.key for r in rows] == sorted(keys)
        by_key = {r.key: r for r in rows}
        ok = by_key[keys[0]]
        assert (ok.status, ok.metrics, ok.seed, ok.wall_s, ok.out_dir, ok.attempts) == (
            "ok", metrics, 10, 1.25, "/o/0", 2)
        assert ok.settings == {"ORBextractor.nFeatures": 1000} and ok.owner == ME
        bad = by_key[keys[1]]
        assert (bad.status, bad.error, bad.metrics, bad.attempts) == (
            "failed", "exit 2: boom", {}, 1)
        assert [r.key for r in store.rows("ok")] == [keys[0]]
        assert [r.key for r in store.rows("running")] == [keys[2]]
        assert store.count() == 3
    assert _sql(db, "PRAGMA user_version") == [(SCHEMA_VERSION,)]
    assert _sql(db, "SELECT owner_token FROM runs WHERE status != 'running'") == [(None,)] * 2


def test_finishing_a_run_never_started_is_an_error(tmp_path: Path) -> None:
    """Without an owner, ``mark_finished`` of a key with no row raises SweepError."""
    with ResultsStore(tmp_path / "r.sqlite") as store, \
            pytest.raises(SweepError, match="was never marked as started"):
        store.mark_finished(RunKey("h", "s", 0, "v"), ok=True, metrics={}, error=None,
                            wall_s=1.0)


def test_finished_and_pending_keys(tmp_path: Path) -> None:
    """ok and failed rows are finished (failed only unless retrying); running and
    interrupted ones are pending, as are keys with no row."""
    k = {s: RunKey(s, "seq", 0, "v") for s in ("ok", "failed", "running", "interrupted")}
    absent = RunKey("absent", "seq", 0, "v")
    with ResultsStore(tmp_path / "r.sqlite") as store:
        me = Owner.here()
        for key in (k["ok"], k["failed"], k["running"]):
            store.mark_running(key, {}, 1, "o")
        store.mark_finished(k["ok"], ok=True, metrics={}, error=None, wall_s=1.0)
        store.mark_finished(k["failed"], ok=False, metrics=None, error="e", wall_s=1.0)
        assert store.claim(k["interrupted"], settings={}, seed=1, out_dir="o",
                           owner=me) == ClaimResult.CLAIMED
        assert store.release(me) == 1
        assert store.finished_keys() == {k["ok"], k["failed"]}
        assert store.finished_keys(include_failed=False) == {k["ok"]}
        every = [*k.values(), absent]
        assert store.pending(every) == [k["running"], k["interrupted"], absent]
        assert store.pending(every, retry_failed=True) == [k["failed"], k["running"],
                                                           k["interrupted"], absent]


def test_claims_of_finished_runs_and_a_lost_lease(tmp_path: Path) -> None:
    """ok is done; failed is done unless retrying, then claimed anew; a sweep whose lease
    expired and was taken over cannot store its result (False), the new holder can, and the
    row then shows the new holder's figures."""
    db = tmp_path / "r.sqlite"
    ok, failed, contested = (RunKey(h, "s", 0, "v") for h in ("ok", "failed", "contested"))
    with ResultsStore(db, lease_timeout_s=30.0) as store:
        a, b = Owner.here(), Owner.here()
        assert a.token != b.token  # one token per sweep call, same host and pid
        for key in (ok, failed):
            assert store.claim(key, settings={}, seed=1, out_dir="o", owner=a) == "claimed"
        assert store.mark_finished(ok, ok=True, metrics={"x": 1}, error=None, wall_s=1.0,
                                   owner=a)
        assert store.mark_finished(failed, ok=False, metrics=None, error="e", wall_s=1.0,
                                   owner=a)
        assert store.claim(ok, settings={}, seed=1, out_dir="o", owner=b) == ClaimResult.DONE
        assert store.claim(ok, settings={}, seed=1, out_dir="o", owner=b,
                           retry_failed=True) == ClaimResult.DONE
        assert store.claim(failed, settings={}, seed=1, out_dir="o", owner=b) == "done"
        assert store.claim(failed, settings={"k": 2}, seed=5, out_dir="o2", owner=b,
                           retry_failed=True) == ClaimResult.CLAIMED
        row = {r.key: r for r in store.rows()}[failed]
        assert (row.status, row.seed, row.settings, row.out_dir) == ("running", 5, {"k": 2},
                                                                     "o2")

        assert store.claim(contested, settings={}, seed=1, out_dir="o", owner=a) == "claimed"
        assert store.claim(contested, settings={}, seed=1, out_dir="o", owner=b) == "busy"
        con = sqlite3.connect(db)
        con.execute("UPDATE runs SET heartbeat_at = heartbeat_at - 60 WHERE settings_hash = ?",
                    ("contested",))
        con.commit()
        con.close()
        assert store.claim(contested, settings={}, seed=1, out_dir="o", owner=b) == "claimed"
        assert not store.mark_finished(contested, ok=True, metrics={"by": "a"}, error=None,
                                       wall_s=1.0, owner=a)
        assert store.mark_finished(contested, ok=True, metrics={"by": "b"}, error=None,
                                   wall_s=1.0, owner=b)
        assert {r.key: r for r in store.rows()}[contested].metrics == {"by": "b"}
        assert not store.mark_finished(contested, ok=True, metrics={"by": "b2"}, error=None,
                                       wall_s=1.0, owner=b)  # no longer running: refused


def test_heartbeat_and_release_touch_only_the_owners_running_rows(tmp_path: Path) -> None:
    """``heartbeat`` refreshes (and counts) the running rows of one owner, not another's nor
    finished ones; ``release`` marks them interrupted and frees them."""
    db = tmp_path / "r.sqlite"
    a, b = Owner.here(), Owner.here()
    with ResultsStore(db) as store:
        for i in range(3):
            store.claim(RunKey(f"a{i}", "s", 0, "v"), settings={}, seed=1, out_dir="o", owner=a)
        store.claim(RunKey("b0", "s", 0, "v"), settings={}, seed=1, out_dir="o", owner=b)
        store.mark_finished(RunKey("a2", "s", 0, "v"), ok=True, metrics={}, error=None,
                            wall_s=1.0, owner=a)
        con = sqlite3.connect(db)
        con.execute("UPDATE runs SET heartbeat_at = 1000.0")
        con.commit()
        con.close()
        assert store.heartbeat(a) == 2
        beats = dict(_sql(db, "SELECT settings_hash, heartbeat_at FROM runs"))
        assert beats["a0"] > 1000.0 and beats["a1"] > 1000.0  # type: ignore[operator]
        assert beats["a2"] == 1000.0 and beats["b0"] == 1000.0
        assert store.release(a) == 2
        assert store.heartbeat(a) == 0 and store.release(a) == 0
        status = {r.key.settings_hash: r.status for r in store.rows()}
        assert status == {"a0": "interrupted", "a1": "interrupted", "a2": "ok",
                          "b0": "running"}


def test_a_file_that_is_not_a_database_is_refused(tmp_path: Path) -> None:
    """A text file at the database path: SweepError naming it, not a sqlite3 exception."""
    db = tmp_path / "notes.sqlite"
    db.write_text("these are my notes, not a database\n" * 100)
    with pytest.raises(SweepError, match=r"notes\.sqlite: not a usable results database"):
        ResultsStore(db)


def test_the_schema_3_fixture_opens_unchanged(tmp_path: Path) -> None:
    """The store an earlier version wrote (schema 3, the current one) is read as it is: each
    row's columns as plain sqlite3 reads them, every key finished, nothing rewritten."""
    db = tmp_path / "results.sqlite"
    con = sqlite3.connect(db)
    con.executescript(SCHEMA3.read_text())
    con.close()
    raw = _sql(db, "SELECT settings_hash, sequence, repetition, variant, settings_json, seed,"
                   " status, metrics_json, wall_s, out_dir, owner_host, owner_pid, attempts"
                   " FROM runs")
    dump_before = _sql(db, "SELECT * FROM runs ORDER BY settings_hash")
    with ResultsStore(db) as store:
        rows = {r.key: r for r in store.rows()}
        assert store.count() == len(raw) == 4
        assert store.finished_keys() == set(rows)
    for h, seq, rep, var, sj, seed, st, mj, wall, od, host, pid, att in raw:
        r = rows[RunKey(str(h), str(seq), int(rep), str(var))]  # type: ignore[call-overload]
        assert r.settings == json.loads(str(sj)) and r.metrics == json.loads(str(mj))
        assert (r.seed, r.status, r.wall_s, r.out_dir, r.owner, r.attempts) == (
            seed, st, wall, od, f"{host}:{pid}", att)
        assert r.key.settings_hash == settings_hash(r.settings)  # today's hash of its cell
    assert _sql(db, "SELECT * FROM runs ORDER BY settings_hash") == dump_before


_V1 = """
CREATE TABLE runs (
    settings_hash TEXT NOT NULL, sequence TEXT NOT NULL, repetition INTEGER NOT NULL,
    settings_json TEXT NOT NULL, seed INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('running', 'ok', 'failed')),
    error TEXT, metrics_json TEXT, started_at REAL, finished_at REAL, wall_s REAL,
    out_dir TEXT, PRIMARY KEY (settings_hash, sequence, repetition));
"""


def test_schema_1_rows_that_now_share_a_key_keep_the_better_one(tmp_path: Path) -> None:
    """Schema 1 hashed the cell as written, so ``{}`` and ``{nFeatures: 1000}`` (the
    default) were two rows; now they hash alike. Migration keeps one: ok over failed. Two ok
    rows keep the later finished. A stale 'running' row becomes 'interrupted', a cell the
    SLAM refuses keeps its old hash, and every row gets the legacy variant."""
    assert Settings().n_features == 1000  # why the two cells are the same run
    db = tmp_path / "v1.sqlite"
    con = sqlite3.connect(db)
    con.executescript(_V1)
    rows = [  # old hash, settings, status, metrics, finished_at
        ("old-empty", {}, "failed", None, 50.0),
        ("old-1000", {"ORBextractor.nFeatures": 1000}, "ok", {"frames": 30, "v": 1}, 10.0),
        ("old-2000a", {"ORBextractor.nFeatures": 2000.0}, "ok", {"frames": 30, "v": 2}, 10.0),
        ("old-2000b", {"ORBextractor.nFeatures": 2000}, "ok", {"frames": 30, "v": 3}, 20.0),
        ("old-fast", {"ORBextractor.iniThFAST": 15}, "running", None, None),
        ("old-bogus", {"Bogus.key": 1}, "ok", {"frames": 30, "v": 4}, 10.0),
    ]
    for h, s, st, m, t1 in rows:
        con.execute("INSERT INTO runs VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                    (h, "seq", 0, json.dumps(s), 7, st, "e" if st == "failed" else None,
                     json.dumps(m) if m else None, 1.0, t1, 1.0, "/old"))
    con.commit()
    con.close()
    with ResultsStore(db) as store:
        got = {r.key.settings_hash: r for r in store.rows()}
    h1000 = settings_hash({"ORBextractor.nFeatures": 1000})
    h2000 = settings_hash({"ORBextractor.nFeatures": 2000})
    assert settings_hash({}) == h1000
    assert set(got) == {h1000, h2000, settings_hash({"ORBextractor.iniThFAST": 15}),
                        "old-bogus"}
    assert (got[h1000].status, got[h1000].metrics["v"]) == ("ok", 1)  # ok beat failed
    assert got[h2000].metrics["v"] == 3  # the later of two ok rows
    assert got[settings_hash({"ORBextractor.iniThFAST": 15})].status == "interrupted"
    assert got["old-bogus"].metrics["v"] == 4
    assert {r.key.variant for r in got.values()} == {LEGACY_VARIANT}
    assert {r.attempts for r in got.values()} == {None}
    assert _sql(db, "SELECT DISTINCT variant_json FROM runs") == [('{"legacy": true}',)]
    assert _sql(db, "PRAGMA user_version") == [(SCHEMA_VERSION,)]


def test_a_legacy_row_is_adopted_only_when_its_frame_count_proves_it(tmp_path: Path) -> None:
    """A migrated ok row of 30 frames: a claim expecting 25 frames runs anew (the legacy
    row stays); one expecting 30 is done, and the legacy row is re-keyed to the new variant
    with its figures."""
    db = tmp_path / "v1.sqlite"
    con = sqlite3.connect(db)
    con.executescript(_V1)
    con.execute("INSERT INTO runs VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                ("old", "seq", 0, "{}", 7, "ok", None, json.dumps({"frames": 30}), 1.0, 2.0,
                 1.0, "/old"))
    con.commit()
    con.close()
    h = settings_hash({})
    me = Owner.here()
    with ResultsStore(db) as store:
        k25, k30 = RunKey(h, "seq", 0, "var25"), RunKey(h, "seq", 0, "var30")
        assert store.claim(k25, settings={}, seed=1, out_dir="o", owner=me,
                           expected_frames=25) == ClaimResult.CLAIMED
        assert store.claim(k30, settings={}, seed=1, out_dir="o", owner=me,
                           variant_json={"max_frames": None},
                           expected_frames=30) == ClaimResult.DONE
        rows = {r.key: r for r in store.rows()}
    assert set(rows) == {k25, k30}
    assert rows[k30].status == "ok" and rows[k30].metrics == {"frames": 30}
    assert rows[k25].status == "running"
    assert _sql(db, "SELECT variant_json FROM runs WHERE variant='var30'") == [
        ('{"max_frames": null}',)]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc (Linux)")
def test_pid_alive_on_live_dead_and_zombie_processes() -> None:
    """This process is alive; pid 0 and negative pids are not; an exited child not yet
    reaped (a zombie) is not; nor is it once reaped."""
    assert pid_alive(os.getpid())
    assert not pid_alive(0) and not pid_alive(-1)
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    os.waitid(os.P_PID, child.pid, os.WEXITED | os.WNOWAIT)  # exited, left as a zombie
    with open(f"/proc/{child.pid}/stat") as fh:
        assert fh.read().rpartition(")")[2].split()[0] == "Z"
    assert not pid_alive(child.pid)
    child.wait()
    assert not pid_alive(child.pid)
