"""SQLite results store: one row per run key, safe to resume and to share between sweeps.

A run key is (settings hash, sequence, repetition, variant); the variant hashes every other
argument that changes a result (max frames, extra run arguments, package version, launcher).
Every state change is its own committed transaction (WAL journal). A sweep *claims* a run
before starting it (``BEGIN IMMEDIATE``: the row is absent, interrupted, failed and retried,
or its lease expired) and writes its owner (host, pid, token) and a heartbeat, so two sweeps
on one database never execute the same run; a sweep that stops releases its in-flight runs as
``interrupted`` and any later sweep redoes them.

Schema history (``PRAGMA user_version``): 0/1 — key (settings hash by sha1 of the cell,
sequence, repetition), no owner; 2 — variant column, owner lease, ``interrupted`` status,
settings hash of ``vslam.slam.settings``; 3 — ``attempts`` (how many times the stored result's
run was started, > 1 when a Ray node died under it; NULL for rows from before). Opening an old
database migrates it in place.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vslam.errors import SettingsError, SweepError

__all__ = [
    "LEGACY_VARIANT",
    "SCHEMA_VERSION",
    "ClaimResult",
    "Owner",
    "ResultsStore",
    "RunKey",
    "RunRow",
    "pid_alive",
]

log = logging.getLogger(__name__)

#: The schema this code writes (``PRAGMA user_version``).
SCHEMA_VERSION = 3
#: Variant given to rows migrated from schema 1, whose other arguments were never recorded.
LEGACY_VARIANT = "legacy"
#: A lease whose heartbeat is older than this is expired even if its owner looks alive.
DEFAULT_LEASE_TIMEOUT_S = 600.0

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    settings_hash TEXT NOT NULL,
    sequence      TEXT NOT NULL,
    repetition    INTEGER NOT NULL,
    variant       TEXT NOT NULL,
    variant_json  TEXT NOT NULL,
    settings_json TEXT NOT NULL,
    seed          INTEGER NOT NULL,
    status        TEXT NOT NULL
                  CHECK (status IN ('running', 'ok', 'failed', 'interrupted')),
    error         TEXT,
    metrics_json  TEXT,
    started_at    REAL,
    finished_at   REAL,
    wall_s        REAL,
    out_dir       TEXT,
    owner_host    TEXT,
    owner_pid     INTEGER,
    owner_token   TEXT,
    heartbeat_at  REAL,
    attempts      INTEGER,
    PRIMARY KEY (settings_hash, sequence, repetition, variant)
);
"""

_COLS = ("settings_hash, sequence, repetition, variant, settings_json, seed, status, error,"
         " metrics_json, wall_s, out_dir, owner_host, owner_pid, attempts")


@dataclass(frozen=True, order=True)
class RunKey:
    """Identity of one run: a grid cell on one sequence, one repetition, one variant."""

    settings_hash: str
    sequence: str
    repetition: int
    variant: str = ""


@dataclass(frozen=True)
class RunRow:
    """One stored run with its settings, status, ``run.json`` figures and lease owner."""

    key: RunKey
    settings: dict[str, Any]
    seed: int
    status: str
    error: str | None
    metrics: dict[str, Any]
    wall_s: float | None
    out_dir: str | None
    owner: str | None = None
    attempts: int | None = None


@dataclass(frozen=True)
class Owner:
    """Who holds a lease: host name, process id and a token unique to one sweep call."""

    host: str
    pid: int
    token: str = field(default_factory=lambda: uuid.uuid4().hex)

    @classmethod
    def here(cls) -> Owner:
        """A fresh owner for this process."""
        return cls(socket.gethostname(), os.getpid())


class ClaimResult:
    """What :meth:`ResultsStore.claim` found: the run is now ours, already done, or leased."""

    CLAIMED = "claimed"
    DONE = "done"
    BUSY = "busy"


