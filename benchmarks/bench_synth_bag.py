"""Robot-bag writing and reading per format (prints figures, no asserts).

Renders a 2 s, 320×240 lemniscate once (the reference: render time per frame), then writes it
as each bag kind / storage / compression / image encoding of ``vslam synth`` and reports the
write time per frame, the bag's size and the read-and-decode time per frame of
``bag:``, plus the INS round-trip error (decoded vs synthetic, after the documented origin
shift). Run: ``.venv/bin/python benchmarks/bench_synth_bag.py``.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from vslam.camera import StereoFrame
from vslam.io import open_sequence
from vslam.io.synthetic import open_synthetic
from vslam.io.synthetic.bagwriter import RobotBagOptions, write_robot_bag

__all__ = ["main"]

PARAMS = {"duration": "2", "width": "320", "height": "240"}
#: (label, options) of the bag kinds ``vslam synth`` writes.
KINDS: list[tuple[str, RobotBagOptions]] = [
    ("rosbag1 raw", RobotBagOptions()),
    ("rosbag1 lz4", RobotBagOptions(compression="lz4")),
    ("rosbag1 bz2", RobotBagOptions(compression="bz2")),
    ("rosbag2 sqlite3 raw", RobotBagOptions(version="rosbag2")),
    ("rosbag2 sqlite3 zstd/message", RobotBagOptions(version="rosbag2", compression="zstd")),
    ("mcap raw", RobotBagOptions(version="rosbag2", storage="mcap")),
    ("mcap zstd/storage", RobotBagOptions(version="rosbag2", storage="mcap",
                                          compression="zstd", compression_mode="storage")),
    ("mcap png", RobotBagOptions(version="rosbag2", storage="mcap", image_format="png")),
    ("mcap jpeg", RobotBagOptions(version="rosbag2", storage="mcap", image_format="jpeg")),
]


class _Cached:
    """The synthetic sequence with its frames rendered once (writing is timed, not rendering)."""

    def __init__(self, seq: Any, frames: list[StereoFrame]) -> None:
        self._seq = seq
        self._frames = frames

    def __getattr__(self, name: str) -> Any:
        return getattr(self._seq, name)

    def __iter__(self) -> Iterator[StereoFrame]:
        return iter(self._frames)


def _size(path: Path) -> int:
    """Bytes of a bag file or folder."""
    return path.stat().st_size if path.is_file() else sum(p.stat().st_size
                                                          for p in path.rglob("*"))


def _read(path: Path, want: Any) -> tuple[float, float]:
    """(seconds per frame to open and decode ``bag:path``, max INS position error m)."""
    t0 = time.perf_counter()
    with open_sequence(f"bag:{path}") as b:
        n = sum(1 for _ in b)
        ins = b.ins
    per = (time.perf_counter() - t0) / max(n, 1)
    assert ins is not None
    return per, float(np.abs(ins.positions - want).max())


def main() -> None:
    """Print one row per bag kind."""
    seq = open_synthetic("lemniscate", PARAMS)
    t0 = time.perf_counter()
    frames = list(seq)
    render = (time.perf_counter() - t0) / len(frames)
    base0 = seq.ins.matrices()[0] @ np.linalg.inv(seq.mount.T_base_cleft())
    want = seq.ins.positions - base0[:3, 3]
    print(f"synthetic:lemniscate 2 s 320x240: {len(frames)} frames, render {render * 1e3:.1f} "
          "ms/frame (incl. world build)")
    print(f"{'kind':30s} {'write ms/fr':>11s} {'size MiB':>9s} {'read ms/fr':>10s} "
          f"{'INS err m':>10s}")
    with tempfile.TemporaryDirectory() as tmp:
        for k, (label, opts) in enumerate(KINDS):
            path = Path(tmp) / (f"b{k}.bag" if opts.version == "rosbag1" else f"b{k}")
            t0 = time.perf_counter()
            write_robot_bag(_Cached(seq, frames), path, opts)  # type: ignore[arg-type]
            write = (time.perf_counter() - t0) / len(frames)
            read, err = _read(path, want)
            print(f"{label:30s} {write * 1e3:11.1f} {_size(path) / 2**20:9.2f} "
                  f"{read * 1e3:10.1f} {err:10.2e}")
    seq.close()


if __name__ == "__main__":
    main()
