"""vslam.slam: the stereo ORB SLAM system (ORB-SLAM3 behaviour, implemented from its papers).

Public API: :class:`Settings` (ORB-SLAM3 key names; ``load_settings``, ``apply_overrides``),
:class:`Slam` (``track(frame) -> Pose | None``) and :func:`run_slam` (a whole sequence to
trajectories + ``run.json``). Submodules are imported lazily so ``import vslam.slam`` is cheap
and the back-end modules (local BA, place index, loop closing) stay optional.
"""

from __future__ import annotations

from vslam.exports import lazy_getattr

__all__ = [
    "Pose",
    "RunResult",
    "Settings",
    "Slam",
    "apply_overrides",
    "load_settings",
    "run_slam",
    "settings_hash",
    "valid_keys",
]

_LAZY = {
    "Settings": "settings",
    "apply_overrides": "settings",
    "load_settings": "settings",
    "settings_hash": "settings",
    "valid_keys": "settings",
    "Pose": "system",
    "Slam": "system",
    "RunResult": "run",
    "run_slam": "run",
}

__getattr__ = lazy_getattr(__name__, _LAZY)
