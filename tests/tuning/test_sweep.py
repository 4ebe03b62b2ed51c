"""``tuning.sweep`` itself, in process: the argument checks (cells, sequences, counts), the tables
it writes, and run_sweep with an in-memory executor whose figures are set here, so counts, failures,
resumption and the per-cell means are known by hand. (The subprocess runner and resumption after
a kill are in tests/tuning/test_runner.py; the CLI's refusals in tests/bad_input/test_sweep.py.)"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from tuning.grid import Grid, settings_hash
from tuning.runner import JobOutcome, RunJob
from tuning.store import ResultsStore, RunKey, RunRow
from tuning.sweep import (
    SweepConfig,
    as_dict,
    check_counts,
    run_sweep,
    sequence_frames,
    validate_cell,
    validate_sequences,
    write_tables,
)
from tuning.tables import summarize
from vslam.errors import InputFileError, SequenceError, SettingsError

NF = "ORBextractor.nFeatures"
GRID = Grid(((NF, (1000, 2000)),), fixed=(("Stereo.ThDepth", 40),))


class MemoryExecutor:
    """Runs each job in memory: APE KF = nFeatures·1e-6 m (1000 → 1 mm), CPU = nFeatures/100 %;
    a sequence whose name holds ``bad`` fails. Records every job it was given."""

    def __init__(self) -> None:
        self.jobs: list[RunJob] = []

    def run(self, jobs: Iterable[RunJob]) -> Iterator[JobOutcome]:
        for job in jobs:
            self.jobs.append(job)
            nf = float(job.settings_dict[NF])
            if "bad" in job.sequence:
                yield JobOutcome(job, False, None, "vslam run exited 2: boom", 0.1)
                continue
            yield JobOutcome(job, True, {"ape_kf_rmse": nf * 1e-6, "ape_odom_rmse": nf * 2e-6,
                                         "rpe_odom_rmse": 1e-4, "cpu_percent": nf / 100,
                                         "mem_percent": 1.0, "fps": 20.0,
                                         "loops_closed": job.repetition}, None, 0.1)


def _config(tmp: Path, seqs: tuple[str, ...] = ("memory:a", "memory:bad"), **kw: object
            ) -> SweepConfig:
    return SweepConfig(seqs, GRID, db=tmp / "r.sqlite", out=tmp / "out", **kw)  # type: ignore


# ---------------------------------------------------------------- argument checks
def test_validate_cell_uses_the_settings_validator() -> None:
    """Known keys in range pass; an unknown key and an out-of-range value are SettingsErrors
    prefixed ``grid:`` and chained to the validator's own error."""
    validate_cell({NF: 1500, "ORBextractor.iniThFAST": 20, "Stereo.ThDepth": 40})
    with pytest.raises(SettingsError, match=r"^grid: .*nFeaturez") as err:
        validate_cell({"ORBextractor.nFeaturez": 1000})
    assert isinstance(err.value.__cause__, SettingsError)
    with pytest.raises(SettingsError, match=r"^grid: .*iniThFAST.*out of range"):
        validate_cell({"ORBextractor.iniThFAST": 400})


def _kitti(root: Path, n: int) -> str:
    """A KITTI-layout sequence of ``n`` blank 64×48 stereo pairs; its URI."""
    seq = root / "sequences" / "07"
    for cam in ("image_0", "image_1"):
        (seq / cam).mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(seq / cam / f"{i:06d}.png"), np.full((48, 64), 90, np.uint8))
    p = "P{}: 100 0 32 {} 0 100 24 0 0 0 1 0\n"
    (seq / "calib.txt").write_text(p.format(0, 0) + p.format(1, -10))
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.1f}\n" for i in range(n)))
    return f"kitti:{root}#07"


def test_sequence_frames_is_the_number_of_stereo_pairs(tmp_path: Path) -> None:
    """A KITTI folder with 5 image pairs has 5 frames; a missing one is the reader's error."""
    assert sequence_frames(_kitti(tmp_path / "k", 5)) == 5
    with pytest.raises(InputFileError, match=r"no_such: KITTI folder not found"):
        sequence_frames(f"kitti:{tmp_path}/no_such#00")


def test_sequence_frames_closes_what_it_opened(monkeypatch: pytest.MonkeyPatch) -> None:
    """The opened sequence is closed after counting, also when len() fails."""
    import vslam.io.sequences as sequences

    closed: list[str] = []

    class Fake:
        def __init__(self, uri: str) -> None:
            self.uri = uri

        def __len__(self) -> int:
            if "boom" in self.uri:
                raise SequenceError(f"{self.uri}: unreadable")
            return 7

        def close(self) -> None:
            closed.append(self.uri)

    monkeypatch.setattr(sequences, "open_sequence", Fake)
    assert sequence_frames("fake:ok") == 7
    with pytest.raises(SequenceError, match="fake:boom: unreadable"):
        sequence_frames("fake:boom")
    assert closed == ["fake:ok", "fake:boom"]


