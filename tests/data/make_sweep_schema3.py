"""Writes ``sweep_schema3.sql``: a results store as the sweep code of session 6's start
(commit 7c4da78, store schema 3, SLAM settings hash) writes it, for the resume test.

Run from the repository root: ``.venv/bin/python tests/data/make_sweep_schema3.py``. It sweeps
a 2 × 2 grid once over ``synthetic:a`` with the fake run (``tests/support/tuning_fake_run.py``, so
no SLAM runs) and dumps the database as SQL text (``PRAGMA user_version`` appended).
"""

from __future__ import annotations

import sqlite3
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from tuning.grid import Grid  # noqa: E402
from tuning.runner import LocalExecutor, RunCommand  # noqa: E402
from tuning.sweep import SweepConfig, run_sweep  # noqa: E402

GRID = Grid((("ORBextractor.nFeatures", (1000, 2000)), ("ORBextractor.iniThFAST", (12, 20))))


def main() -> None:
    """Sweep, then dump the store next to this script."""
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "results.sqlite"
        cfg = SweepConfig(("synthetic:a",), GRID, db=db, out=Path(tmp) / "out")
        fake = RunCommand((sys.executable, str(HERE.parent / "support" / "tuning_fake_run.py")))
        run_sweep(cfg, LocalExecutor(2, fake), validate=None, check_sequence=lambda uri: 30)
        con = sqlite3.connect(db)
        version = int(con.execute("PRAGMA user_version").fetchone()[0])
        dump = "\n".join(con.iterdump())
        con.close()
    (HERE / "sweep_schema3.sql").write_text(f"{dump}\nPRAGMA user_version={version};\n")


if __name__ == "__main__":
    main()