def pid_alive(pid: int) -> bool:
    """True when process ``pid`` exists on this host and is not a zombie."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as fh:
            state = fh.read().rpartition(")")[2].split()[0]
        return state not in ("Z", "X")
    except (OSError, IndexError):
        return True


def _legacy_rehash(settings_json: str, old_hash: str) -> str:
    """The schema-2 settings hash of a migrated row (its old hash if the SLAM refuses it)."""
    from tuning.grid import settings_hash

    try:
        return settings_hash(json.loads(settings_json))
    except (SettingsError, ValueError, TypeError) as err:
        log.warning("migration: row %s keeps its old hash (%s)", old_hash, err)
        return old_hash


class ResultsStore:
    """The sweep's SQLite database (created on first use, migrated from older schemas)."""

    def __init__(self, path: Path | str, lease_timeout_s: float = DEFAULT_LEASE_TIMEOUT_S) -> None:
        self.path = Path(path)
        self.lease_timeout_s = float(lease_timeout_s)
        self._lock = threading.RLock()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None,
                                         check_same_thread=False)
            self._conn.execute("PRAGMA journal_mode=WAL")
            self._open_schema()
        except sqlite3.DatabaseError as err:
            raise SweepError(f"{self.path}: not a usable results database ({err})") from err

    # ------------------------------------------------------------------ schema
    def _open_schema(self) -> None:
        with self._tx() as c:
            version = int(c.execute("PRAGMA user_version").fetchone()[0])
            if version > SCHEMA_VERSION:
                raise SweepError(f"{self.path}: results schema {version} is newer than this "
                                 f"vslam-workbench understands (<= {SCHEMA_VERSION})")
            tables = {r[0] for r in c.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if version < SCHEMA_VERSION and "runs" in tables:
                cols = {r[1] for r in c.execute("PRAGMA table_info(runs)")}
                if "variant" not in cols:
                    self._migrate_v1(c)
                elif "attempts" not in cols:
                    self._migrate_v2(c)
            c.execute(_SCHEMA)
            c.execute(f"PRAGMA user_version={SCHEMA_VERSION}")

    def _migrate_v1(self, c: sqlite3.Connection) -> None:
        """Schema 1 → 2: re-hash settings, mark the unknown variant, stale 'running' rows
        become 'interrupted'. Two old rows that now share a key keep the better one."""
        c.execute("ALTER TABLE runs RENAME TO runs_v1")
        c.execute(_SCHEMA)
        old = c.execute(
            "SELECT settings_hash, sequence, repetition, settings_json, seed, status, error,"
            " metrics_json, started_at, finished_at, wall_s, out_dir FROM runs_v1"
            " ORDER BY CASE status WHEN 'ok' THEN 0 WHEN 'failed' THEN 1 ELSE 2 END,"
            " finished_at DESC").fetchall()
        kept = 0
        variant_json = json.dumps({"legacy": True})
        for h, seq, rep, sj, seed, st, err, mj, t0, t1, wall, od in old:
            cur = c.execute(
                "INSERT OR IGNORE INTO runs (settings_hash, sequence, repetition, variant,"
                " variant_json, settings_json, seed, status, error, metrics_json, started_at,"
                " finished_at, wall_s, out_dir) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                (_legacy_rehash(sj, h), seq, rep, LEGACY_VARIANT, variant_json, sj, seed,
                 "interrupted" if st == "running" else st, err, mj, t0, t1, wall, od))
            kept += cur.rowcount
        c.execute("DROP TABLE runs_v1")
        log.warning("%s: migrated %d results rows from schema 1 (%d merged duplicates)",
                    self.path, kept, len(old) - kept)

    def _migrate_v2(self, c: sqlite3.Connection) -> None:
        """Schema 2 → 3: an ``attempts`` column, NULL (not recorded) for the existing rows."""
        c.execute("ALTER TABLE runs ADD COLUMN attempts INTEGER")
        n = int(c.execute("SELECT COUNT(*) FROM runs").fetchone()[0])
        log.info("%s: results schema 2 -> 3 (attempts column; %d rows kept)", self.path, n)

    def close(self) -> None:
        """Close the connection."""
        self._conn.close()

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    # ------------------------------------------------------------------ leases
    def _lease_live(self, host: str | None, pid: int | None, heartbeat: float | None,
                    now: float) -> bool:
        """A 'running' row's lease holds while its heartbeat is fresh and, on this host, its
        owner process is alive."""
        if heartbeat is None or now - heartbeat > self.lease_timeout_s:
            return False
        return not (host == socket.gethostname() and pid is not None and not pid_alive(pid))

    def claim(self, key: RunKey, *, settings: Mapping[str, Any], seed: int, out_dir: str,
              owner: Owner, variant_json: Mapping[str, Any] | None = None,
              retry_failed: bool = False, expected_frames: int | None = None) -> str:
        """Atomically take ``key`` for ``owner`` unless it is finished or leased elsewhere.

        Returns a :class:`ClaimResult` value. A migrated (legacy) ok row with the same
        settings, sequence and repetition counts as finished only when it processed exactly
        ``expected_frames`` frames; it is then re-keyed to ``key``.
        """
        now = time.time()
        with self._tx() as c:
            row = c.execute(
                "SELECT status, owner_host, owner_pid, heartbeat_at FROM runs WHERE"
                " settings_hash=? AND sequence=? AND repetition=? AND variant=?",
                (key.settings_hash, key.sequence, key.repetition, key.variant)).fetchone()
            if row is not None:
                status, host, pid, hb = row
                if status == "ok" or (status == "failed" and not retry_failed):
                    return ClaimResult.DONE
                if status == "running" and self._lease_live(host, pid, hb, now):
                    return ClaimResult.BUSY
                if status == "running":
                    log.warning("run %s: lease of %s pid %s expired; taking it over",
                                key, host, pid)
            elif self._adopt_legacy(c, key, variant_json, expected_frames):
                return ClaimResult.DONE
            c.execute(
                "INSERT OR REPLACE INTO runs (settings_hash, sequence, repetition, variant,"
                " variant_json, settings_json, seed, status, started_at, out_dir, owner_host,"
                " owner_pid, owner_token, heartbeat_at)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, 'running', ?, ?, ?, ?, ?, ?)",
                (key.settings_hash, key.sequence, key.repetition, key.variant,
                 json.dumps(dict(variant_json or {}), sort_keys=True),
                 json.dumps(dict(settings), sort_keys=True), seed, now, out_dir, owner.host,
                 owner.pid, owner.token, now),
            )
        return ClaimResult.CLAIMED

    def _adopt_legacy(self, c: sqlite3.Connection, key: RunKey,
                      variant_json: Mapping[str, Any] | None,
                      expected_frames: int | None) -> bool:
        """Re-key a migrated ok row to ``key`` when its frame count proves it is this run."""
        if key.variant == LEGACY_VARIANT:
            return False
        where = (key.settings_hash, key.sequence, key.repetition, LEGACY_VARIANT)
        row = c.execute("SELECT status, metrics_json FROM runs WHERE settings_hash=? AND"
                        " sequence=? AND repetition=? AND variant=?", where).fetchone()
        if row is None:
            return False
        status, mj = row
        frames = json.loads(mj).get("frames") if (status == "ok" and mj) else None
        if expected_frames is None or frames != expected_frames:
            log.warning("run %s: a migrated row exists but its frame count (%s) does not prove "
                        "it matches (expected %s); running it anew", key, frames,
                        expected_frames)
            return False
        c.execute("UPDATE runs SET variant=?, variant_json=? WHERE settings_hash=? AND"
                  " sequence=? AND repetition=? AND variant=?",
                  (key.variant, json.dumps(dict(variant_json or {}), sort_keys=True), *where))
        return True

    def heartbeat(self, owner: Owner) -> int:
        """Refresh the heartbeat of every run ``owner`` holds; returns how many."""
        with self._tx() as c:
            return c.execute("UPDATE runs SET heartbeat_at=? WHERE owner_token=? AND"
                             " status='running'", (time.time(), owner.token)).rowcount

    def release(self, owner: Owner) -> int:
        """Mark every run ``owner`` still holds as 'interrupted' (redone by the next sweep)."""
        with self._tx() as c:
            n = c.execute("UPDATE runs SET status='interrupted', finished_at=?, owner_token=NULL"
                          " WHERE owner_token=? AND status='running'",
                          (time.time(), owner.token)).rowcount
        if n:
            log.warning("%d in-flight run(s) marked interrupted", n)
        return n

    # ------------------------------------------------------------------ writes
    def mark_running(self, key: RunKey, settings: Mapping[str, Any], seed: int,
                     out_dir: str) -> None:
        """Record that a run started, unconditionally (owner: this process); prefer
        :meth:`claim`, which never takes a run another sweep holds."""
        now = time.time()
        me = Owner.here()
        with self._tx() as c:
            c.execute(
                "INSERT OR REPLACE INTO runs (settings_hash, sequence, repetition, variant,"
                " variant_json, settings_json, seed, status, started_at, out_dir, owner_host,"
                " owner_pid, owner_token, heartbeat_at)"
                " VALUES (?, ?, ?, ?, '{}', ?, ?, 'running', ?, ?, ?, ?, ?, ?)",
                (key.settings_hash, key.sequence, key.repetition, key.variant,
                 json.dumps(dict(settings), sort_keys=True), seed, now, out_dir, me.host,
                 me.pid, me.token, now),
            )

    def mark_finished(self, key: RunKey, *, ok: bool, metrics: Mapping[str, Any] | None,
                      error: str | None, wall_s: float, owner: Owner | None = None,
                      attempts: int | None = 1) -> bool:
        """Record a run's outcome: its figures when ``ok``, its error text otherwise, and
        how many times it was started (``attempts``).

        With ``owner``, only while that owner still holds the lease; returns False (and logs)
        when the lease was lost to another sweep, whose own result then stands.
        """
        q = ("UPDATE runs SET status=?, error=?, metrics_json=?, finished_at=?, wall_s=?,"
             " attempts=?, owner_token=NULL WHERE settings_hash=? AND sequence=? AND repetition=?"
             " AND variant=?")
        args: list[Any] = ["ok" if ok else "failed", error,
                           json.dumps(dict(metrics)) if metrics is not None else None,
                           time.time(), wall_s, attempts, key.settings_hash, key.sequence,
                           key.repetition, key.variant]
        if owner is not None:
            q += " AND owner_token=? AND status='running'"
            args.append(owner.token)
        with self._tx() as c:
            cur = c.execute(q, args)
        if cur.rowcount == 1:
            return True
        if owner is None:
            raise SweepError(f"{self.path}: run {key} was never marked as started")
        log.warning("run %s: lease lost before it finished; its result is not stored", key)
        return False

    # ------------------------------------------------------------------ reads
    def rows(self, status: str | None = None) -> list[RunRow]:
        """All rows (optionally of one status), ordered by key."""
        q = f"SELECT {_COLS} FROM runs"
        args: tuple[Any, ...] = ()
        if status is not None:
            q += " WHERE status=?"
            args = (status,)
        q += " ORDER BY settings_hash, sequence, repetition, variant"
        with self._lock:
            found = self._conn.execute(q, args).fetchall()
        return [
            RunRow(RunKey(h, s, int(r), v), json.loads(sj), int(seed), st, err,
                   json.loads(mj) if mj else {}, w, od,
                   f"{host}:{pid}" if host is not None else None,
                   int(att) if att is not None else None)
            for h, s, r, v, sj, seed, st, err, mj, w, od, host, pid, att in found
        ]

    def finished_keys(self, include_failed: bool = True) -> set[RunKey]:
        """Keys that need no re-run on resume (ok, and failed unless retrying)."""
        wanted = ("ok", "failed") if include_failed else ("ok",)
        marks = ",".join("?" * len(wanted))
        with self._lock:
            cur = self._conn.execute(
                "SELECT settings_hash, sequence, repetition, variant FROM runs"
                f" WHERE status IN ({marks})", wanted).fetchall()
        return {RunKey(h, s, int(r), v) for h, s, r, v in cur}

    def count(self) -> int:
        """Number of rows."""
        with self._lock:
            return int(self._conn.execute("SELECT COUNT(*) FROM runs").fetchone()[0])

    def pending(self, keys: Iterable[RunKey], retry_failed: bool = False) -> list[RunKey]:
        """The subset of ``keys`` that still has to run (ignores leases; see :meth:`claim`)."""
        done = self.finished_keys(include_failed=not retry_failed)
        return [k for k in keys if k not in done]
