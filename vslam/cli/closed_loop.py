"""``vslam closed-loop``: the paper's closed-loop scenarios on the lemniscate (asphalt / soft
soil × no-NMPC / NMPC + SDNN / full), with a results table and JSON ``{"runs": [...]}``.

With ``--pose-source slam`` (the default) the synthetic world renders the stereo pair at the
robot's true camera pose at 20 Hz, the SLAM (``--settings``/``--set``, ORB-SLAM3 names) tracks
it, and its pose — mapped to the robot through the camera mounting, delivered after the SLAM's
real processing time — is what the NMPC and the safety barrier receive.

``--out DIR`` writes ``closed_loop.json`` plus one ``<terrain>_<config>.npz`` time series per
run (t, pose, ref, E, state, wheel_ref, wheel_meas, nmpc_ms), which ``vslam report`` plots.
A run that stopped on stale SLAM poses says why (``stop_explained``: the SLAM's processing
time that caused it, and the ``--slam-time-scale`` / ``--pose-timeout-s`` to rerun with).

``--monte-carlo N`` runs seeds ``--seed`` … ``--seed``+N−1 of every selected terrain × config
(terrain slip, INS noise, fault noise and, with SLAM, a fresh SLAM and camera noise per run)
on ``--workers`` processes or ``--executor ray``, and prints per cell the distribution of max
E (measured and true), P(barrier stop) with its Wilson 95 % interval, the other stops and the
worst seed; ``--out DIR`` writes ``monte_carlo.json``. With ``--pose-source slam`` a run takes
minutes."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from vslam.cli.common import emit_json, write_json_atomic
from vslam.errors import SettingsError

__all__ = ["monte_carlo_table", "register", "run_closed_loop_cli"]

_TERRAINS = ("asphalt", "soft-soil")
_CONFIGS = ("no-nmpc", "sdnn", "full")


def _positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0.0):
        raise SettingsError(f"--{name}: expected a number > 0, got {value}")
    return value


def _slam_settings(args: argparse.Namespace) -> Any:
    """The SLAM's settings: an ORB-SLAM3 file (``--settings``) plus ``--set`` overrides."""
    from vslam.slam.settings import Settings, apply_overrides, load_settings

    base = load_settings(args.settings) if args.settings else Settings()
    return apply_overrides(base, list(args.overrides))


def _check_nmpc(period_s: float, horizon: float, dt_ocp: float, period_ms: float) -> None:
    """The NMPC's horizon a whole number (>= 2) of OCP steps, its period whole ms."""
    ratio = horizon / dt_ocp
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 2:
        raise SettingsError(
            f"--horizon-s: expected an integer multiple (>= 2) of --dt-ocp={dt_ocp}, got {horizon}"
        )
    if abs(period_s / 1e-3 - round(period_s / 1e-3)) > 1e-6:
        raise SettingsError(f"--nmpc-period-ms: expected a whole number of ms, got {period_ms}")


def _margin(value: float | None) -> float | None:
    """``--barrier-margin`` checked (None: the pose source's own 2.45 sigma)."""
    margin = None if value is None else float(value)
    if margin is not None and not (math.isfinite(margin) and 0.0 <= margin < 0.2):
        raise SettingsError(f"--barrier-margin: expected a value in [0, 0.2) m, got {value}")
    return margin


def _gains(value: float | None) -> Any:
    """The closed loop's RSDNN gains with ``--rsdnn-ki`` (None: the default k_I)."""
    from control_loop.scenarios import CLOSED_LOOP_GAINS

    ki = CLOSED_LOOP_GAINS.ki if value is None else float(value)
    if not (math.isfinite(ki) and ki >= 0.0):
        raise SettingsError(f"--rsdnn-ki: expected a finite value >= 0, got {value}")
    return replace(CLOSED_LOOP_GAINS, ki=ki)


def _params(args: argparse.Namespace) -> Any:
    """The parsed flags as the library's :class:`control_loop.batch.ClosedLoopParams`."""
    from control_loop.batch import ClosedLoopParams

    laps = _positive("laps", float(args.laps))
    period_s = _positive("nmpc-period-ms", float(args.nmpc_period_ms)) / 1e3
    horizon = _positive("horizon-s", float(args.horizon_s))
    dt_ocp = _positive("dt-ocp", float(args.dt_ocp))
    _check_nmpc(period_s, horizon, dt_ocp, args.nmpc_period_ms)
    slam_settings = _slam_settings(args) if args.pose_source == "slam" else None
    pose_timeout = _positive("pose-timeout-s", float(args.pose_timeout_s))
    margin = _margin(args.barrier_margin)
    gains = _gains(args.rsdnn_ki)
    fault = None
    if args.fault is not None:
        from control_loop.faults import parse_fault

        fault = parse_fault(args.fault)
    return ClosedLoopParams.build(
        terrains=_TERRAINS if args.terrain == "all" else (args.terrain,),
        configs=_CONFIGS if args.config == "all" else (args.config,),
        pose_source=args.pose_source, laps=laps, seed=args.seed,
        nmpc_period_ms=args.nmpc_period_ms, horizon_s=horizon, dt_ocp=dt_ocp,
        solver=args.solver, predict_pose=args.predict_pose, pose_timeout_s=pose_timeout,
        barrier_margin=margin, gains=gains, fault=fault, slam_settings=slam_settings,
        slam_time_scale=float(args.slam_time_scale))


