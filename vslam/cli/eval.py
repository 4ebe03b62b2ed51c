"""``vslam eval ape|rpe|kitti-drift REF EST``: trajectory metrics equal to evo 1.38.1.

REF and EST are trajectory URIs (``vslam.io.read_trajectory``: TUM, KITTI, EuRoC CSV,
``bag:PATH#TOPIC``). Two KITTI pose files are paired by index, as evo does (they carry no
stamps); anything else is associated by nearest stamp (``--t-max-diff``, ``--t-offset``) or
by linear interpolation (``--interpolate``). ``--json PATH|-`` writes the result keys; without
it a small table is printed.
"""

from __future__ import annotations

import argparse
import logging
from typing import TYPE_CHECKING, Any

from vslam.cli.common import emit_json
from vslam.io.kitti_poses import is_stampless
from vslam.io.trajectories import parse_uri, read_trajectory
from vslam.metrics import (
    ALIGN_METHODS,
    DELTA_UNITS,
    RELATIONS,
    AssociationSettings,
    DriftResult,
    MetricResult,
    ape,
    kitti_drift,
    rpe,
)

if TYPE_CHECKING:
    from vslam.trajectory import Trajectory

__all__ = ["register", "run_eval"]

log = logging.getLogger(__name__)

_UNITS = {"trans": "m", "rot-deg": "deg", "rot-rad": "rad", "rot-part": "", "full": ""}
_ALIGN_TITLE = {"none": "not aligned", "se3": "SE(3) Umeyama alignment",
                "sim3": "Sim(3) Umeyama alignment", "scale": "scale corrected",
                "origin": "origin alignment", "posyaw": "4-DoF (x, y, z, yaw) alignment"}


def _common(p: argparse.ArgumentParser) -> None:
    """Arguments shared by every metric."""
    p.add_argument("ref", metavar="REF", help="reference trajectory URI (e.g. gt.txt, "
                   "kitti:poses.txt, euroc:data.csv, bag:run.bag#/gt)")
    p.add_argument("est", metavar="EST", help="estimated trajectory URI")
    p.add_argument("--align", choices=ALIGN_METHODS, default="none",
                   help="alignment of EST onto REF (default: none)")
    p.add_argument("--n-to-align", type=int, default=-1, metavar="N",
                   help="align using the first N associated poses (default -1: all)")
    p.add_argument("--t-max-diff", type=float, default=0.01, metavar="S",
                   help="max |Δt| (s) for associating stamps (default 0.01)")
    p.add_argument("--t-offset", type=float, default=0.0, metavar="S",
                   help="offset (s) added to EST stamps for association (default 0)")
    p.add_argument("--interpolate", action="store_true",
                   help="interpolate the longer trajectory at the matched stamps (linear/slerp)")
    p.add_argument("--json", metavar="PATH|-", default=None,
                   help="write the result as JSON to PATH (or - for stdout)")


def register(subparsers: Any) -> None:
    """Add ``vslam eval`` with its ``ape``, ``rpe`` and ``kitti-drift`` subcommands."""
    p = subparsers.add_parser("eval", help="APE / RPE / KITTI drift of a trajectory (evo-equal)",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="metric", metavar="METRIC")
    sub.required = True
    pa = sub.add_parser("ape", help="absolute pose error")
    _common(pa)
    pa.add_argument("--relation", choices=RELATIONS, default="trans",
                    help="pose relation (default trans)")
    pr = sub.add_parser("rpe", help="relative pose error")
    _common(pr)
    pr.add_argument("--relation", choices=RELATIONS, default="trans",
                    help="pose relation (default trans)")
    pr.add_argument("--delta", type=float, default=1.0, help="pair distance (default 1)")
    pr.add_argument("--unit", choices=DELTA_UNITS, default="frames",
                    help="unit of --delta (default frames)")
    pr.add_argument("--all-pairs", action="store_true",
                    help="all pairs at distance delta instead of consecutive ones")
    pr.add_argument("--delta-tol", type=float, default=0.1,
                    help="relative tolerance of all-pairs deltas in m/deg/rad (default 0.1)")
    pr.add_argument("--pairs-from-reference", action="store_true",
                    help="choose pairs on REF's path instead of EST's (evo's default is EST)")
    pk = sub.add_parser("kitti-drift",
                        help="KITTI benchmark drift: %% and deg/100 m over 100..800 m segments")
    _common(pk)
    for q in (pa, pr, pk):
        q.set_defaults(func=run_eval)