def test_validate_sequences_refuses_empty_and_repeated_lists_before_checking() -> None:
    """No URI, or one listed twice, is refused before the check opens anything; a check's
    None (count unknown) is left out of the returned counts; without a check nothing is
    opened."""
    calls: list[str] = []

    def check(uri: str) -> int | None:
        calls.append(uri)
        return None if uri == "b" else len(uri)

    with pytest.raises(SequenceError, match="expected at least one sequence URI"):
        validate_sequences([], check)
    with pytest.raises(SequenceError, match=r"^a: listed twice \(each sequence once\)$"):
        validate_sequences(["a", "b", "a"], check)
    assert calls == []
    assert validate_sequences(["a", "b", "ccc"], check) == {"a": 1, "ccc": 3}
    assert calls == ["a", "b", "ccc"]
    assert validate_sequences(["x"], None) == {}


@pytest.mark.parametrize(
    ("kwargs", "flag"),
    [
        ({"repeat": 0}, "--repeat"), ({"repeat": True}, "--repeat"),
        ({"repeat": 2.0}, "--repeat"), ({"max_frames": -3}, "--max-frames"),
        ({"workers": 0}, "--workers"), ({"trials": 0}, "--trials"),
        ({"cpus_per_run": False}, "--cpus-per-run"), ({"parallel": 0}, "--parallel"),
        ({"timeout_s": 0.0}, "--timeout"), ({"timeout_s": float("nan")}, "--timeout"),
        ({"timeout_s": float("inf")}, "--timeout"), ({"timeout_s": "60"}, "--timeout"),
    ],
)
def test_check_counts_refuses(kwargs: dict[str, object], flag: str) -> None:
    """Zero, negative, bool (an int subclass), float counts and a non-finite, non-positive or
    non-numeric timeout are refused naming the flag and the value."""
    with pytest.raises(SettingsError) as err:
        check_counts(**kwargs)  # type: ignore[arg-type]
    msg = str(err.value)
    assert msg.startswith(f"{flag}: expected") and repr(next(iter(kwargs.values()))) in msg


def test_check_counts_accepts_the_smallest_valid_values() -> None:
    """1 for every count and any finite positive timeout (int or float) pass; None skips."""
    check_counts(repeat=1, max_frames=1, timeout_s=1e-3, workers=1, trials=1, cpus_per_run=1,
                 parallel=1)
    check_counts(timeout_s=5)
    check_counts(timeout_s=None, max_frames=None)


# ---------------------------------------------------------------- tables
def _rows() -> list[RunRow]:
    """Two sequences × two ThDepth cells, one repetition each; APE KF 10·(k+1) mm."""
    out = []
    k = 0
    for seq in ("seqB", "seqA"):
        for depth in (50, 35):
            s = {NF: 1000, "ORBextractor.iniThFAST": 20, "Stereo.ThDepth": depth}
            m = {"ape_kf_rmse": 0.01 * (k + 1), "ape_odom_rmse": 0.02, "rpe_odom_rmse": 0.001,
                 "cpu_percent": 10.0, "mem_percent": 1.0, "fps": 20.0, "loops_closed": 0}
            out.append(RunRow(RunKey(settings_hash(s), seq, 0), s, 0, "ok", None, m, 1.0, None))
            k += 1
    return out


def test_write_tables_writes_one_table_per_sequence_and_depth(tmp_path: Path) -> None:
    """summary.json, one .tex per (sequence, ThDepth) in sorted order (seqA 35, seqA 50, seqB
    35, seqB 50), tables.md with each title, and a CSV of one row per cell; the APE means are
    the rows' values in mm."""
    cells = summarize(_rows())
    out = tmp_path / "tables"
    files = write_tables(cells, out)
    assert [f.name for f in files] == [
        "summary.json", "table_0_thdepth35.tex", "table_1_thdepth50.tex",
        "table_2_thdepth35.tex", "table_3_thdepth50.tex", "tables.md", "tables.csv"]
    assert all(f.is_file() and f.parent == out for f in files)
    md = (out / "tables.md").read_text()
    titles = ["seqA — ThDepth 35", "seqA — ThDepth 50", "seqB — ThDepth 35", "seqB — ThDepth 50"]
    assert [md.index(t) for t in titles] == sorted(md.index(t) for t in titles)
    summary = json.loads((out / "summary.json").read_text())
    by = {(c["sequence"], c["settings"]["Stereo.ThDepth"]): c["ape_kf_mm"]
          for c in summary["cells"]}
    # _rows: seqB 50 → 10 mm, seqB 35 → 20, seqA 50 → 30, seqA 35 → 40
    assert by == pytest.approx({("seqB", 50): 10.0, ("seqB", 35): 20.0, ("seqA", 50): 30.0,
                                ("seqA", 35): 40.0})
    table = list(csv.DictReader(io.StringIO((out / "tables.csv").read_text())))
    assert len(table) == 4 and {float(r["ape_kf_mm"]) for r in table} == {10, 20, 30, 40}


