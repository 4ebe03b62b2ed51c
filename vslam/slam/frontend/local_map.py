"""The local map of tracking: keyframes around the frame's matches and their points.

ORB-SLAM's UpdateLocalKeyFrames / UpdateLocalPoints / SearchLocalPoints: the keyframes that
observe the frame's matched points, plus their best covisible neighbours and parents (at most
80); their live points not matched yet are projected into the frame (frustum, scale band and
viewing-angle tests) and searched with a radius that widens for oblique views and right after
a relocalisation.
"""

from __future__ import annotations

import numpy as np

from vslam.arrays import I64
from vslam.camera import StereoCamera
from vslam.slam import constants as orb
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Frame, Pyramid
from vslam.slam.frontend.matching import search_by_projection
from vslam.slam.geometry import transform

__all__ = ["keyframe_points", "local_keyframes", "search_local_points"]


def local_keyframes(mp: Map, frame: Frame) -> tuple[list[int], KeyFrame | None]:
    """Keyframes observing the frame's points, plus their best neighbours (≤ 80), and the one
    observing most of them (the new reference keyframe; None without matches)."""
    pids = frame.point_ids[frame.point_ids >= 0]
    pids = pids[mp.alive[pids]]
    if pids.size == 0:
        return [], None
    rows = mp.rows_with_points(pids)
    ks, cnt = np.unique(mp.obs_kf[rows], return_counts=True)
    order = np.argsort(-cnt, kind="stable")
    ks = [int(k) for k in ks[order] if int(k) in mp.keyframes]
    if not ks:
        return [], None
    ref = mp.keyframes[ks[0]]
    local = list(ks[: orb.MAX_LOCAL_KEYFRAMES])
    seen = set(local)
    for k in list(local):
        if len(local) >= orb.MAX_LOCAL_KEYFRAMES:
            break
        extra = [*mp.covisible(k, orb.COVISIBLE_NEIGHBOURS)]
        par = mp.parent.get(k)
        if par is not None:
            extra.append(par)
        for e in extra:
            if e not in seen and e in mp.keyframes:
                seen.add(e)
                local.append(e)
                break
    return local, ref


def keyframe_points(mp: Map, kf_ids: list[int]) -> I64:
    """Sorted unique live point ids observed by the keyframes ``kf_ids``."""
    pts = np.unique(np.concatenate([mp.keyframes[k].point_ids for k in kf_ids]))
    pts = pts[pts >= 0]
    return pts[mp.alive[pts]]


def search_local_points(
    mp: Map, camera: StereoCamera, pyramid: Pyramid, frame: Frame, cand: I64, wide: bool
) -> None:
    """Project the map points ``cand`` into the frame at its pose and match the free features
    (``wide``: the radius right after a relocalisation); counts them visible in the map."""
    T = frame.T_cw
    assert T is not None
    pw = mp.pos[cand]
    proj, inb = camera.project_visible(transform(T, pw))
    centre = -T[:3, :3].T @ T[:3, 3]
    po = pw - centre
    dist = np.linalg.norm(po, axis=1)
    ok = (
        inb
        & (dist >= orb.MIN_DIST_FACTOR * mp.min_dist[cand])
        & (dist <= orb.MAX_DIST_FACTOR * mp.max_dist[cand])
    )
    view_cos = np.einsum("ij,ij->i", po, mp.normals(cand)) / np.maximum(dist, 1e-9)
    ok &= view_cos >= orb.MIN_VIEW_COS
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return
    cand, proj, dist, view_cos = cand[idx], proj[idx], dist[idx], view_cos[idx]
    mp.increase_visible(cand)
    level = mp.predict_level(cand, dist)
    th = orb.LOCAL_MAP_RADIUS_RELOC if wide else orb.LOCAL_MAP_RADIUS
    cone = np.where(view_cos > orb.VIEW_COS_NARROW, orb.RADIUS_NARROW, orb.RADIUS_WIDE)
    radius = th * cone * pyramid.scale_factors[level]
    pi, fi, _ = search_by_projection(
        frame.xy,
        frame.octave,
        frame.descriptors,
        proj[:, :2],
        radius,
        mp.desc[cand],
        level - 1,
        level,
        feat_free=frame.point_ids < 0,
        feat_u_right=frame.u_right,
        u_right=proj[:, 2],
        th=orb.TH_HIGH,
        ratio=orb.LOCAL_MAP_RATIO,
    )
    frame.point_ids[fi] = cand[pi]
    frame.point_xyz[fi] = mp.pos[cand[pi]]
