"""``vslam sweep``: grid-tune the SLAM over sequences and print the paper's tables."""

from __future__ import annotations

import argparse
import logging
import os
import shlex
from pathlib import Path
from typing import Any

from vslam.errors import SettingsError

__all__ = ["register"]

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``sweep`` subcommand."""
    p = sub.add_parser(
        "sweep",
        help="grid-tune the SLAM (paper: nFeatures × iniThFAST × ThDepth) and print tables",
        description="Run one `vslam run` per grid cell × sequence × repetition, store every "
        "figure in SQLite (resumable), and write the paper's tables (Markdown, CSV, LaTeX), "
        "summary.json and a Pareto plot to --out.",
    )
    p.add_argument("sequences", nargs="+", metavar="SEQUENCE", help="sequence URIs")
    p.add_argument("--grid", default="paper", help="'paper' (12 cells) or a grid YAML file")
    p.add_argument("--repeat", type=int, default=1, help="repetitions per cell (default 1)")
    p.add_argument("--workers", type=int, default=None,
                   help="concurrent runs for the local executor (default: floor(CPUs / "
                   "--cpus-per-run); when given, --workers wins over --cpus-per-run)")
    p.add_argument("--cpus-per-run", type=int, default=2, metavar="N",
                   help="CPUs one run uses (default 2: tracking + mapping + BA); each Ray task "
                   "reserves N CPUs, the local pool runs floor(CPUs / N) at once")
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    p.add_argument("--ray-address", default=None,
                   help="Ray cluster address, e.g. HEAD:6379 (default: a local Ray)")
    p.add_argument("--ship-data", action="store_true",
                   help="with --executor ray: put each non-synthetic sequence folder into "
                   "Ray's object store once (else it must exist at the same path on every "
                   "node)")
    p.add_argument("--ship-data-max-mb", type=float, default=2048.0, metavar="MB",
                   help="--ship-data refuses a sequence larger than this (default 2048 MiB)")
    p.add_argument("--db", type=Path, default=None,
                   help="results store (default OUT/results.sqlite)")
    p.add_argument("--out", type=Path, default=Path("sweep_out"))
    p.add_argument("--max-frames", type=int, default=None, help="passed to every run")
    p.add_argument("--timeout", type=float, default=3600.0, help="per-run timeout (s)")
    p.add_argument("--retry-failed", action="store_true", help="re-run cells stored as failed")
    p.add_argument("--search", choices=("grid", "optuna"), default="grid")
    p.add_argument("--trials", type=int, default=20, help="optuna trials (with --search optuna)")
    p.add_argument("--objective", default="ape_odom_mm", help="optuna objective column")
    p.add_argument("--objectives", default=None, metavar="A,B",
                   help="with --search optuna: a multi-objective search (NSGA-II), e.g. "
                   "ape,cpu or ape,fps (ape/cpu minimised, fps maximised); writes the Pareto "
                   "front to OUT/pareto.md, pareto.csv, pareto.png")
    p.add_argument("--parallel", type=int, default=1, metavar="K",
                   help="with --search optuna: trials in flight at once (ask/tell; the "
                   "study is stored in optuna.sqlite beside the results store, so a killed "
                   "search resumes; default 1)")
    p.add_argument("--no-plot", action="store_true", help="skip the Pareto plot")
    p.add_argument("--table-style", choices=("default", "paper"), default="default",
                   help="'default': every figure (APE against the INS and exact truth, "
                   "loops, fps); 'paper': the paper's Tables I/II exactly (7 columns, rows by "
                   "FAST then nFeat, its LaTeX layout). Either way mean ± std over "
                   "repetitions, best marked only when Welch's t-test (p < 0.05, one-sided) "
                   "separates it from the runner-up, else the footnote says tie")
    p.add_argument("--realtime", action="store_true",
                   help="every run replays at the camera's rate (vslam run --realtime): a "
                   "cell that costs more CPU drops more frames; part of every run key")
    p.add_argument("--realtime-speed", type=float, default=None, metavar="X",
                   help="with --realtime: X times the camera's rate (default 1.0)")
    p.add_argument("--deterministic", action="store_true",
                   help="every run is vslam run --deterministic: repetitions differ only by "
                   "their seed (grid sweeps only)")
    p.add_argument("--launcher", default=None, metavar="CMD",
                   help="command prefix that starts each run, e.g. 'docker run IMG vslam' "
                   "(default: this Python's vslam); part of every run key")
    p.set_defaults(func=run)


def _executor(args: argparse.Namespace):
    from tuning.runner import LocalExecutor, RayExecutor

    if args.executor == "ray":
        return RayExecutor(address=args.ray_address, cpus_per_run=args.cpus_per_run,
                           ship_data=args.ship_data,
                           ship_max_bytes=int(args.ship_data_max_mb * 2**20),
                           max_in_flight=args.parallel if args.search == "optuna" else None)
    return LocalExecutor(workers=args.workers)


def _check_cluster_args(args: argparse.Namespace) -> None:
    """``--cpus-per-run`` and ``--ship-data`` checked (sizes included) before any run; the
    local pool's workers resolved from the CPUs (``--workers`` wins)."""
    from tuning.runner import check_ship_sizes, local_workers

    if args.ship_data and args.executor != "ray":
        raise SettingsError("--ship-data: only with --executor ray (local runs read the "
                            "sequence in place)")
    if not (args.ship_data_max_mb > 0 and args.ship_data_max_mb < float("inf")):
        raise SettingsError(f"--ship-data-max-mb: expected a finite number > 0, got "
                            f"{args.ship_data_max_mb!r}")
    if args.ship_data:
        check_ship_sizes(args.sequences, int(args.ship_data_max_mb * 2**20))
    if args.executor == "local":
        args.workers = local_workers(args.cpus_per_run, args.workers, os.cpu_count())
    elif args.workers is not None:
        log.warning("--workers %d is for --executor local; on Ray each node takes as many "
                    "runs as its CPUs / --cpus-per-run", args.workers)


