"""vslam.slam.backend: the map and what optimises it — keyframes and map points, local
mapping (culling, triangulation, fusion), local and global bundle adjustment, the pose graph,
the BA worker process and the keyframe database for relocalisation.

Names are exported lazily (see :mod:`vslam.exports`): importing the package is cheap and
gtsam is loaded only by the modules that optimise.
"""

from __future__ import annotations

from vslam.exports import lazy_getattr

_LAZY = {
    "BAProblem": "ba_problem",
    "BAResult": "ba_problem",
    "BackendUnavailableError": "ba_problem",
    "BundleAdjustmentError": "ba_problem",
    "LocalBAParams": "ba_problem",
    "map_problem": "ba_problem",
    "window_problem": "ba_problem",
    "write_back": "ba_problem",
    "BAWorker": "ba_worker",
    "GlobalBAError": "global_ba",
    "GlobalBAParams": "global_ba",
    "GlobalBundleAdjuster": "global_ba",
    "KeyframeDatabase": "keyframe_db",
    "bundle_adjust": "local_ba",
    "KeyframeHook": "local_mapping",
    "LocalMapper": "local_mapping",
    "LocalMappingOptions": "local_mapping",
    "KeyFrame": "map",
    "Map": "map",
    "PoseGraphError": "pose_graph",
    "PoseGraphParams": "pose_graph",
    "optimize_essential_graph": "pose_graph",
    "commit_pair": "triangulate",
    "triangulate_pair": "triangulate",
}

__all__ = [
    "BAProblem",
    "BAResult",
    "BAWorker",
    "BackendUnavailableError",
    "BundleAdjustmentError",
    "GlobalBAError",
    "GlobalBAParams",
    "GlobalBundleAdjuster",
    "KeyFrame",
    "KeyframeDatabase",
    "KeyframeHook",
    "LocalBAParams",
    "LocalMapper",
    "LocalMappingOptions",
    "Map",
    "PoseGraphError",
    "PoseGraphParams",
    "bundle_adjust",
    "commit_pair",
    "map_problem",
    "optimize_essential_graph",
    "triangulate_pair",
    "window_problem",
    "write_back",
]

__getattr__ = lazy_getattr(__name__, _LAZY)
