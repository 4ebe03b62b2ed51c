"""Frame-to-frame matching for tracking: the last frame's points, found again in a new frame.

ORB-SLAM's visual-odometry points (the last frame's unmatched stereo features, backprojected),
the constant-velocity projection search (octave window by forward/backward motion) and the
prediction-free descriptor match with rotation consistency. Pure functions on frames and the
map; the tracker (:mod:`vslam.slam.frontend.tracking`) decides what to do with the matches.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vslam.arrays import F64, I64
from vslam.camera import StereoCamera
from vslam.slam import constants as orb
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Frame, Pyramid
from vslam.slam.frontend.matching import knn_match, orientation_consistent, search_by_projection
from vslam.slam.frontend.track_types import TrackerOptions
from vslam.slam.geometry import invert, transform

__all__ = [
    "add_visual_odometry_points",
    "drop_dead_points",
    "last_frame_descriptors",
    "match_by_motion",
    "match_descriptors_rotation",
    "match_last_frame",
    "match_reference_keyframe",
    "search_last_frame",
]


def drop_dead_points(mp: Map, frame: Frame) -> NDArray[np.bool_]:
    """Unmatch the frame's features whose map point died; (N,) mask of live matches."""
    pid = frame.point_ids
    live = pid >= 0
    live[live] = mp.alive[pid[live]]
    pid[(pid >= 0) & ~live] = -1
    return live


def add_visual_odometry_points(mp: Map, camera: StereoCamera, last: Frame) -> None:
    """Give the last frame's stereo features without map points temporary points.

    ORB-SLAM's visual-odometry points: backprojected from the last frame's own stereo at
    its (possibly BA-updated) pose; they help frame-to-frame tracking, never enter the map.
    """
    assert last.T_cw is not None
    last.point_ids[last.point_ids == -2] = -1
    drop_dead_points(mp, last)
    tmp = np.flatnonzero((last.point_ids == -1) & last.has_depth)
    if tmp.size:
        xyz_c = camera.backproject(last.xy[tmp], last.depth[tmp])
        last.point_xyz[tmp] = transform(invert(last.T_cw), xyz_c)
        last.point_ids[tmp] = -2
    last.outlier[:] = False


def last_frame_descriptors(mp: Map, last: Frame, sel: I64, use_map: bool) -> NDArray[np.uint8]:
    """Descriptors of the last frame's points: the map point's (``use_map``), or the feature's."""
    desc = last.descriptors[sel].copy()
    if use_map:
        pid = last.point_ids[sel]
        m = pid >= 0
        desc[m] = mp.desc[pid[m]]
    return desc


def match_descriptors_rotation(
    frame: Frame, desc: NDArray[np.uint8], angle: NDArray[np.float32], ratio: float
) -> tuple[I64, I64]:
    """Ratio-test matches (frame index, target index) under ``TH_LOW``, rotation-consistent."""
    qi, ti = knn_match(frame.descriptors, desc, ratio=ratio, th=orb.TH_LOW)
    if qi.size:
        keep = orientation_consistent(frame.angle[qi], angle[ti])
        qi, ti = qi[keep], ti[keep]
    return qi, ti


def _octave_window(camera: StereoCamera, last: Frame, T_pred: F64, oc: I64) -> tuple[I64, I64]:
    """Allowed octaves (lo, hi) per point: forward motion looks coarser, backward finer."""
    t_lc = (last.T_cw @ invert(T_pred))[:3, 3]  # type: ignore[operator]
    if t_lc[2] > camera.baseline:
        return oc, np.full_like(oc, orb.ANY_OCTAVE)
    if -t_lc[2] > camera.baseline:
        return np.zeros_like(oc), oc
    return oc - orb.OCTAVE_WINDOW, oc + orb.OCTAVE_WINDOW


