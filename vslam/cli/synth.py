"""``vslam synth NAME --out DIR``: render a synthetic stereo sequence to EuRoC or a ROS bag.

Parses the options, calls :func:`vslam.io.synthetic.synth` (which writes the frames, the INS and
ground-truth TUM files and ``synthetic.json``) with a progress bar, prints the written path.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from vslam.errors import SequenceError
from vslam.io.synthetic.export import FORMATS, SynthOptions, synth

__all__ = ["parse_sets", "register", "run_synth"]


def parse_sets(items: list[str] | None) -> dict[str, str]:
    """``["key=value", …]`` from ``--set`` into a dict (error names the malformed item)."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SequenceError(f"--set {item!r}: expected key=value")
        out[key.strip()] = value.strip()
    return out


def run_synth(args: argparse.Namespace) -> int:
    """CLI entry: render and write with a progress bar on stderr; prints the written path."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from vslam.io.synthetic import parse_synthetic_params

    params = parse_sets(args.set)
    options = SynthOptions(fmt=args.format, image_format=args.compressed,
                           compression=args.compression, compression_mode=args.compression_mode)
    frames = len(parse_synthetic_params(args.name, params).path())
    columns = ("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
               TimeRemainingColumn())
    with Progress(*columns, disable=args.quiet, transient=False) as progress:
        task = progress.add_task(f"synth {args.name} → {args.format}", total=frames)
        path = synth(args.name, Path(args.out), params, options,
                     on_frame=lambda: progress.advance(task))
    print(path)
    return 0


def register(subparsers: Any) -> None:
    """Add the ``synth`` subcommand."""
    p = subparsers.add_parser(
        "synth",
        help="render a synthetic stereo sequence to EuRoC or rosbag files",
        description="Render synthetic:NAME (lemniscate, square-loop, straight) and write it "
        "as an EuRoC folder or the robot's ROS 1 / ROS 2 (sqlite3 or MCAP) bag: stereo images, "
        "CameraInfo (the calibration SLAM is given), the INS as NavSatFix + Imu, wheel speeds "
        "(JointState), /tf and /tf_static, /ground_truth; plus INS and ground-truth TUM files. "
        "Options as in the URI, e.g. --set laps=0.5 --set seed=3 --set width=1280.",
    )
    p.add_argument("name", help="sequence name: lemniscate, square-loop or straight")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--format", choices=FORMATS, default="euroc",
                   help="output format (mcap: a ROS 2 bag folder with MCAP storage)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="sequence option (repeatable), as in synthetic:NAME?KEY=VALUE")
    p.add_argument("--compressed", nargs="?", const="png", default=None,
                   choices=("png", "jpeg"),
                   help="bags: images as sensor_msgs/CompressedImage (png, lossless, the "
                   "default; or jpeg) on …/image_raw/compressed")
    p.add_argument("--compression", default="none", choices=("none", "bz2", "lz4", "zstd"),
                   help="bag compression: rosbag1 bz2 or lz4 chunks; rosbag2/mcap zstd")
    p.add_argument("--compression-mode", default=None,
                   choices=("file", "message", "storage"),
                   help="with --compression zstd: per file, per message, or (mcap only) MCAP's "
                   "own chunk compression (default: storage for mcap, message for rosbag2)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_synth)