def _settings(args: argparse.Namespace, ref: Trajectory, est: Trajectory
              ) -> AssociationSettings:
    """Association settings from the CLI: two KITTI pose files pair by index, as evo does,
    unless both have stamps (a ``<stem>_times.txt`` beside each): then by time, so an estimate
    that lost frames is not paired pose k with pose k."""
    both_kitti = all(parse_uri(u).fmt == "kitti" and parse_uri(u).fragment is None
                     for u in (args.ref, args.est))
    if both_kitti and not (is_stampless(ref) or is_stampless(est)):
        log.info("REF and EST are KITTI pose files with times files: pairing by time "
                 "(evo would pair them by index)")
    elif both_kitti:
        log.info("REF and EST are KITTI pose files: pairing poses by index (as evo)")
        return AssociationSettings(method="index")
    return AssociationSettings(max_diff=args.t_max_diff, t_offset=args.t_offset,
                               method="interpolate" if args.interpolate else "nearest")


def _print_metric(res: MetricResult) -> None:
    """A small rich table of the statistics."""
    from rich.console import Console
    from rich.table import Table

    unit = _UNITS.get(res.relation, "")
    title = f"{res.metric.upper()} w.r.t. {res.relation}" + (f" ({unit})" if unit else "")
    if res.metric == "rpe":
        title += f", delta {res.delta:g} {res.unit}" + (", all pairs" if res.all_pairs else "")
    caption = f"{_ALIGN_TITLE[res.align]}; {res.stats.pairs} pairs"
    table = Table(title=title, caption=caption, min_width=max(len(title), len(caption)) + 2)
    table.add_column("stat")
    table.add_column("value", justify="right")
    for key in ("rmse", "mean", "median", "std", "min", "max", "sse"):
        table.add_row(key, f"{getattr(res.stats, key):.6f}")
    if res.align in ("sim3", "scale"):
        table.add_row("scale", f"{res.scale:.6f}")
    Console().print(table)


def _print_drift(res: DriftResult) -> None:
    """Per segment length and mean KITTI drift."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title="KITTI drift", caption=f"{_ALIGN_TITLE[res.align]}; "
                  f"{res.segments} segments")
    for col in ("length (m)", "segments", "trans (%)", "rot (deg/100 m)"):
        table.add_column(col, justify="right")
    for length, c, t, r in zip(res.lengths, res.per_length_segments, res.per_length_pct,
                               res.per_length_deg_per_100m, strict=True):
        table.add_row(f"{length:.0f}", str(c), f"{t:.4f}", f"{r:.4f}")
    table.add_row("all", str(res.segments), f"{res.translational_pct:.4f}",
                  f"{res.rotational_deg_per_100m:.4f}")
    if res.align in ("sim3", "scale"):
        table.caption = f"{table.caption}; scale {res.alignment.scale:.6f}"
    Console().print(table)


def run_eval(args: argparse.Namespace) -> int:
    """Read both trajectories, compute the metric, print or write JSON; returns 0."""
    ref = read_trajectory(args.ref)
    est = read_trajectory(args.est)
    assoc = _settings(args, ref, est)
    res: MetricResult | DriftResult
    if args.metric == "ape":
        res = ape(ref, est, relation=args.relation, align=args.align,
                  n_to_align=args.n_to_align, association=assoc)
    elif args.metric == "rpe":
        res = rpe(ref, est, relation=args.relation, delta=args.delta, unit=args.unit,
                  all_pairs=args.all_pairs, align=args.align, n_to_align=args.n_to_align,
                  association=assoc, rel_delta_tol=args.delta_tol,
                  pairs_from_reference=args.pairs_from_reference)
    else:
        res = kitti_drift(ref, est, align=args.align, n_to_align=args.n_to_align,
                          association=assoc)
    if args.json is not None:
        emit_json(args.json, res.to_json())
    elif isinstance(res, DriftResult):
        _print_drift(res)
    else:
        _print_metric(res)
    return 0