def _objectives(args: argparse.Namespace) -> tuple[str, ...] | None:
    """``--objectives`` parsed and checked before any run (None: one ``--objective``)."""
    from tuning.search import parse_objectives

    if args.objectives is None:
        if args.parallel != 1 and args.search != "optuna":
            raise SettingsError("--parallel: only with --search optuna (a grid sweep keeps "
                                "--workers runs in flight)")
        return None
    if args.search != "optuna":
        raise SettingsError("--objectives: only with --search optuna")
    objectives = parse_objectives(args.objectives)
    if len(objectives) < 2:
        raise SettingsError(f"--objectives: expected two or more, e.g. ape,cpu, got "
                            f"{args.objectives!r} (one objective: --objective)")
    return objectives


def _launcher(text: str | None) -> tuple[str, ...] | None:
    """``--launcher`` split like a shell would (None: the default launcher)."""
    if text is None:
        return None
    try:
        parts = tuple(shlex.split(text))
    except ValueError as err:
        raise SettingsError(f"--launcher: expected a shell-quoted command ({err})") from err
    if not parts:
        raise SettingsError("--launcher: expected a command, got an empty string")
    return parts


def _realtime_args(args: argparse.Namespace) -> tuple[str, ...]:
    """The run arguments ``--realtime [--realtime-speed X]`` adds to every run, in one
    canonical spelling (``--realtime`` = ``--realtime-speed 1``: one run key); checked here,
    before any run starts."""
    from vslam.cli.run import realtime_speed

    speed = realtime_speed(args.realtime, args.realtime_speed)
    if speed is None:
        return ()
    if args.search == "optuna":
        raise SettingsError("--realtime: not available with --search optuna (grid sweeps only)")
    if args.executor == "local" and args.workers > 1:
        log.warning("--realtime with --workers %d: concurrent runs share the CPU, so a run's "
                    "dropped frames depend on the runs beside it; --workers 1 gives each run "
                    "the machine", args.workers)
    return ("--realtime", "--realtime-speed", repr(speed))


def _checked_args(args: argparse.Namespace) -> tuple[tuple[str, ...] | None,
                                                     tuple[str, ...] | None, tuple[str, ...]]:
    """Every count and flag checked before any run: (objectives, launcher, run arguments);
    the local pool's workers resolved (a search's pool has --parallel slots)."""
    from tuning.sweep import check_counts

    check_counts(repeat=args.repeat, max_frames=args.max_frames, timeout_s=args.timeout,
                 workers=args.workers if args.executor == "local" else None,
                 trials=args.trials if args.search == "optuna" else None,
                 cpus_per_run=args.cpus_per_run, parallel=args.parallel)
    objectives = _objectives(args)
    workers_given = args.workers
    _check_cluster_args(args)
    if args.search == "optuna" and args.executor == "local":
        if workers_given is not None and workers_given != args.parallel:
            log.warning("--workers %d: a search keeps --parallel %d runs in flight",
                        workers_given, args.parallel)
        args.workers = args.parallel  # the pool's slots bound the trials in flight
    if args.deterministic and (args.search == "optuna" or args.realtime):
        raise SettingsError("--deterministic: grid sweeps only, not with --search optuna or "
                            "--realtime (a real-time replay cannot repeat)")
    det = ("--deterministic",) if args.deterministic else ()
    return objectives, _launcher(args.launcher), _realtime_args(args) + det