def test_write_tables_refuses_an_unknown_style_before_writing(tmp_path: Path) -> None:
    """An unknown table style is a SettingsError naming the styles; no folder is created."""
    with pytest.raises(SettingsError, match=r"--table-style: expected one of default, paper"):
        write_tables(summarize(_rows()), tmp_path / "never", style="fancy")
    assert not (tmp_path / "never").exists()


# ---------------------------------------------------------------- run_sweep
def test_run_sweep_runs_records_and_summarises(tmp_path: Path) -> None:
    """2 cells × 2 sequences × 2 repetitions = 8 runs; the 4 on the failing sequence are
    counted failed; each good cell's APE KF mean is nFeatures·1e-3 mm as the executor set it;
    every outcome reaches on_outcome; the store holds the 8 rows."""
    ex = MemoryExecutor()
    seen: list[JobOutcome] = []
    res = run_sweep(_config(tmp_path, repeat=2), ex, on_outcome=seen.append,
                    check_sequence=None)
    assert (res.ran, res.skipped, res.failed, res.elsewhere) == (8, 0, 4, 0)
    assert len(ex.jobs) == 8 and len(seen) == 8
    assert {(j.sequence, j.settings_dict[NF], j.repetition) for j in ex.jobs} == {
        (s, nf, r) for s in ("memory:a", "memory:bad") for nf in (1000, 2000) for r in (0, 1)}
    good = {c.settings[NF]: c for c in res.cells if c.sequence == "memory:a"}
    assert good[1000].get("ape_kf_mm") == pytest.approx(1.0)
    assert good[2000].get("ape_kf_mm") == pytest.approx(2.0)
    assert good[2000].get("loops_closed") == pytest.approx(0.5)  # repetitions 0 and 1
    bad = [c for c in res.cells if c.sequence == "memory:bad"]
    assert all(c.failed == 2 and c.errors == ("vslam run exited 2: boom",) * 2 for c in bad)
    assert all(f.exists() for f in res.files)
    with ResultsStore(tmp_path / "r.sqlite") as store:
        assert len(store.rows("ok")) == 4 and len(store.rows("failed")) == 4
    assert as_dict(res) == {"ran": 8, "skipped": 0, "failed": 4, "elsewhere": 0, "cells": 4}


def test_run_sweep_resumes_and_retries_only_failures(tmp_path: Path) -> None:
    """A second sweep over the same store runs nothing (8 skipped, the failures still
    reported); with retry_failed only the 2 failed runs run again."""
    cfg = _config(tmp_path)
    assert run_sweep(cfg, MemoryExecutor(), check_sequence=None).ran == 4
    again = MemoryExecutor()
    res = run_sweep(cfg, again, check_sequence=None)
    assert (res.ran, res.skipped, res.failed) == (0, 4, 2) and again.jobs == []
    retry = MemoryExecutor()
    res = run_sweep(_config(tmp_path, retry_failed=True), retry, check_sequence=None)
    assert res.ran == 2 and {j.sequence for j in retry.jobs} == {"memory:bad"}


def test_frame_counts_and_max_frames_reach_the_jobs(tmp_path: Path) -> None:
    """The sequence check's frame count, cut by max_frames, is each job's expected_frames."""
    ex = MemoryExecutor()
    run_sweep(_config(tmp_path, ("memory:a",), max_frames=20), ex,
              check_sequence=lambda uri: 50)
    assert {j.expected_frames for j in ex.jobs} == {20} and {j.max_frames for j in ex.jobs} == {20}
    ex2 = MemoryExecutor()
    run_sweep(_config(tmp_path / "b", ("memory:a",)), ex2, check_sequence=lambda uri: 12)
    assert {j.expected_frames for j in ex2.jobs} == {12}


def _refuses(tmp_path: Path, cfg: SweepConfig, **kw: object) -> None:
    """run_sweep raises a VslamError and neither runs a job nor creates the store."""
    from vslam.errors import VslamError

    ex = MemoryExecutor()
    with pytest.raises(VslamError):
        run_sweep(cfg, ex, **kw)  # type: ignore[arg-type]
    assert ex.jobs == [] and not (tmp_path / "r.sqlite").exists()


def test_nothing_runs_or_is_stored_until_everything_checks_out(tmp_path: Path) -> None:
    """A bad count, table style, cell, or a sequence that does not open (the second one):
    refused before the store exists or a job starts."""
    _refuses(tmp_path, _config(tmp_path, repeat=0), check_sequence=None)
    _refuses(tmp_path, _config(tmp_path, timeout_s=-1.0), check_sequence=None)
    _refuses(tmp_path, _config(tmp_path, table_style="fancy"), check_sequence=None)
    bad_grid = SweepConfig(("memory:a",), Grid((("ORBextractor.iniThFAST", (20, 400)),)),
                           db=tmp_path / "r.sqlite", out=tmp_path / "out")
    _refuses(tmp_path, bad_grid, check_sequence=None)

    def check(uri: str) -> int:
        if uri == "memory:bad":
            raise SequenceError(f"{uri}: not found")
        return 10

    _refuses(tmp_path, _config(tmp_path), check_sequence=check)
