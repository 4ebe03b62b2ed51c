"""vslam.slam.frontend: what happens to each frame — ORB extraction, stereo matching, the
frame, tracking against the map, pose-only optimisation and descriptor matching.

Names are exported lazily (see :mod:`vslam.exports`): importing the package is cheap.
"""

from __future__ import annotations

from vslam.exports import lazy_getattr

_LAZY = {
    "hamming_pairs": "descriptors",
    "Features": "features",
    "OrbExtractor": "features",
    "OrbParams": "features",
    "build_pyramid": "features",
    "Frame": "frame",
    "FreezeDetector": "frame",
    "FrontEnd": "frame",
    "Pyramid": "frame",
    "TH_HIGH": "matching",
    "TH_LOW": "matching",
    "knn_match": "matching",
    "search_by_projection": "matching",
    "PoseResult": "pose_opt",
    "optimize_pose": "pose_opt",
    "StereoMatches": "stereo",
    "StereoParams": "stereo",
    "match_stereo": "stereo",
    "TrackResult": "tracking",
    "TrackState": "tracking",
    "Tracker": "tracking",
    "TrackerOptions": "tracking",
}

__all__ = [
    "TH_HIGH",
    "TH_LOW",
    "Features",
    "Frame",
    "FreezeDetector",
    "FrontEnd",
    "OrbExtractor",
    "OrbParams",
    "PoseResult",
    "Pyramid",
    "StereoMatches",
    "StereoParams",
    "TrackResult",
    "TrackState",
    "Tracker",
    "TrackerOptions",
    "build_pyramid",
    "hamming_pairs",
    "knn_match",
    "match_stereo",
    "optimize_pose",
    "search_by_projection",
]

__getattr__ = lazy_getattr(__name__, _LAZY)
