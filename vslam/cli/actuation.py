"""``vslam actuation``: the paper's Table III — wheel-speed step tracking of the model-free
RAC, model-based RAC + NN, SDNN and RSDNN on the black-box drive (nominal and
out-of-distribution conditions); prints the table, optionally writes JSON."""

from __future__ import annotations

import argparse
import math

__all__ = ["register"]


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``actuation`` subcommand."""
    p = subparsers.add_parser(
        "actuation",
        help="actuation-level controller comparison (Table III)",
        description=__doc__,
    )
    p.add_argument("--json", metavar="FILE", help="write results as JSON ('-' for stdout)")
    p.add_argument("--duration", type=float, default=15.0, help="seconds per run (default 15)")
    p.add_argument(
        "--step", type=float, default=0.6, help="wheel-speed step (rad/s, default 0.6 = 0.3 m/s)"
    )
    p.add_argument(
        "--E",
        type=float,
        default=0.2,
        dest="E",
        help="pose error held at the barrier (m, default 0.2)",
    )
    p.add_argument(
        "--conditions",
        default="all",
        help="comma list of nominal,hot-oil,heavy-turn,hot-oil+heavy-turn or 'all'",
    )
    p.add_argument(
        "--noise",
        type=float,
        default=None,
        help="wheel-speed sensor noise σ (rad/s, default 0.005; see control_loop.sensors)",
    )
    p.add_argument(
        "--quantum",
        type=float,
        default=None,
        help="wheel-speed quantisation (rad/s, default 0.1 motor rpm ≈ 0.0021; 0 = none)",
    )
    p.add_argument(
        "--delay", type=float, default=None, help="sensor transport delay (s, default 0.003)"
    )
    p.add_argument(
        "--ideal-sensor",
        action="store_true",
        help="perfect instantaneous sensor and unquantised rpm commands (idealised loop)",
    )
    p.add_argument(
        "--rsdnn-ki",
        type=float,
        default=0.0,
        help="RSDNN integral gain in rpm per rad (default 0 = the paper's law; not in the "
        "paper, see control_loop.rsdnn)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from control_loop.actuation import (
        DEFAULT_CONDITIONS,
        ActuationSettings,
        render_table,
        report_to_json,
        run_actuation,
    )
    from control_loop.rsdnn import RsdnnGains
    from control_loop.sensors import CommandModel, SensorModel
    from vslam.cli.common import emit_json
    from vslam.errors import ControlError

    by_name = {c.name: c for c in DEFAULT_CONDITIONS}
    if args.conditions == "all":
        conds = DEFAULT_CONDITIONS
    else:
        names = [n.strip() for n in args.conditions.split(",") if n.strip()]
        bad = [n for n in names if n not in by_name]
        if bad or not names:
            raise ControlError(
                f"--conditions: unknown {bad or names}; expected some of "
                f"{', '.join(by_name)} or 'all'"
            )
        conds = tuple(by_name[n] for n in names)
    if not math.isfinite(args.rsdnn_ki) or args.rsdnn_ki < 0:
        raise ControlError(f"--rsdnn-ki: expected a finite value >= 0, got {args.rsdnn_ki}")
    for flag, val in (("--duration", args.duration), ("--step", args.step), ("--E", args.E)):
        if not math.isfinite(val) or val <= 0:
            raise ControlError(f"{flag}: expected a finite value > 0, got {val}")
    for flag, opt in (
        ("--noise", args.noise),
        ("--quantum", args.quantum),
        ("--delay", args.delay),
    ):
        if opt is not None and (not math.isfinite(opt) or opt < 0):
            raise ControlError(f"{flag}: expected a finite value >= 0, got {opt}")
    base = SensorModel.ideal() if args.ideal_sensor else SensorModel()
    sensor = SensorModel(
        base.noise_std if args.noise is None else args.noise,
        base.quantum if args.quantum is None else args.quantum,
        base.delay if args.delay is None else args.delay,
    )
    command = CommandModel(quantum=0.0) if args.ideal_sensor else CommandModel()
    settings = ActuationSettings(
        step_speed=args.step,
        duration=args.duration,
        E=args.E,
        seed=args.seed,
        conditions=conds,
        sensor=sensor,
        command=command,
    )
    console = Console(stderr=args.json == "-")
    with console.status("simulating") as status:
        report = run_actuation(
            settings,
            progress=lambda msg: status.update(msg),
            rsdnn_gains=RsdnnGains(ki=args.rsdnn_ki),
        )
    console.print(
        render_table(report.controllers, f"Table III (mean over {len(conds)} conditions)")
    )
    for name, rows in report.per_condition.items():
        console.print(render_table(rows, name))
    if args.json:
        emit_json(args.json, report_to_json(report))
    return 0
