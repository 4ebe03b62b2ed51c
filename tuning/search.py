"""Beyond the paper's grid: an optuna TPE search over continuous/integer ranges.

Each trial is a settings cell run through the same runner and results store as a grid sweep,
so trials are resumable rows like any other and appear in the same tables.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from tuning.grid import SearchSpace, Value
from tuning.runner import Executor, JobOutcome, make_jobs, run_jobs
from tuning.store import ResultsStore
from tuning.sweep import check_counts, validate_sequences
from tuning.tables import COLUMNS, CellSummary, summarize
from vslam.errors import SettingsError

__all__ = ["SearchResult", "run_search"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SearchResult:
    """Every trial's cell summary and the best one by the objective."""

    cells: list[CellSummary]
    best: CellSummary | None
    objective: str


def run_search(
    space: SearchSpace,
    sequences: tuple[str, ...],
    trials: int,
    executor: Executor,
    db: Path,
    out: Path,
    objective: str = "ape_odom_mm",
    repeat: int = 1,
    max_frames: int | None = None,
    seed: int = 0,
    validate: Callable[[Mapping[str, Value]], None] | None = None,
    on_outcome: Callable[[JobOutcome], None] | None = None,
    timeout_s: float | None = None,
    launcher: tuple[str, ...] | None = None,
    check_sequence: Callable[[str], int | None] | None = None,
) -> SearchResult:
    """Run ``trials`` TPE trials minimising ``objective`` (a summary column key); counts and
    (with ``check_sequence``) sequences are refused before the first trial."""
    import optuna

    if objective not in {c.summary_key for c in COLUMNS}:
        valid = ", ".join(c.summary_key for c in COLUMNS)
        raise SettingsError(f"--objective {objective!r} is not one of: {valid}")
    check_counts(repeat=repeat, max_frames=max_frames, timeout_s=timeout_s, trials=trials)
    frames = validate_sequences(sequences, check_sequence)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="minimize",
                                sampler=optuna.samplers.TPESampler(seed=seed))
    keys_seen = []
    with ResultsStore(db) as store:
        for _ in range(trials):
            trial = study.ask()
            cell: dict[str, Value] = dict(space.fixed)
            for key, low, high, is_int in space.ranges:
                cell[key] = (trial.suggest_int(key, int(low), int(high)) if is_int
                             else trial.suggest_float(key, low, high))
            if validate is not None:
                validate(cell)
            jobs = make_jobs(sequences, [cell], repeat, out / "runs", max_frames, timeout_s,
                             launcher=launcher, frame_counts=frames)
            run_jobs(jobs, store, executor, on_outcome=on_outcome)
            keys = {j.key for j in jobs}
            keys_seen.extend(keys)
            summary = summarize([r for r in store.rows()
                                 if r.key in keys and r.status in ("ok", "failed")])
            values = [c.get(objective) for c in summary]
            value = sum(values) / len(values) if values else math.nan
            if math.isfinite(value):
                study.tell(trial, value)
            else:
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
        wanted = set(keys_seen)
        cells = summarize([r for r in store.rows()
                           if r.key in wanted and r.status in ("ok", "failed")])
    finite = [c for c in cells if math.isfinite(c.get(objective))]
    best = min(finite, key=lambda c: c.get(objective)) if finite else None
    return SearchResult(cells, best, objective)