def search_last_frame(
    camera: StereoCamera,
    pyramid: Pyramid,
    frame: Frame,
    last: Frame,
    sel: I64,
    T_pred: F64,
    th: float,
    desc: NDArray[np.uint8],
    ratio: float | None,
) -> int:
    """Project the last frame's points ``sel`` (descriptors ``desc``) at ``T_pred`` and match
    them within ``th`` px × scale; the frame takes the matched ids and positions. #matches."""
    frame.clear_matches()
    proj, inb = camera.project_visible(transform(T_pred, last.point_xyz[sel]))
    oc = last.octave[sel].astype(np.int64)
    lo, hi = _octave_window(camera, last, T_pred, oc)
    idx = np.flatnonzero(inb)
    radius = th * pyramid.scale_factors[oc[idx]]
    pi, fi, _ = search_by_projection(
        frame.xy,
        frame.octave,
        frame.descriptors,
        proj[idx, :2],
        radius,
        desc[idx],
        lo[idx],
        hi[idx],
        feat_u_right=frame.u_right,
        u_right=proj[idx, 2],
        th=orb.TH_HIGH,
        ratio=ratio,
        ratio_any_level=True,
    )
    if pi.size:
        keep = orientation_consistent(frame.angle[fi], last.angle[sel[idx[pi]]])
        pi, fi = pi[keep], fi[keep]
    src = sel[idx[pi]]
    frame.point_ids[fi] = last.point_ids[src]
    frame.point_xyz[fi] = last.point_xyz[src]
    return int(fi.size)


def match_by_motion(
    camera: StereoCamera,
    pyramid: Pyramid,
    mp: Map,
    frame: Frame,
    last: Frame,
    T_pred: F64,
    options: TrackerOptions,
) -> bool:
    """The constant-velocity search at ``T_pred`` (7 px, then 14 px): True at >= 20 matches."""
    frame.clear_matches()
    sel = np.flatnonzero(last.point_ids != -1)
    if sel.size == 0:
        return False
    desc = last_frame_descriptors(mp, last, sel, options.map_descriptors_for_last_frame)
    ratio = options.motion_model_ratio
    n = 0
    for th in (orb.MOTION_MODEL_RADIUS, orb.MOTION_MODEL_RADIUS_WIDE):
        n = search_last_frame(camera, pyramid, frame, last, sel, T_pred, th, desc, ratio)
        if n >= orb.MOTION_MODEL_MIN_MATCHES:
            break
    return n >= orb.MOTION_MODEL_MIN_MATCHES


def match_last_frame(mp: Map, frame: Frame, last: Frame, options: TrackerOptions) -> bool:
    """Prediction-free descriptor matches to the last frame's points: True at >= 15."""
    frame.clear_matches()
    sel = np.flatnonzero(last.point_ids != -1)
    if sel.size < orb.MIN_DESCRIPTOR_MATCHES:
        return False
    desc = last_frame_descriptors(mp, last, sel, options.map_descriptors_for_last_frame)
    qi, ti = match_descriptors_rotation(frame, desc, last.angle[sel], orb.REFERENCE_RATIO)
    if qi.size < orb.MIN_DESCRIPTOR_MATCHES:
        return False
    src = sel[ti]
    frame.point_ids[qi] = last.point_ids[src]
    frame.point_xyz[qi] = last.point_xyz[src]
    return True


def match_reference_keyframe(mp: Map, frame: Frame, kf: KeyFrame) -> bool:
    """Descriptor matches to the reference keyframe's live points: True at >= 15."""
    frame.clear_matches()
    has = np.flatnonzero(kf.point_ids >= 0)
    has = has[mp.alive[kf.point_ids[has]]]
    if has.size < orb.MIN_DESCRIPTOR_MATCHES:
        return False
    qi, ti = match_descriptors_rotation(
        frame, kf.descriptors[has], kf.angle[has], orb.REFERENCE_RATIO
    )
    if qi.size < orb.MIN_DESCRIPTOR_MATCHES:
        return False
    pid = kf.point_ids[has[ti]]
    frame.point_ids[qi] = pid
    frame.point_xyz[qi] = mp.pos[pid]
    return True
