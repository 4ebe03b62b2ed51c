"""``vslam run URI --out DIR``: run the stereo SLAM on a sequence and write its results."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from pathlib import Path

__all__ = ["realtime_speed", "register", "run_command"]

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``run`` subcommand."""
    p = subparsers.add_parser(
        "run",
        help="run the stereo SLAM on a sequence",
        description=(
            "Track a stereo sequence and write frames.tum, keyframes.tum, frames_final.tum "
            "and run.json to --out. Settings use ORB-SLAM3 names; --settings reads an "
            "ORB-SLAM3 stereo settings file as is."
        ),
    )
    p.add_argument("uri", help="sequence URI, e.g. kitti:PATH#90, euroc:PATH, synthetic:lemniscate")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--settings", help="ORB-SLAM3 stereo settings file (%%YAML:1.0)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a setting by its ORB-SLAM3 name (repeatable)")
    p.add_argument("--max-frames", type=int, default=None, metavar="N",
                   help="stop after N frames")
    p.add_argument("--seed", type=int, default=None, help="seed for RANSAC")
    p.add_argument("--deterministic", action="store_true",
                   help="repeatable run: local mapping and loop closing inline after each "
                   "keyframe (no threads, no BA process), every random choice seeded from "
                   "--seed (default 0); same command, same frames.tum bytes; slower")
    p.add_argument("--rerun", default=None, metavar="FILE.rrd", help="write a Rerun recording")
    p.add_argument("--no-loop-closure", action="store_true", help="disable loop closing")
    p.add_argument("--no-local-ba", action="store_true", help="disable local bundle adjustment")
    p.add_argument("--reference", choices=("auto", "ins", "truth"), default="auto",
                   help="score against the INS channel or exact truth (auto: INS when the "
                   "sequence has one, as the paper scored against its INS-RTK)")
    p.add_argument("--strict", action="store_true",
                   help="refuse what would otherwise only warn: settings-file keys that are "
                   "unknown or unused, and frames the reader has to skip (missing, empty, "
                   "truncated or undecodable images; the outputs up to that frame are kept)")
    p.add_argument("--realtime", action="store_true",
                   help="replay at the camera's rate (wall clock): the tracker gets the newest "
                   "frame when it is free, older ones are dropped (no pose); run.json's "
                   "realtime records dropped frames and pose latency p50/p99")
    p.add_argument("--realtime-speed", type=float, default=None, metavar="X",
                   help="with --realtime: X times the camera's rate (default 1.0)")
    p.add_argument("--save-map", default=None, metavar="FILE",
                   help="save the maps (the Atlas) to FILE at the end of the run (a vslam-map "
                   "file; ground truth is then written in the map's frame)")
    p.add_argument("--load-map", default=None, metavar="FILE",
                   help="start from the maps in FILE: the first frames relocalise in it and "
                   "poses (and ground_truth.tum) come out in its frame")
    p.add_argument("--localization-only", action="store_true",
                   help="with --load-map: track in the loaded map without adding keyframes "
                   "or points, never start a new map (ORB-SLAM3's localisation mode)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=run_command)


def run_command(args: argparse.Namespace) -> int:
    """Load settings, apply overrides, run, print a one-line JSON summary: the only thing on
    stdout (logs and the progress bar go to stderr), so ``vslam run … | jq`` works."""
    from vslam.errors import SettingsError
    from vslam.slam.run import run_slam
    from vslam.slam.run_map import MapRunOptions
    from vslam.slam.settings import Settings, apply_overrides, load_settings

    if args.max_frames is not None and args.max_frames < 1:
        raise SettingsError(f"--max-frames must be >= 1, got {args.max_frames}")
    speed = realtime_speed(args.realtime, args.realtime_speed)
    maps = MapRunOptions(
        load=None if args.load_map is None else Path(args.load_map),
        save=None if args.save_map is None else Path(args.save_map),
        localization_only=args.localization_only,
    )
    settings = load_settings(args.settings, strict=args.strict) if args.settings else Settings()
    overrides = list(args.overrides)
    if args.no_loop_closure:
        overrides.append("System.LoopClosing=0")
    settings = apply_overrides(settings, overrides)
    if args.deterministic:
        settings = dataclasses.replace(settings, deterministic=True)
    res = run_slam(
        args.uri, settings, args.out, max_frames=args.max_frames, rerun_path=args.rerun,
        progress=not args.quiet, seed=args.seed, local_ba=not args.no_local_ba,
        reference=args.reference, strict=args.strict, realtime_speed=speed, maps=maps,
    )
    if not args.quiet:
        s = res.summary
        keys = ("frames", "lost_frames", "relocalizations", "keyframes", "map_points", "fps",
                "ape_odom_rmse", "ape_kf_rmse")
        line = {k: s.get(k) for k in keys}
        if s.get("loaded_map") or s.get("saved_map"):  # where the map run stands
            line.update({k: s.get(k) for k in ("first_pose_frame", "keyframes_created",
                                                "ape_odom_rmse_noalign", "map_save_error")})
        if s.get("realtime"):
            rt = s["realtime"]
            line.update({k: rt.get(k) for k in ("dropped_frames", "latency_ms_p50",
                                                 "latency_ms_p99")})
        print(json.dumps(line), file=sys.stdout)
    return 0


def realtime_speed(realtime: bool, speed: float | None) -> float | None:
    """The replay speed ``--realtime [--realtime-speed X]`` asks for (None: not real time);
    ``--realtime-speed`` alone is refused rather than silently ignored."""
    from vslam.errors import SettingsError
    from vslam.io.realtime import check_speed

    if not realtime:
        if speed is not None:
            raise SettingsError(f"--realtime-speed {speed:g}: only with --realtime "
                                "(add --realtime to replay at the camera's rate)")
        return None
    return check_speed(1.0 if speed is None else speed)
