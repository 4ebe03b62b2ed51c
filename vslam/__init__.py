"""vslam: stereo ORB SLAM, sequence sources and trajectory metrics of vslam-workbench.

Public value types live here; subpackages (``vslam.io``, ``vslam.metrics``, the SLAM system)
build on them. ``vslam`` never imports ``tuning``, ``control_loop`` or ``reports``. The names
are imported on first use: ``import vslam`` (and so every ``vslam.*`` import, the CLI's
start-up) does not pay for scipy, which ``Trajectory`` needs.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from vslam.camera import StereoCamera, StereoFrame
    from vslam.errors import VslamError
    from vslam.sequence import StereoSequence
    from vslam.trajectory import Trajectory

__all__ = ["StereoCamera", "StereoFrame", "StereoSequence", "Trajectory", "VslamError"]
__version__ = "0.1.0"

_LAZY = {
    "StereoCamera": "vslam.camera",
    "StereoFrame": "vslam.camera",
    "StereoSequence": "vslam.sequence",
    "Trajectory": "vslam.trajectory",
    "VslamError": "vslam.errors",
}


def __getattr__(name: str) -> Any:
    """Import the module of a public name on first use (and keep it as an attribute)."""
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'vslam' has no attribute {name!r}")


def __dir__() -> list[str]:
    """The public names, lazy ones included."""
    return sorted({*globals(), *__all__})
