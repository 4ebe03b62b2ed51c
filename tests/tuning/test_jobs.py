"""``tuning.jobs``: a sweep run's identity (``RunJob.key``, ``variant_of``), its command line
(``RunCommand``), running it as a process (``execute_job``: figures read from its
``run.json``, or why it failed) and stopping the runs of an interrupted sweep. The variant
hash is checked against the one an earlier version of the code stored
(``tests/data/sweep_schema3.sql``); runs are the fake ``vslam run``
(``tests/support/tuning_fake_run.py``) or one-line Python scripts."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.tuning_fake_run import figures
from tuning.grid import settings_hash
from tuning.jobs import JobOutcome, RunCommand, RunJob, _Children, execute_job, variant_of
from tuning.store import RunKey

FAKE = str(Path(__file__).resolve().parents[1] / "support" / "tuning_fake_run.py")
SCHEMA3 = Path(__file__).resolve().parents[1] / "data" / "sweep_schema3.sql"
CELL = (("ORBextractor.iniThFAST", 12), ("ORBextractor.nFeatures", 2000))


def _job(tmp_path: Path, **kw: object) -> RunJob:
    args: dict[str, object] = {"sequence": "synthetic:a", "settings": CELL, "repetition": 0,
                               "seed": 7, "out_dir": str(tmp_path / "run")}
    args.update(kw)
    return RunJob(**args)  # type: ignore[arg-type]


def _script(code: str) -> RunCommand:
    """A launcher running ``code`` (it receives the run's arguments and ignores them)."""
    return RunCommand((sys.executable, "-c", code))


# --------------------------------------------------------------------------- identity
def test_variant_and_key_equal_those_an_earlier_version_stored(
    monkeypatch: pytest.MonkeyPatch
) -> None:
    """The schema-3 fixture was written by the sweep code of session 6 (package 0.1.0, no
    frame limit, no extra args): today's ``variant_of`` and ``RunJob.key`` give the very
    variant, variant mapping and settings hash it stored for each of its rows."""
    import vslam

    con = sqlite3.connect(":memory:")
    con.executescript(SCHEMA3.read_text())
    stored = con.execute("SELECT settings_hash, variant, variant_json, settings_json, sequence"
                         " FROM runs").fetchall()
    con.close()
    assert len(stored) == 4
    monkeypatch.setattr(vslam, "__version__", "0.1.0")
    for h, variant, variant_json, settings_json, seq in stored:
        assert variant_of(None, ()) == (variant, json.loads(variant_json))
        cell = tuple(sorted(json.loads(settings_json).items()))
        job = RunJob(seq, cell, 0, 1, "/x")
        assert job.key == RunKey(h, seq, 0, variant)
        assert job.settings_dict == json.loads(settings_json)


def test_every_result_changing_argument_changes_the_variant_and_the_timeout_does_not(
    tmp_path: Path
) -> None:
    """Frame limit, extra arguments (and their order) and a launcher each give another
    variant (so another key); the timeout and the output folder do not, nor does the seed."""
    base = _job(tmp_path)
    same = [_job(tmp_path, timeout_s=5.0), _job(tmp_path, out_dir="/elsewhere"),
            _job(tmp_path, seed=99)]
    assert {j.key for j in same} == {base.key}
    other = [_job(tmp_path, max_frames=10), _job(tmp_path, extra_args=("--a", "--b")),
             _job(tmp_path, extra_args=("--b", "--a")), _job(tmp_path, launcher=("x",))]
    variants = [j.variant[0] for j in other]
    assert len(set(variants)) == 4 and base.variant[0] not in variants
    assert all(len(v) == 12 and int(v, 16) >= 0 for v in variants)
    _, spec = _job(tmp_path, launcher=("docker", "run")).variant
    assert spec["launcher"] == ["docker", "run"]
    assert "launcher" not in base.variant[1]
    assert base.key.settings_hash == settings_hash(dict(CELL))


# --------------------------------------------------------------------------- command line
def test_run_command_lays_out_the_vslam_run_arguments(tmp_path: Path) -> None:
    """``LAUNCHER run URI --out DIR --seed S --quiet``, one ``--set K=V`` per setting in
    order, ``--max-frames`` when limited, then the extra arguments; the job's own launcher
    wins over the builder's."""
    job = _job(tmp_path, max_frames=12, extra_args=("--foo", "x"))
    argv = RunCommand(("L", "-m", "cli"))(job)
    assert argv == ["L", "-m", "cli", "run", "synthetic:a", "--out", str(tmp_path / "run"),
                    "--seed", "7", "--quiet", "--set", "ORBextractor.iniThFAST=12",
                    "--set", "ORBextractor.nFeatures=2000", "--max-frames", "12", "--foo", "x"]
    own = _job(tmp_path, launcher=("mine",))
    assert RunCommand(("builder",))(own)[:2] == ["mine", "run"]
    assert "--max-frames" not in RunCommand()(own)


# --------------------------------------------------------------------------- execute_job
def test_a_run_that_succeeds_gives_its_run_json_figures(tmp_path: Path) -> None:
    """The fake run parses the command line and writes figures that are a known function of
    settings and seed: the outcome holds exactly those, and the run's stderr is kept."""
    job = _job(tmp_path, max_frames=12)
    out = execute_job(job, RunCommand((sys.executable, FAKE)))
    assert isinstance(out, JobOutcome) and out.ok and out.error is None and out.job is job
    want = figures({k: str(v) for k, v in CELL}, 7)
    assert out.metrics == {"sequence": "synthetic:a", "frames": 12, "max_frames": 12, **want}
    assert (tmp_path / "run" / "stderr.log").read_text() == ""
    assert out.wall_s > 0.0 and out.attempts == 1


def test_failed_runs_say_why(tmp_path: Path) -> None:
    """Non-zero exit: the last non-blank stderr line (or the code); exit 0 without a
    ``run.json``: said so, and a ``run.json`` left by an earlier run is not read as this
    run's; a command that cannot start: said so. None of these raise."""
    job = _job(tmp_path)
    noisy = _script("import sys; print('progress', file=sys.stderr); "
                    "print('vslam: error: bad thing', file=sys.stderr); "
                    "print('  ', file=sys.stderr); sys.exit(3)")
    out = execute_job(job, noisy)
    assert not out.ok and out.metrics is None
    assert out.error == "exit 3: vslam: error: bad thing"
    assert "progress" in (tmp_path / "run" / "stderr.log").read_text()
    assert execute_job(job, _script("raise SystemExit(4)")).error == "exit 4: exit code 4"
    (tmp_path / "run" / "run.json").write_text('{"frames": 1}')  # an older run's
    out = execute_job(job, _script("pass"))
    assert not out.ok and (out.error or "").startswith("run.json missing or unreadable")
    assert not (tmp_path / "run" / "run.json").exists()
    out = execute_job(job, RunCommand((str(tmp_path / "no-such-program"),)))
    assert not out.ok and (out.error or "").startswith("could not start run:")


def test_a_run_over_its_timeout_is_killed_and_failed(tmp_path: Path) -> None:
    """A run still going after ``timeout_s`` is killed and recorded as timed out."""
    job = _job(tmp_path, timeout_s=0.4)
    out = execute_job(job, _script("import time; time.sleep(60)"))
    assert not out.ok and out.error == "timed out after 0 s"  # 0.4 printed with no decimals
    assert out.wall_s >= 0.4


# --------------------------------------------------------------------------- stopping
def _sleeper(ignore_term: bool = False) -> subprocess.Popen[str]:
    code = ("import signal, sys, time\n"
            + ("signal.signal(signal.SIGTERM, signal.SIG_IGN)\n" if ignore_term else "")
            + "print('ready', flush=True)\ntime.sleep(60)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline() == "ready\n"  # handler installed
    return p


def test_stop_all_terminates_then_kills_and_later_runs_die_at_once() -> None:
    """An interrupt stops every run: SIGTERM first, SIGKILL for one that ignores it past the
    grace time; a run registered after stopping began is killed on the spot."""
    children = _Children()
    polite, stubborn = _sleeper(), _sleeper(ignore_term=True)
    late: subprocess.Popen[str] | None = None
    try:
        children.add(polite)
        children.add(stubborn)
        children.stop_all(grace_s=0.3)
        assert polite.wait(10) == -signal.SIGTERM
        assert stubborn.wait(10) == -signal.SIGKILL
        late = _sleeper()
        children.add(late)
        assert late.wait(10) == -signal.SIGKILL
    finally:
        for p in (polite, stubborn, late):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
            if p is not None and p.stdout is not None:
                p.stdout.close()
