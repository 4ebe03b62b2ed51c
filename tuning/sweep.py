"""One sweep end to end: validate every argument, run what the store lacks, write tables and
summary. Nothing is run or stored until the grid, the counts and every sequence check out."""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tuning.grid import Grid, Value
from tuning.paper_table import check_style, style_latex, style_markdown
from tuning.runner import Executor, JobOutcome, RunJob, make_jobs, run_jobs_counted
from tuning.store import ResultsStore, RunRow
from tuning.tables import CellSummary, render_csv, summarize, summary_json, tables_by_depth
from vslam.errors import SequenceError, SettingsError
from vslam.fileio import write_json_atomic

__all__ = [
    "SweepConfig",
    "SweepResult",
    "check_counts",
    "run_sweep",
    "sequence_frames",
    "validate_cell",
    "validate_sequences",
    "write_tables",
]

log = logging.getLogger(__name__)


def validate_cell(cell: Mapping[str, Value]) -> None:
    """Reject unknown keys / out-of-range values with the SLAM's own settings validator."""
    from vslam.slam.settings import Settings, apply_overrides

    try:
        apply_overrides(Settings(), [f"{k}={v}" for k, v in cell.items()])
    except SettingsError as err:
        raise SettingsError(f"grid: {err}") from err


def sequence_frames(uri: str) -> int:
    """Open ``uri`` as a run would and return its frame count; the sequence's own error
    (one line naming the URI) when it cannot be opened."""
    from vslam.io.sequences import open_sequence

    seq = open_sequence(uri)
    try:
        return len(seq)
    finally:
        close = getattr(seq, "close", None)
        if close is not None:
            close()


def validate_sequences(sequences: Sequence[str],
                       check: Callable[[str], int | None] | None = sequence_frames,
                       ) -> dict[str, int]:
    """Refuse an empty or repeated sequence list and (with ``check``) any sequence that does
    not open; returns the frame counts ``check`` found."""
    if not sequences:
        raise SequenceError("sweep: expected at least one sequence URI")
    seen: set[str] = set()
    for uri in sequences:
        if uri in seen:
            raise SequenceError(f"{uri}: listed twice (each sequence once)")
        seen.add(uri)
    counts: dict[str, int] = {}
    if check is not None:
        for uri in sequences:
            n = check(uri)
            if n is not None:
                counts[uri] = int(n)
    return counts


def check_counts(*, repeat: int = 1, max_frames: int | None = None,
                 timeout_s: float | None = None, workers: int | None = None,
                 trials: int | None = None, cpus_per_run: int | None = None,
                 parallel: int | None = None) -> None:
    """Refuse counts that would start runs doomed to fail or silently do nothing."""
    def positive_int(flag: str, value: object) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise SettingsError(f"{flag}: expected an integer >= 1, got {value!r}")

    positive_int("--repeat", repeat)
    if max_frames is not None:
        positive_int("--max-frames", max_frames)
    if workers is not None:
        positive_int("--workers", workers)
    if trials is not None:
        positive_int("--trials", trials)
    if cpus_per_run is not None:
        positive_int("--cpus-per-run", cpus_per_run)
    if parallel is not None:
        positive_int("--parallel", parallel)
    if timeout_s is not None and not (isinstance(timeout_s, (int, float))
                                      and math.isfinite(timeout_s) and timeout_s > 0):
        raise SettingsError(f"--timeout: expected a finite number of seconds > 0, "
                            f"got {timeout_s!r}")


@dataclass(frozen=True)
class SweepConfig:
    """What to sweep, how often, and where results go. ``launcher`` (None: this Python's
    ``vslam``) is the command prefix that starts each run; like ``max_frames`` and
    ``extra_args`` it is part of every run key. ``table_style`` is how the tables are written
    (``default`` or ``paper``: the paper's Tables I/II)."""

    sequences: tuple[str, ...]
    grid: Grid
    repeat: int = 1
    db: Path = Path("results.sqlite")
    out: Path = Path("sweep_out")
    max_frames: int | None = None
    timeout_s: float | None = 3600.0
    retry_failed: bool = False
    extra_args: tuple[str, ...] = field(default=())
    launcher: tuple[str, ...] | None = None
    table_style: str = "default"