def _progress(console: Console, quiet: bool) -> Progress:
    """The runs' progress bars: on stderr, only on a terminal, gone when done."""
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=quiet or not console.is_terminal,
    )


def _result_console(console: Console, json_target: str | None, width: int) -> Console:
    """Where tables go: stderr when JSON is on stdout; pipes get ``width`` columns."""
    out_console = console if json_target == "-" else Console()
    if not out_console.is_terminal:  # pipes and captures: do not squeeze to 80 columns
        out_console = Console(width=width, stderr=out_console.stderr)
    return out_console


def run_closed_loop_cli(args: argparse.Namespace) -> int:
    """Run the selected scenarios, print the table, write JSON / time series."""
    from control_loop.batch import run_closed_loop_set

    params = _params(args)
    if args.monte_carlo is not None:
        return _monte_carlo_cli(args, params)
    for flag, value in (("workers", args.workers), ("executor", args.executor),
                        ("ray-address", args.ray_address)):
        if value is not None:
            raise SettingsError(f"--{flag}: only used with --monte-carlo N, got {value}")
    console = Console(stderr=True)
    recording = None
    if args.rerun:
        from reports.rerun_log import ClosedLoopRecording

        recording = ClosedLoopRecording(Path(args.rerun))
    with _progress(console, args.quiet) as progress:

        def task(terrain: str, config: str) -> Any:
            tid = progress.add_task(f"{terrain} / {config}", total=1.0)
            return lambda t, t_end: progress.update(tid, completed=min(t / t_end, 1.0))

        try:
            report = run_closed_loop_set(params, progress=task, on_run=None if recording is None
                                         else recording.log_run)
        finally:
            if recording is not None:
                recording.close()
    print_table(_result_console(console, args.json, 160), report)
    if args.json:
        emit_json(args.json, report.runs_json())
    if args.out:
        report.save(Path(args.out))
    return 0


def _monte_carlo_cli(args: argparse.Namespace, cl: Any) -> int:
    """``--monte-carlo N``: parse into the library's settings, run, print the table, save."""
    from control_loop.monte_carlo import (
        McProgress,
        MonteCarloParams,
        RunOptions,
        check_ray_address,
        run_monte_carlo,
    )

    if args.rerun:
        raise SettingsError(f"--rerun: one recording per run, not with --monte-carlo, got "
                            f"{args.rerun}")
    executor = args.executor or "local"
    if args.ray_address is not None and executor != "ray":
        raise SettingsError(f"--ray-address: only used with --executor ray, got "
                            f"{args.ray_address}")
    params = MonteCarloParams(
        n=args.monte_carlo, seed=args.seed, terrains=cl.terrains, configs=cl.configs,
        workers=2 if args.workers is None else args.workers, executor=executor,
        ray_address=args.ray_address,
    )
    if params.executor == "ray" and params.ray_address:
        check_ray_address(params.ray_address)  # before any display: one line, exit 2
    out = Path(args.out) if args.out else None
    if out is not None:
        if out.exists() and not out.is_dir():
            raise SettingsError(f"--out: expected a folder, got the file {out}")
        out.mkdir(parents=True, exist_ok=True)
    options = RunOptions(
        pose_source=args.pose_source, laps=cl.laps, horizon_s=cl.nmpc.horizon_s,
        dt_ocp=cl.nmpc.dt_ocp, nmpc_period_s=cl.scheduler.nmpc_period_s, solver=args.solver,
        predict_pose=args.predict_pose, pose_timeout_s=cl.safety.pose_timeout_s,
        rsdnn_ki=args.rsdnn_ki, fault=args.fault, slam_settings=cl.slam_settings,
        slam_time_scale=cl.slam_time_scale,
    )
    console = Console(stderr=True)
    total = len(cl.terrains) * len(cl.configs) * params.n
    with _progress(console, args.quiet) as progress:
        overall = progress.add_task(f"monte carlo: 0/{total} runs", total=total)
        tasks: dict[int, Any] = {}
        finished = 0

        def on_progress(ev: McProgress) -> None:
            nonlocal finished
            s = ev.spec
            if ev.run is not None:
                finished += 1
                progress.update(overall, completed=finished,
                                description=f"monte carlo: {finished}/{total} runs")
                if s.index in tasks:
                    progress.remove_task(tasks.pop(s.index))
                return
            if s.index not in tasks:
                tasks[s.index] = progress.add_task(
                    f"  {s.terrain} / {s.config} seed {s.seed}", total=1.0)
            progress.update(tasks[s.index], completed=ev.fraction)

        result = run_monte_carlo(params, options, on_progress=on_progress)
    out_console = _result_console(console, args.json, 200)  # room for the whole table
    out_console.print(monte_carlo_table(result))
    for r in result.runs:
        if r.stop_explained:
            out_console.print(f"{r.terrain} / {r.config} seed {r.seed}: {r.stop_explained}",
                              markup=False, highlight=False)
    if args.json:
        emit_json(args.json, result.to_json())
    if out is not None:
        write_json_atomic(out / "monte_carlo.json", result.to_json())
    return 0


