"""vslam.slam.backend: the map and what optimises it — keyframes and map points, local
mapping (culling, triangulation, fusion), local and global bundle adjustment, the pose graph,
the BA worker process and the keyframe database for relocalisation.

Names are exported lazily (see :mod:`vslam.slam._exports`): importing the package is cheap and
gtsam is loaded only by the modules that optimise.
"""

from __future__ import annotations

from vslam.slam._exports import lazy_getattr

_LAZY = {
    "GlobalBAError": "global_ba",
    "GlobalBAParams": "global_ba",
    "GlobalBAProblem": "global_ba",
    "GlobalBAResult": "global_ba",
    "GlobalBundleAdjuster": "global_ba",
    "BundleAdjustmentError": "local_ba",
    "LocalBAParams": "local_ba",
    "LocalBAResult": "local_ba",
    "local_bundle_adjust": "local_ba",
    "KeyframeDatabase": "local_mapping",
    "KeyframeHook": "local_mapping",
    "LocalMapper": "local_mapping",
    "LocalMappingOptions": "local_mapping",
    "KeyFrame": "map",
    "LocalWindow": "map",
    "Map": "map",
    "PoseGraphError": "pose_graph",
    "PoseGraphParams": "pose_graph",
    "optimize_essential_graph": "pose_graph",
    "commit_pair": "triangulate",
    "triangulate_pair": "triangulate",
}

__all__ = [
    "BundleAdjustmentError",
    "GlobalBAError",
    "GlobalBAParams",
    "GlobalBAProblem",
    "GlobalBAResult",
    "GlobalBundleAdjuster",
    "KeyFrame",
    "KeyframeDatabase",
    "KeyframeHook",
    "LocalBAParams",
    "LocalBAResult",
    "LocalMapper",
    "LocalMappingOptions",
    "LocalWindow",
    "Map",
    "PoseGraphError",
    "PoseGraphParams",
    "commit_pair",
    "local_bundle_adjust",
    "optimize_essential_graph",
    "triangulate_pair",
]

__getattr__ = lazy_getattr(__name__, _LAZY)