def _total_runs(args: argparse.Namespace, spec: object, sequences: tuple[str, ...]) -> int:
    """How many runs the grid or search makes; a grid with ranges (or a search without)
    refused, a grid's cells (a search's fixed values and range ends) validated."""
    from tuning.grid import Grid, SearchSpace

    if args.search == "optuna":
        if not isinstance(spec, SearchSpace):
            raise SettingsError(f"{args.grid}: --search optuna needs ranges ({{low:, high:}})")
        _validated(args.grid, spec)
        return args.trials * len(sequences) * args.repeat
    if not isinstance(spec, Grid):
        raise SettingsError(f"{args.grid}: has ranges; use --search optuna")
    _validated(args.grid, spec)
    return len(spec) * len(sequences) * args.repeat


def _validated(grid: str, spec: Any) -> None:
    """Every cell of a grid (a search's fixed values and range ends) checked by the SLAM's
    validator; a refusal names the grid file."""
    from tuning.sweep import validate_cell

    try:
        spec.validate(validate_cell)
    except SettingsError as err:
        raise SettingsError(f"{grid}: {err}") from None


def _print_front(console: Any, res: Any, out: Path, plot: bool) -> None:
    """A multi-objective search's Pareto front: written to ``out`` and listed."""
    from tuning.search import write_front

    write_front(res, out, plot=plot)
    console.print(f"Pareto front ({len(res.front)} of {len(res.trials)} trials, "
                  f"{', '.join(res.objectives)}):")
    for t in res.front:
        cell = ", ".join(f"{k}={v}" for k, v in sorted(t.settings.items()))
        vals = ", ".join(f"{o}={v:.4g}" for o, v in zip(res.objectives, t.values, strict=True))
        console.print(f"  trial {t.number}: {vals}  ({cell})")


def run(args: argparse.Namespace) -> int:
    """Run the sweep (or search) and print the tables."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from tuning.grid import SearchSpace, load_grid
    from tuning.paper_table import style_rich
    from tuning.search import run_search
    from tuning.sweep import SweepConfig, run_sweep, sequence_frames, validate_cell, write_tables
    from tuning.tables import tables_by_depth

    console = Console(stderr=True)
    objectives, launcher, extra_args = _checked_args(args)
    spec = load_grid(args.grid)
    db = args.db or args.out / "results.sqlite"
    executor = _executor(args)
    sequences = tuple(args.sequences)
    total = _total_runs(args, spec, sequences)
    with Progress("[progress.description]{task.description}", BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn(), console=console,
                  disable=not console.is_terminal) as progress:
        task = progress.add_task("sweep", total=total)

        def tick(outcome: object) -> None:
            progress.advance(task)

        if isinstance(spec, SearchSpace):
            res = run_search(spec, sequences, args.trials, executor, db, args.out,
                             args.objective, args.repeat, args.max_frames,
                             validate=validate_cell, on_outcome=tick, timeout_s=args.timeout,
                             launcher=launcher, check_sequence=sequence_frames,
                             objectives=objectives, parallel=args.parallel)
            cells = res.cells
            write_tables(cells, args.out, args.table_style)
        else:
            cfg = SweepConfig(sequences, spec, args.repeat, db, args.out, args.max_frames,
                              args.timeout, args.retry_failed, extra_args=extra_args,
                              launcher=launcher, table_style=args.table_style)
            result = run_sweep(cfg, executor, validate=None, on_outcome=tick,
                               check_sequence=sequence_frames)
            cells = result.cells
            console.print(f"ran {result.ran}, skipped {result.skipped} finished, "
                          f"{result.elsewhere} running elsewhere, {result.failed} failed "
                          f"(store: {db})")
    out_console = Console()
    if not out_console.is_terminal:  # pipes and logs: do not squeeze the tables to 80 columns
        out_console = Console(width=160)
    for (seq, depth), group in sorted(tables_by_depth(cells).items()):
        out_console.print(style_rich(args.table_style, group, f"{seq} — ThDepth {depth}"))
    if args.search == "optuna" and objectives is not None:
        _print_front(out_console, res, args.out, plot=not args.no_plot)
    elif not args.no_plot:
        from reports.plots import pareto_plot

        pareto_plot(cells, args.out / "pareto.png")
    console.print(f"tables and summary.json in {args.out}/")
    return 0