def _dist(d: Any) -> str:
    """mean / p50 / p95 / max of a Distribution, in m."""
    if d.n == 0:
        return "–"
    return f"{d.mean:.3f} / {d.p50:.3f} / {d.p95:.3f} / {d.max:.3f}"


def monte_carlo_table(result: Any) -> Table:
    """The Monte-Carlo summary as a rich table (one row per terrain × config)."""
    st = result.settings
    seeds = st.get("seeds") or []
    span = f"seeds {seeds[0]}–{seeds[-1]}" if seeds else ""
    table = Table(title=(
        f"Closed loop, Monte Carlo: {st.get('n')} runs per cell ({span}), pose source "
        f"{st.get('pose_source')}, {st.get('laps')} laps; E in m as mean / p50 / p95 / max; "
        f"O = 0.4 m"))
    for col in ("terrain", "config", "max E (measured)", "max E (true)",
                "max path dev. (true)", "P(barrier stop) [95 % CI]", "other stops",
                "worst (seed: true E)"):
        left = col in ("terrain", "config", "other stops")
        table.add_column(col, justify="left" if left else "right", no_wrap=not left)
    for c in result.cells:
        lo, hi = c.p_barrier_ci95
        others = ", ".join(f"{k} ×{v}" for k, v in c.other_stops.items()) or "–"
        worst = "–" if c.worst_seed is None else f"{c.worst_seed}: {c.worst_max_E_true:.3f}"
        table.add_row(
            c.terrain, c.config, _dist(c.max_E), _dist(c.max_E_true),
            _dist(c.max_path_dev_true),
            f"{c.barrier_stops}/{c.n} = {c.p_barrier:.2f} [{lo:.2f}, {hi:.2f}]",
            others, worst,
        )
    return table


#: The CLI table's columns (of ``control_loop.report.TABLE_HEADERS``).
_COLUMNS = ("terrain", "config", "outcome", "max E (m)", "RMS E (m)", "min margin (m)",
            "capped (s)", "wheel RMSE (rad/s)", "NMPC p50/p99 (ms)", "×real time",
            "pose APE (m)")


def print_table(console: Console, report: Any) -> None:
    """The runs of a ``ClosedLoopReport`` as a rich table, then why any stopped on stale poses."""
    from control_loop.report import table_cells

    table = Table(title=f"Closed loop on the lemniscate (E = ‖x_msr − xʳ‖, "
                        f"O = {report.barrier_O:g} m)")
    for col in _COLUMNS:
        table.add_column(
            col, justify="left" if col in ("terrain", "config", "outcome") else "right"
        )
    for r in report.runs:
        cells = table_cells(r)
        cells["outcome"] = (f"[green]{cells['outcome']}[/]" if r.completed
                            else f"[red]{cells['outcome']}[/]")
        table.add_row(*(cells[c] for c in _COLUMNS))
    console.print(table)
    for r in report.runs:
        if r.stop_explained:
            console.print(f"{r.terrain} / {r.config}: {r.stop_explained}", markup=False,
                          highlight=False)


