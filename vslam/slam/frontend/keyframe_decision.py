"""When a tracked frame becomes a keyframe, and what the new keyframe brings to the map.

ORB-SLAM's stereo NeedNewKeyFrame conditions (tracked reference points, close stereo points
tracked/untracked, time since the last keyframe, the mapper's state) and CreateNewKeyFrame
(observations of the tracked points, then new points from the closest stereo features).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.slam import constants as orb
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Frame
from vslam.slam.geometry import invert, transform

__all__ = ["KeyframeTiming", "add_keyframe_points", "create_stereo_points", "keyframe_wanted"]


@dataclass(frozen=True, slots=True)
class KeyframeTiming:
    """The non-geometric inputs of the rule: ``max_frames`` since the last keyframe passed,
    the mapper ``idle``, and ``backpressure`` (a busy mapper still takes keyframes)."""

    timed_out: bool
    idle: bool
    backpressure: bool


def keyframe_wanted(
    mp: Map,
    ref: KeyFrame,
    frame: Frame,
    th_depth: float,
    n_matched_inliers: int,
    timing: KeyframeTiming,
) -> bool:
    """ORB-SLAM's stereo conditions c1 (a or b or c) and c2 for a new keyframe."""
    n_kfs = mp.n_keyframes
    min_obs = orb.KF_MIN_OBS_FEW if n_kfs <= 2 else orb.KF_MIN_OBS
    rp = ref.point_ids[ref.point_ids >= 0]
    rp = rp[mp.alive[rp]]
    n_ref = int((mp.n_obs[rp] >= min_obs).sum())
    close = frame.has_depth & (frame.depth < th_depth)
    tracked = frame.map_inliers()
    n_tracked_close = int((close & tracked).sum())
    n_untracked_close = int((close & ~tracked).sum())
    need_close = (
        n_tracked_close < orb.KF_CLOSE_TRACKED_MAX
        and n_untracked_close > orb.KF_CLOSE_UNTRACKED_MIN
    )
    ratio = orb.KF_REF_RATIO_FIRST if n_kfs < 2 else orb.KF_REF_RATIO
    n_inl = int(tracked.sum())
    c1a = timing.timed_out
    c1b = timing.idle or timing.backpressure
    c1c = n_inl < orb.KF_REF_RATIO_LOW * n_ref or need_close
    # > 15 inliers counts visual-odometry matches too, so a thinning map is replenished
    c2 = (n_inl < ratio * n_ref or need_close) and max(
        n_inl, n_matched_inliers
    ) > orb.KF_MIN_INLIERS
    return (c1a or c1b or c1c) and c2


def add_keyframe_points(
    mp: Map,
    kf: KeyFrame,
    frame: Frame,
    camera: StereoCamera,
    th_depth: float,
    min_new_points: int,
) -> None:
    """The new keyframe observes the frame's tracked points and creates points from its stereo
    features, closest first, all closer than ``th_depth`` and at least ``min_new_points``."""
    tracked = np.flatnonzero(frame.map_inliers())
    pids = frame.point_ids[tracked]
    alive = mp.alive[pids]
    mp.add_observations(kf, tracked[alive], pids[alive])
    cand = np.flatnonzero(frame.has_depth)
    cand = cand[np.argsort(frame.depth[cand], kind="stable")]
    if cand.size:
        rank = np.arange(1, cand.size + 1)
        keep = (frame.depth[cand] <= th_depth) | (rank <= min_new_points)
        cand = cand[keep]
        create_stereo_points(mp, kf, frame, cand[kf.point_ids[cand] < 0], camera)
    mp.update_connections(kf.id)


def create_stereo_points(
    mp: Map, kf: KeyFrame, frame: Frame, feat: NDArray[np.int64], camera: StereoCamera
) -> NDArray[np.int64]:
    """New map points from the stereo features ``feat`` of ``kf``'s frame, which takes them;
    their ids."""
    xyz_c = camera.backproject(frame.xy[feat], frame.depth[feat])
    xyz_w = transform(invert(kf.T_cw), xyz_c)
    ids = mp.create_points(kf, feat, xyz_w)
    frame.point_ids[feat] = ids
    frame.point_xyz[feat] = xyz_w
    return ids
