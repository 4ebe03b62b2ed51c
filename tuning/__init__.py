"""tuning: parameter grids, the sweep runner (local processes or Ray), the SQLite results store
and the paper's tables. Depends on ``vslam``; never on ``control_loop`` or ``reports``."""

from tuning.grid import PAPER_GRID, Grid, SearchSpace, load_grid, settings_hash
from tuning.ranking import CellStat, Ranking, best_cell, cell_stats
from tuning.runner import LocalExecutor, RayExecutor, RunCommand, RunJob, make_jobs, run_jobs
from tuning.store import ResultsStore, RunKey, RunRow
from tuning.sweep import SweepConfig, SweepResult, run_sweep
from tuning.tables import CellSummary, summarize

__all__ = [
    "PAPER_GRID",
    "CellStat",
    "CellSummary",
    "Grid",
    "LocalExecutor",
    "Ranking",
    "RayExecutor",
    "ResultsStore",
    "RunCommand",
    "RunJob",
    "RunKey",
    "RunRow",
    "SearchSpace",
    "SweepConfig",
    "SweepResult",
    "best_cell",
    "cell_stats",
    "load_grid",
    "make_jobs",
    "run_jobs",
    "run_sweep",
    "settings_hash",
    "summarize",
]
