"""vslam.io: one facade over every trajectory format and stereo-sequence source.

``read_trajectory(uri)`` / ``write_trajectory(traj, path, fmt)`` (TUM, KITTI, EuRoC CSV, bag
topics) and ``open_sequence(uri)`` (EuRoC, KITTI, rosbag, synthetic). Backends live in their
own modules and are imported lazily so ``import vslam.io`` stays cheap.
"""

from __future__ import annotations

from vslam.exports import lazy_getattr

__all__ = ["open_sequence", "read_trajectory", "write_trajectory"]

_LAZY = {
    "read_trajectory": "trajectories",
    "write_trajectory": "trajectories",
    "open_sequence": "sequences",
}

__getattr__ = lazy_getattr(__name__, _LAZY)