def register(subparsers: Any) -> None:
    """Add the ``closed-loop`` subcommand."""
    p = subparsers.add_parser(
        "closed-loop",
        help="run the paper's closed-loop scenarios (lemniscate, asphalt/soft soil)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_scenario_args(p)
    _add_pose_args(p)
    _add_controller_args(p)
    _add_fault_and_monte_carlo_args(p)
    _add_output_args(p)
    p.set_defaults(func=run_closed_loop_cli)


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    """``closed-loop`` flags: terrain, controller configuration and pose source."""
    p.add_argument(
        "--terrain", choices=(*_TERRAINS, "all"), default="all", help="terrain (default all)"
    )
    p.add_argument(
        "--config",
        choices=(*_CONFIGS, "all"),
        default="all",
        help="no-nmpc: analytic wheel references; sdnn: NMPC + SDNN without the "
        "adaptive law; full: NMPC + RSDNN (default all)",
    )
    p.add_argument(
        "--pose-source",
        choices=("slam", "ins", "truth"),
        default="slam",
        help="pose fed to NMPC and supervisor: slam (stereo SLAM on the rendered synthetic "
        "world, real processing delay), ins (INS-like noise at 20 Hz) or truth (default slam)",
    )


def _add_pose_args(p: argparse.ArgumentParser) -> None:
    """``closed-loop`` flags: the SLAM's settings and delay, and the supervisor's pose margins."""
    p.add_argument("--settings", default=None,
                   help="ORB-SLAM3 stereo settings file for --pose-source slam")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a SLAM setting by its ORB-SLAM3 name (repeatable)")
    p.add_argument("--slam-time-scale", type=float, default=1.0,
                   help="scale the SLAM's measured processing delay (1 = this machine's real "
                   "delay; 0.5 emulates a computer twice as fast)")
    p.add_argument("--barrier-margin", type=float, default=None, metavar="M",
                   help="brake at E >= O - M so the true error stays below O when the pose is "
                   "off by up to M m (default: 2.45 x the pose source's declared sigma: truth 0, "
                   "INS 0.087 m, SLAM 0.073 m; 0 = the paper's barrier on the measured E)")
    p.add_argument("--pose-timeout-s", type=float, default=0.5,
                   help="supervisor brakes when the newest pose is older than this (default "
                   "0.5 s = 10 missed 20 Hz updates; SLAM poses arrive 0.05-0.25 s late here)")


def _add_controller_args(p: argparse.ArgumentParser) -> None:
    """``closed-loop`` flags: lap count, NMPC, low-level gain and seed."""
    p.add_argument("--laps", type=float, default=1.0, help="laps of the lemniscate (default 1)")
    p.add_argument(
        "--nmpc-period-ms", type=float, default=1.0, help="NMPC period in ms (default 1)"
    )
    p.add_argument("--horizon-s", type=float, default=4.0, help="NMPC horizon (default 4 s)")
    p.add_argument("--dt-ocp", type=float, default=0.2, help="NMPC step (default 0.2 s)")
    p.add_argument(
        "--solver",
        choices=("rti", "ipopt"),
        default="rti",
        help="rti: one compiled Gauss-Newton SQP step per call; ipopt: converged "
        "(slow; use a longer --nmpc-period-ms)",
    )
    p.add_argument(
        "--predict-pose",
        action="store_true",
        help="propagate the 20 Hz pose with wheel odometry instead of holding it",
    )
    p.add_argument(
        "--rsdnn-ki",
        type=float,
        default=None,
        help="RSDNN integral gain in rpm per rad (default 1000; 0 = the paper's law exactly; "
        "the integral term is not in the paper: it lets 'no-nmpc' finish on asphalt, see "
        "control_loop.scenarios.CLOSED_LOOP_GAINS)",
    )
    p.add_argument("--seed", type=int, default=0, help="terrain / noise seed (default 0)")


def _add_fault_and_monte_carlo_args(p: argparse.ArgumentParser) -> None:
    """``closed-loop`` flags: an injected pose fault and the Monte-Carlo runs."""
    p.add_argument("--fault", metavar="KIND@T", default=None,
                   help="inject a pose fault from T seconds on: nan, inf, -inf, spike, jump, "
                   "frozen, frozen-future, stop, delay, drift, noise (e.g. frozen@20; see "
                   "control_loop.faults); the JSON gains fault and detected_at_s")
    p.add_argument("--monte-carlo", type=int, metavar="N", default=None,
                   help="run N seeds (--seed, --seed+1, ...) of each terrain x config and "
                   "print max E / true E distributions, P(barrier stop) with a Wilson 95 %% "
                   "interval, other stops and the worst seed; --out DIR writes "
                   "monte_carlo.json (with --pose-source slam each run takes minutes)")
    p.add_argument("--workers", type=int, metavar="K", default=None,
                   help="--monte-carlo: local worker processes (default 2)")
    p.add_argument("--executor", choices=("local", "ray"), default=None,
                   help="--monte-carlo: local process pool or Ray tasks (default local)")
    p.add_argument("--ray-address", metavar="HOST:PORT", default=None,
                   help="--executor ray: an existing Ray cluster (default: a local Ray)")


def _add_output_args(p: argparse.ArgumentParser) -> None:
    """``closed-loop`` flags: JSON, the result folder, the Rerun recording and the progress bar."""
    p.add_argument(
        "--json",
        metavar="FILE",
        default=None,
        help="write {\"runs\": [...]} to FILE ('-' = stdout)",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="write closed_loop.json and per-run .npz time series to DIR",
    )
    p.add_argument("--rerun", metavar="FILE.rrd", default=None,
                   help="write a Rerun recording (robot, reference, SLAM poses, camera images, "
                   "map points)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
