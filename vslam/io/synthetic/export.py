"""Render a synthetic sequence to files: an EuRoC folder or the robot's ROS bag, plus TUM files.

:func:`synth` is what ``vslam synth`` calls: it writes the frames (``euroc`` through
``vslam.io.writers.write_euroc``; ``rosbag1``/``rosbag2``/``mcap`` through
:func:`~vslam.io.synthetic.bagwriter.write_robot_bag`, the INS, wheels and TF included), the INS
and exact ground-truth trajectories of the left camera as TUM files, and ``synthetic.json``
naming the URI that reproduces the sequence.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from vslam.camera import StereoCamera, StereoFrame
from vslam.errors import SequenceError
from vslam.fileio import write_json_atomic
from vslam.trajectory import Trajectory

__all__ = ["FORMATS", "SynthOptions", "synth", "synth_target"]

#: Output formats of :func:`synth` (``mcap``: a ROS 2 bag folder with MCAP storage).
FORMATS = ("euroc", "rosbag1", "rosbag2", "mcap")


@dataclass(frozen=True)
class SynthOptions:
    """How :func:`synth` writes: ``fmt`` (one of :data:`FORMATS`), ``image_format`` (bags:
    None = raw ``Image``, ``png``/``jpeg`` = ``CompressedImage``), ``compression`` (``none``;
    rosbag1 ``bz2``/``lz4``; rosbag2/mcap ``zstd``) and ``compression_mode`` (with zstd:
    ``file``, ``message`` or, for mcap, ``storage``; None: ``storage`` for mcap, MCAP's own
    chunk compression as ``ros2 bag record`` does, else ``message``)."""

    fmt: str = "euroc"
    image_format: Literal["png", "jpeg"] | None = None
    compression: str = "none"
    compression_mode: str | None = None

    def __post_init__(self) -> None:
        if self.fmt not in FORMATS:
            raise SequenceError(f"--format {self.fmt!r}: expected one of {', '.join(FORMATS)}")
        if self.fmt == "euroc" and (self.image_format or self.compression != "none"):
            raise SequenceError("--compressed/--compression: only for bag formats (rosbag1, "
                                "rosbag2, mcap), not euroc")
        if self.compression_mode is not None and self.compression in ("none", "bz2", "lz4"):
            raise SequenceError(f"--compression-mode {self.compression_mode}: only with "
                                "--compression zstd (rosbag2, mcap)")

    @property
    def mode(self) -> str:
        """The effective rosbag2 compression mode (see the class docstring)."""
        if self.compression_mode is not None:
            return self.compression_mode
        return "storage" if self.fmt == "mcap" else "message"


class _Counted:
    """Sequence proxy that calls ``tick()`` after each frame the writer pulls."""

    def __init__(self, sequence: Any, tick: Callable[[], None]) -> None:
        self._seq = sequence
        self._tick = tick
        self.uri: str = sequence.uri
        self.camera: StereoCamera = sequence.camera

    @property
    def ground_truth(self) -> Trajectory | None:
        """The wrapped sequence's ground truth."""
        return self._seq.ground_truth

    def __len__(self) -> int:
        return len(self._seq)

    def __iter__(self) -> Iterator[StereoFrame]:
        for frame in self._seq:
            yield frame
            self._tick()

    def __enter__(self) -> _Counted:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def synth_target(name: str, out: Path, fmt: str) -> Path:
    """Where :func:`synth` writes the frames: ``out`` (euroc, holding ``mav0``),
    ``out/NAME.bag`` (rosbag1) or the bag folder ``out/NAME`` (rosbag2, mcap)."""
    stem = name.replace("-", "_")
    return {"euroc": out, "rosbag1": out / f"{stem}.bag"}.get(fmt, out / stem)


def synth(name: str, out: str | os.PathLike[str], params: dict[str, str] | None = None,
          options: SynthOptions | None = None,
          on_frame: Callable[[], None] | None = None) -> Path:
    """Render ``synthetic:NAME`` with URI options ``params`` into folder ``out``; returns the
    written data path (:func:`synth_target`). ``on_frame()`` is called after each frame (a
    progress bar). Refuses an existing bag or ``mav0`` and an ``out`` that is a file."""
    from vslam.io.synthetic.bagwriter import RobotBagOptions, write_robot_bag
    from vslam.io.synthetic.sequence import open_synthetic
    from vslam.io.trajectories import write_trajectory
    from vslam.io.writers import check_bag_compression, write_euroc

    opts = options or SynthOptions()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SequenceError(f"--out {out}: exists and is not a folder")
    version: Literal["rosbag1", "rosbag2"] = "rosbag1" if opts.fmt == "rosbag1" else "rosbag2"
    storage: Literal["sqlite3", "mcap"] = "mcap" if opts.fmt == "mcap" else "sqlite3"
    if opts.fmt != "euroc":
        check_bag_compression(version, storage, opts.compression, opts.mode)
    seq = open_synthetic(name, params or {})
    target = synth_target(name, out, opts.fmt)
    if opts.fmt != "euroc" and target.exists():
        raise SequenceError(f"{target}: exists already; choose an empty output folder")
    out.mkdir(parents=True, exist_ok=True)
    tick = on_frame or (lambda: None)
    with seq:
        if opts.fmt == "euroc":
            written = write_euroc(_Counted(seq, tick), target)  # type: ignore[arg-type]
        else:
            bag_opts = RobotBagOptions(version=version, storage=storage,
                                       compression=opts.compression,
                                       compression_mode=opts.mode,
                                       image_format=opts.image_format)
            written = write_robot_bag(seq, target, bag_opts, on_frame=tick)
        write_trajectory(seq.ins, out / "ins_left_cam.tum", "tum")
        assert seq.ground_truth is not None  # a synthetic sequence always has exact truth
        write_trajectory(seq.ground_truth, out / "ground_truth_left_cam.tum", "tum")
        c = seq.camera
        write_json_atomic(out / "synthetic.json", {
            "uri": seq.uri, "format": opts.fmt, "data": str(written), "frames": len(seq),
            "camera": {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "baseline": c.baseline,
                       "width": c.width, "height": c.height},
            "ins": "ins_left_cam.tum", "ground_truth": "ground_truth_left_cam.tum",
        })
    return Path(written)
