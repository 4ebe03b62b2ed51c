"""What the tracker is told and what it tells: its options, its state, one frame's outcome."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from vslam.arrays import F64
from vslam.slam.backend.map import KeyFrame

__all__ = ["TrackResult", "TrackState", "TrackerOptions"]


@dataclass(frozen=True, slots=True)
class TrackerOptions:
    """Implementation choices of the tracker (not ORB-SLAM3 settings); defaults are tuned.

    ``min_new_points``: a new keyframe gets at least this many closest stereo points (ORB-SLAM:
    100). ``triangulate``: create points from unmatched features with covisible keyframes.
    ``far_as_mono``: far stereo matches (depth > ThDepth·b) enter the pose optimisation as
    monocular observations. ``motion_model_ratio``: optional ratio test in the constant-velocity
    projection search (ORB-SLAM: none). ``reloc_keyframe_lockout``: frames after a
    relocalisation without new keyframes (ORB-SLAM: one second; inline mapping needs fewer).
    ``map_descriptors_for_last_frame``: match the last frame's map points by the map point's
    descriptor (ORB-SLAM) rather than the last observation's. ``localization_only``: ORB-SLAM3's
    localisation mode: track against the map, add no keyframes or points, never start a map.
    """

    min_new_points: int = 100
    triangulate: bool = True
    far_as_mono: bool = True
    motion_model_ratio: float | None = None
    reloc_keyframe_lockout: int = 2
    map_descriptors_for_last_frame: bool = True
    triangulation_neighbours: int = 6
    localization_only: bool = False


class TrackState(Enum):
    """Tracker state, as ORB-SLAM names them."""

    NOT_INITIALIZED = "not_initialized"
    OK = "ok"
    LOST = "lost"


@dataclass(frozen=True, slots=True)
class TrackResult:
    """Outcome of one frame: pose ``T_cw`` (None when lost) and what happened."""

    T_cw: F64 | None = field(repr=False)
    state: TrackState
    keyframe: bool = False
    relocalized: bool = False
    new_map: bool = False
    n_inliers: int = 0
    ref_kf: KeyFrame | None = field(default=None, repr=False)
    map_ms: float = 0.0
    #: The frame's pose relative to ``ref_kf`` when it was tracked (identity for a keyframe).
    T_c_ref: F64 | None = field(default=None, repr=False)
    #: A frozen-camera frame: not tracked, the pose held (no pose published for it).
    held: bool = False
