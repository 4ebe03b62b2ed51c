"""vslam: stereo ORB SLAM, sequence sources and trajectory metrics of vslam-workbench.

Public value types live here; subpackages (``vslam.io``, ``vslam.metrics``, the SLAM system)
build on them. ``vslam`` never imports ``tuning``, ``control_loop`` or ``reports``. The names
are imported on first use: ``import vslam`` (and so every ``vslam.*`` import, the CLI's
start-up) does not pay for scipy, which ``Trajectory`` needs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from vslam.exports import lazy_dir, lazy_getattr

if TYPE_CHECKING:
    from vslam.camera import StereoCamera, StereoFrame
    from vslam.errors import VslamError
    from vslam.sequence import StereoSequence
    from vslam.trajectory import Trajectory

__all__ = ["StereoCamera", "StereoFrame", "StereoSequence", "Trajectory", "VslamError"]
__version__ = "0.1.0"

_LAZY = {
    "StereoCamera": "camera",
    "StereoFrame": "camera",
    "StereoSequence": "sequence",
    "Trajectory": "trajectory",
    "VslamError": "errors",
}

#: Resolved once, then kept as attributes; ``dir(vslam)`` lists the lazy names too.
__getattr__ = lazy_getattr(__name__, _LAZY, cache=True)
__dir__ = lazy_dir(__name__, __all__)