@dataclass(frozen=True)
class SweepResult:
    """Counts and per-cell summaries after a sweep; ``elsewhere`` counts runs another live
    sweep on the same store was running (left to it, not in the tables yet)."""

    ran: int
    skipped: int
    failed: int
    cells: list[CellSummary]
    files: list[Path]
    elsewhere: int = 0


def write_tables(cells: Sequence[CellSummary], out: Path, style: str = "default") -> list[Path]:
    """Write ``summary.json`` and one Markdown/LaTeX table per (sequence, depth cutoff) in
    ``style`` (``default`` or ``paper``), and the flat CSV of every figure."""
    check_style(style)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "summary.json"]
    write_json_atomic(files[0], summary_json(cells))
    md_parts = []
    for i, ((seq, depth), group) in enumerate(sorted(tables_by_depth(cells).items())):
        md_parts.append(style_markdown(style, group, f"{seq} — ThDepth {depth}"))
        tex = out / f"table_{i}_thdepth{depth}.tex"
        tex.write_text(style_latex(style, group, seq, depth, i))
        files.append(tex)
    md = out / "tables.md"
    md.write_text("\n".join(md_parts))
    csv_path = out / "tables.csv"
    csv_path.write_text(render_csv(cells))
    return [*files, md, csv_path]


def _as_this_sweep_spells(rows: Sequence[RunRow], jobs: Sequence[RunJob]) -> list[RunRow]:
    """Rows with the settings as this sweep's grid spells them (matched by settings hash): a
    run resumed from an earlier sweep that wrote ``40.0`` or ``ThDepth`` joins this sweep's
    cells under this sweep's names, not as a table or CSV column of its own."""
    spelled = {j.key.settings_hash: j.settings_dict for j in jobs}
    return [dataclasses.replace(r, settings=dict(spelled.get(r.key.settings_hash,
                                                             r.settings)))
            for r in rows]


def run_sweep(
    config: SweepConfig,
    executor: Executor,
    validate: Callable[[Mapping[str, Value]], None] | None = validate_cell,
    on_outcome: Callable[[JobOutcome], None] | None = None,
    check_sequence: Callable[[str], int | None] | None = sequence_frames,
) -> SweepResult:
    """Validate every argument, cell and sequence first, claim and run the pending runs, then
    aggregate the finished rows of this sweep's keys."""
    check_counts(repeat=config.repeat, max_frames=config.max_frames,
                 timeout_s=config.timeout_s)
    check_style(config.table_style)
    if validate is not None:
        config.grid.validate(validate)
    frames = validate_sequences(config.sequences, check_sequence)
    jobs = make_jobs(config.sequences, config.grid.cells(), config.repeat,
                     config.out / "runs", config.max_frames, config.timeout_s,
                     config.extra_args, config.launcher, frames)
    with ResultsStore(config.db) as store:
        counts = run_jobs_counted(jobs, store, executor, config.retry_failed, on_outcome)
        wanted = {j.key for j in jobs}
        rows = [r for r in store.rows() if r.key in wanted and r.status in ("ok", "failed")]
    rows = _as_this_sweep_spells(rows, jobs)
    cells = summarize(rows)
    files = write_tables(cells, config.out, config.table_style)
    failed = sum(r.status == "failed" for r in rows)
    if counts.elsewhere:
        log.warning("%d run(s) are running in another sweep on %s; rerun later to include "
                    "them", counts.elsewhere, config.db)
    return SweepResult(counts.ran, counts.skipped, failed, cells, files, counts.elsewhere)


def as_dict(result: SweepResult) -> dict[str, Any]:
    """Small JSON-able summary of a sweep result for logs."""
    return {"ran": result.ran, "skipped": result.skipped, "failed": result.failed,
            "elsewhere": result.elsewhere, "cells": len(result.cells)}
