"""``vslam info URI``: print what a stereo sequence holds (frames, rate, camera, ground truth).

For a bag it also lists every topic with its type and message count (as ``rosbag info``) and
says which topics were picked for left, right and ground truth; when the bag cannot be opened
as a stereo sequence (no obvious stereo pair, say) the topic list is still printed before the
error line, since that is what the user needs to pick ``left=``/``right=``.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from vslam.cli.common import emit_json
from vslam.errors import VslamError

__all__ = ["bag_lines", "register", "run_info"]

log = logging.getLogger(__name__)


def bag_lines(topics: list[tuple[str, str, int]], left: str | None = None,
              right: str | None = None, gt: str | None = None,
              ins: tuple[str, str] | None = None) -> list[str]:
    """``rosbag info``-like topic lines (name, messages, type, role) and the picked topics
    (``ins``: the INS's NavSatFix and orientation topics, None when the bag has no INS)."""
    if not topics:
        return ["topics      none"]
    picks = ((left, "left"), (right, "right"), (gt, "ground truth"),
             *(((ins[0], "INS position"), (ins[1], "INS orientation")) if ins else ()))
    roles = {t: r for t, r in picks if t}
    wt = max(len(t) for t, _, _ in topics)
    wn = max(len(str(n)) for _, _, n in topics)
    out = []
    for k, (topic, msgtype, count) in enumerate(topics):
        role = f"  <- {roles[topic]}" if topic in roles else ""
        out.append(f"{'topics' if k == 0 else '':<12}{topic:<{wt}}  {count:>{wn}} msgs  "
                   f"{msgtype}{role}")
    if left or right:
        out.append(f"picked      left {left}, right {right}, ground truth "
                   f"{gt or 'none (gt=TOPIC to choose one)'}, INS "
                   f"{f'{ins[0]} + {ins[1]}' if ins else 'none (ins=TOPIC to choose one)'}")
    return out


def _ins_lines(seq: Any) -> tuple[list[str], dict[str, Any]]:
    """For a bag: the INS it is scored against by default (topics, fixes, span), so a user
    sees before a run which topic ``--reference ins`` will use, or that there is none."""
    if getattr(seq, "topics", None) is None:
        return [], {}
    fix = getattr(seq, "ins_topic", None)
    ins = getattr(seq, "ins", None)
    orient = getattr(seq, "ins_orientation_topic", None)
    if fix is None or ins is None or len(ins) == 0:
        return (["ins         none (runs are scored against ground truth; ins=TOPIC to pick "
                 "a NavSatFix)"], {"ins_topic": None, "ins_orientation_topic": None,
                                   "ins_poses": 0})
    start, span = float(ins.timestamps[0]), float(ins.duration())
    line = (f"ins         {len(ins)} fixes over {span:.3f} s (start {start:.6f} s) from {fix}"
            f" + {orient} (runs are scored against it by default)")
    return [line], {"ins_topic": fix, "ins_orientation_topic": orient, "ins_poses": len(ins),
                    "ins_start": start, "ins_duration": span}


def _bag_path(uri: str) -> Path | None:
    """The bag file/folder of a sequence URI, or None when the URI is not a bag."""
    from vslam.io.sequences import parse_uri

    try:
        spec = parse_uri(uri)
        return Path(spec.path()) if spec.scheme == "bag" else None
    except (VslamError, ValueError, OSError):
        return None


def _print_bag_topics_then_raise(uri: str, err: VslamError) -> None:
    """After a failed open: list the bag's topics (if it opens as a bag at all), re-raise."""
    from vslam.io.bag_poses import bag_topic_table

    path = _bag_path(uri)
    if path is not None:
        try:
            topics = bag_topic_table(path)
        except VslamError:
            topics = None
        if topics is not None:
            print("\n".join(bag_lines(topics)), flush=True)
    raise err


def _calibration_lines(seq: Any) -> tuple[list[str], dict[str, Any]]:
    """For a synthetic sequence with calibration errors: the true rig next to the one SLAM
    is given (lines, JSON keys); nothing for a sequence whose calibration is all we know."""
    true = getattr(seq, "true_camera", None)
    errors = getattr(seq, "calib_errors", None)
    if true is None or errors is None or getattr(errors, "exact", True):
        return [], {}
    given = seq.camera

    def cam(c: Any) -> str:
        return (f"fx {c.fx:.3f}  fy {c.fy:.3f}  cx {c.cx:.3f}  cy {c.cy:.3f}  "
                f"baseline {c.baseline:.5f} m")

    lines = [f"calibration true   {cam(true)}  (renders the images)",
             f"calibration given  {cam(given)}  (what SLAM uses)",
             f"calibration error  baseline x{errors.baseline_scale:g}, left-right rotation "
             f"{errors.rot_deg:g} deg, fx x{errors.fx_scale:g}, cx {errors.cx_px:+g} px"]
    keys = ("fx", "fy", "cx", "cy", "baseline")
    payload = {"true_camera": {k: float(getattr(true, k)) for k in keys},
               "given_camera": {k: float(getattr(given, k)) for k in keys},
               "calib_errors": {"baseline_scale": errors.baseline_scale,
                                "rot_deg": errors.rot_deg, "fx_scale": errors.fx_scale,
                                "cx_px": errors.cx_px}}
    return lines, payload


def run_info(args: argparse.Namespace) -> int:
    """Open the sequence, print its summary (and JSON if asked); 0 on success."""
    from vslam.io.sequences import describe_sequence, open_sequence

    try:
        seq_cm = open_sequence(args.uri)
    except VslamError as err:
        if args.json != "-":
            _print_bag_topics_then_raise(args.uri, err)
        raise
    with seq_cm as seq:
        info = describe_sequence(seq)
        topics: list[tuple[str, str, int]] | None = getattr(seq, "topics", None)
        picks = (getattr(seq, "left_topic", None), getattr(seq, "right_topic", None),
                 getattr(seq, "gt_topic", None))
        calib = _calibration_lines(seq)
        ins = _ins_lines(seq)
        ins_pick = ((ins[1]["ins_topic"], ins[1]["ins_orientation_topic"])
                    if ins[1].get("ins_topic") else None)
    lines = info.lines() + calib[0] + ins[0]
    payload = {**info.as_dict(), **calib[1], **ins[1]}
    if topics is not None:
        lines += bag_lines(topics, *picks, ins=ins_pick)
        payload = {**payload,
                   "topics": [{"topic": t, "type": m, "messages": n} for t, m, n in topics],
                   "left_topic": picks[0], "right_topic": picks[1], "gt_topic": picks[2]}
    if args.json != "-":
        print("\n".join(lines))
    if args.json:
        emit_json(args.json, payload)
    return 0


def register(subparsers: Any) -> None:
    """Add the ``info`` subcommand."""
    p = subparsers.add_parser(
        "info",
        help="show frames, rate, resolution, baseline, duration and ground truth of a sequence",
        description="Print what a stereo sequence holds so it can be checked before a sweep "
        "(for a bag also its topics, types, message counts and the picked topics). "
        "URI: euroc:PATH, kitti:PATH#SEQ, bag:PATH?left=T&right=T&gt=T&calib=FILE&tol=S, "
        "synthetic:NAME?key=value, or a bare path (auto-detected).",
    )
    p.add_argument("uri", help="sequence URI or path")
    p.add_argument("--json", metavar="PATH", default=None,
                   help="also write the summary as JSON to PATH ('-' = stdout only)")
    p.set_defaults(func=run_info)
