"""Bad-input corpus of ``vslam sweep``, issue 13 part D.

Every case must end in one ``vslam: error: ...`` line naming the flag, file or sequence and
what was expected, exit code 2, no traceback (``tests/support/bad_input.py``), and it must be
refused before any run starts: the results database holds exactly the rows it held before (none, or
the one row a case seeded from an earlier sweep).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.conftest import SHARED_DATA
from tests.support.bad_input import Case, check_case
from tuning.store import ResultsStore, RunKey

SHARED_OR_NONE = SHARED_DATA if SHARED_DATA.is_dir() else None

SEQ = "synthetic:lemniscate?laps=0.05&speed=1&rate=10&width=480&height=320"
#: Every case writes its results (if it wrongly got that far) to this database.
DB = "{tmp}/db.sqlite"


def _sweep(*args: str) -> list[str]:
    return ["sweep", *args, "--db", DB, "--out", "{tmp}/out", "--no-plot"]


def _seed_row(tmp: Path) -> None:
    """A database with one finished row from an earlier sweep."""
    with ResultsStore(tmp / "db.sqlite") as store:
        key = RunKey("0" * 16, SEQ, 0, "earlier")
        store.mark_running(key, {"ORBextractor.nFeatures": 1000}, 1, str(tmp / "r"))
        store.mark_finished(key, ok=True, metrics={"ape_kf_rmse": 0.1}, error=None, wall_s=1.0)


def _text_db(tmp: Path) -> None:
    (tmp / "db.sqlite").write_text("these are my notes, not a results store\n")


def _newer_db(tmp: Path) -> None:
    con = sqlite3.connect(tmp / "db.sqlite")
    con.execute("PRAGMA user_version=9")
    con.close()


def _grid(text: str, name: str = "g.yaml") -> Callable[[Path], None]:
    """A setup writing a grid file."""

    def setup(tmp: Path) -> None:
        (tmp / name).write_text(text)

    return setup


def _small_euroc(tmp: Path) -> None:
    """A 20 KiB folder shaped like a EuRoC sequence (only its size matters to --ship-data)."""
    (tmp / "seq" / "mav0").mkdir(parents=True)
    (tmp / "seq" / "mav0" / "blob.bin").write_bytes(b"\0" * 20480)


#: Rows each case's database holds before (and so must hold after) the refused sweep.
ROWS_BEFORE = {"max_frames_negative_on_a_used_db": 1, "timeout_negative_on_a_used_db": 1}

CASES: list[Case] = [
    Case("max_frames_negative", _sweep(SEQ, "--max-frames", "-3"),
         ("--max-frames", "expected an integer >= 1", "-3")),
    Case("max_frames_zero", _sweep(SEQ, "--max-frames", "0"),
         ("--max-frames", "expected an integer >= 1", "got 0")),
    Case("timeout_negative", _sweep(SEQ, "--timeout", "-1"),
         ("--timeout", "expected a finite number of seconds > 0", "-1")),
    Case("timeout_zero", _sweep(SEQ, "--timeout", "0"), ("--timeout", "> 0")),
    Case("timeout_nan", _sweep(SEQ, "--timeout", "nan"), ("--timeout", "finite", "nan")),
    Case("repeat_zero", _sweep(SEQ, "--repeat", "0"),
         ("--repeat", "expected an integer >= 1", "got 0")),
    Case("repeat_negative", _sweep(SEQ, "--repeat", "-2"), ("--repeat", ">= 1", "-2")),
    Case("workers_zero", _sweep(SEQ, "--workers", "0"),
         ("--workers", "expected an integer >= 1", "got 0")),
    Case("trials_zero", _sweep(SEQ, "--search", "optuna", "--trials", "0"),
         ("--trials", "expected an integer >= 1")),
    Case("synthetic_unknown_name", _sweep("synthetic:nope"),
         ("synthetic:nope", "unknown sequence 'nope'", "lemniscate")),
    Case("synthetic_unknown_option", _sweep("synthetic:lemniscate?lapz=1"),
         ("synthetic:lemniscate", "lapz", "laps")),
    Case("synthetic_option_out_of_range", _sweep("synthetic:lemniscate?laps=-1"),
         ("laps='-1'", "expected a float in")),
    Case("nonexistent_sequence_path", _sweep("{tmp}/no_such_recording"),
         ("no_such_recording", "does not exist")),
    Case("nonexistent_kitti_root", _sweep("kitti:{tmp}/no_kitti#00"),
         ("no_kitti", "not found")),
    Case("nonexistent_euroc_folder", _sweep("euroc:{tmp}/no_euroc"),
         ("no_euroc", "not found")),
    Case("bad_second_sequence_stops_the_good_first", _sweep(SEQ, "synthetic:nope"),
         ("synthetic:nope", "unknown sequence")),
    Case("sequence_listed_twice", _sweep(SEQ, SEQ), (SEQ, "listed twice")),
    Case("grid_file_missing", _sweep(SEQ, "--grid", "{tmp}/nope.yaml"),
         ("nope.yaml", "grid file not found")),
    Case("grid_unknown_key", _sweep(SEQ, "--grid", "{tmp}/g.yaml"),
         ("nFeaturez", "valid keys"), setup=_grid("ORBextractor.nFeaturez: [1000]\n")),
    Case("grid_value_out_of_range", _sweep(SEQ, "--grid", "{tmp}/g.yaml"),
         ("iniThFAST", "out of range"), setup=_grid("ORBextractor.iniThFAST: [12, 400]\n")),
    Case("search_range_beyond_the_slams_limits",
         _sweep(SEQ, "--grid", "{tmp}/g.yaml", "--search", "optuna", "--trials", "2"),
         ("g.yaml", "iniThFAST", "out of range"),
         setup=_grid("ORBextractor.iniThFAST: {low: 8, high: 400, int: true}\n")),
    Case("grid_with_ranges_without_search", _sweep(SEQ, "--grid", "{tmp}/g.yaml"),
         ("g.yaml", "has ranges; use --search optuna"),
         setup=_grid("ORBextractor.nFeatures: {low: 800, high: 3000, int: true}\n")),
    Case("optuna_with_a_plain_grid", _sweep(SEQ, "--search", "optuna"),
         ("paper", "--search optuna needs ranges")),
    Case("launcher_empty", _sweep(SEQ, "--launcher", ""),
         ("--launcher", "expected a command")),
    Case("launcher_unbalanced_quote", _sweep(SEQ, "--launcher", "python 'oops"),
         ("--launcher", "expected a shell-quoted command")),
    Case("db_is_a_text_file", _sweep(SEQ), ("db.sqlite", "not a usable results database"),
         setup=_text_db, tags=("not-a-db",)),
    Case("db_of_a_newer_schema", _sweep(SEQ), ("db.sqlite", "results schema 9 is newer"),
         setup=_newer_db),
    Case("max_frames_negative_on_a_used_db", _sweep(SEQ, "--max-frames", "-3"),
         ("--max-frames", ">= 1"), setup=_seed_row),
    Case("timeout_negative_on_a_used_db", _sweep(SEQ, "--timeout", "-1"),
         ("--timeout", "> 0"), setup=_seed_row),
    Case("cpus_per_run_zero", _sweep(SEQ, "--cpus-per-run", "0"),
         ("--cpus-per-run", "expected an integer >= 1", "got 0")),
    Case("cpus_per_run_negative", _sweep(SEQ, "--cpus-per-run", "-1"),
         ("--cpus-per-run", "expected an integer >= 1", "-1")),
    Case("cpus_per_run_zero_on_ray", _sweep(SEQ, "--cpus-per-run", "0", "--executor", "ray"),
         ("--cpus-per-run", ">= 1")),
    Case("ship_data_over_the_cap",
         _sweep("euroc:{tmp}/seq", "--executor", "ray", "--ship-data", "--ship-data-max-mb",
                "0.01"),
         ("euroc:", "--ship-data", "0.0195 MiB, over the 0.01 MiB cap", "every node"),
         setup=_small_euroc),
    Case("ship_data_max_mb_zero",
         _sweep("euroc:{tmp}/seq", "--executor", "ray", "--ship-data", "--ship-data-max-mb",
                "0"),
         ("--ship-data-max-mb", "expected a finite number > 0"), setup=_small_euroc),
    Case("ship_data_without_ray", _sweep("euroc:{tmp}/seq", "--ship-data"),
         ("--ship-data", "only with --executor ray"), setup=_small_euroc),
]

#: The optuna search's K-in-flight and multi-objective flags (issue 17 item 4).
CASES += [
    Case("parallel_zero", _sweep(SEQ, "--search", "optuna", "--parallel", "0"),
         ("--parallel", "expected an integer >= 1", "got 0")),
    Case("objectives_unknown", _sweep(SEQ, "--search", "optuna", "--objectives", "ape,nope"),
         ("--objectives", "'nope' is not one of", "ape, cpu, fps")),
    Case("objectives_without_optuna", _sweep(SEQ, "--objectives", "ape,cpu"),
         ("--objectives", "only with --search optuna")),
    Case("objectives_duplicate",
         _sweep(SEQ, "--search", "optuna", "--objectives", "ape,ape_odom_mm"),
         ("--objectives", "'ape_odom_mm' given twice")),
    Case("objectives_just_one", _sweep(SEQ, "--search", "optuna", "--objectives", "cpu"),
         ("--objectives", "expected two or more", "--objective")),
    Case("parallel_with_grid", _sweep(SEQ, "--parallel", "2"),
         ("--parallel", "only with --search optuna")),
]


def _rows(db: Path) -> int:
    """Rows in a results database, read with plain sqlite (no migration, no schema)."""
    con = sqlite3.connect(db)
    try:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        return int(con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]) if "runs" in tables \
            else 0
    finally:
        con.close()


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_bad_input(case: Case, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    check_case(case, tmp_path, SHARED_OR_NONE, capsys)
    db = tmp_path / "db.sqlite"
    assert not (tmp_path / "out" / "runs").exists(), f"{case.name}: a run started"
    if "not-a-db" in case.tags:
        assert db.read_text().startswith("these are my notes"), "the file was overwritten"
    elif db.exists():
        assert _rows(db) == ROWS_BEFORE.get(case.name, 0), f"{case.name}: rows written"
    else:
        assert case.name not in ROWS_BEFORE
