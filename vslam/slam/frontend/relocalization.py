"""Relocalisation pieces: candidate keyframes and a pose hypothesis against one of them.

Candidates come from the place index when it knows the map's keyframes, otherwise from
brute-force descriptor votes (the keyframes observing most matched map points). A hypothesis is
EPnP RANSAC over ratio-test matches to the keyframe's live points, as ORB-SLAM's
Relocalization does with its PnP solver; the tracker refines and accepts it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np

from vslam.arrays import F64, I64
from vslam.camera import StereoCamera
from vslam.slam import constants as orb
from vslam.slam.backend.keyframe_db import KeyframeDatabase
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Frame
from vslam.slam.frontend.matching import knn_match

__all__ = [
    "PnPHypothesis",
    "brute_force_candidates",
    "pnp_hypothesis",
    "relocalization_candidates",
]

log = logging.getLogger(__name__)


def brute_force_candidates(mp: Map, frame: Frame) -> list[int]:
    """The (≤ 5) keyframes observing most map points that match the frame's descriptors."""
    live = mp.point_ids()
    if live.size < orb.MIN_DESCRIPTOR_MATCHES:
        return []
    qi, ti = knn_match(
        frame.descriptors, mp.desc[live], ratio=orb.RELOC_CANDIDATE_RATIO, th=orb.TH_HIGH
    )
    if qi.size < orb.MIN_DESCRIPTOR_MATCHES:
        return []
    rows = mp.rows_with_points(live[ti])
    ks, cnt = np.unique(mp.obs_kf[rows], return_counts=True)
    order = np.argsort(-cnt, kind="stable")
    return [int(k) for k in ks[order][: orb.RELOC_MAX_CANDIDATES] if int(k) in mp.keyframes]


def relocalization_candidates(
    mp: Map, db: KeyframeDatabase | None, frame: Frame
) -> tuple[list[int], str]:
    """Keyframes sharing words with the frame (place index); without a vocabulary, or when
    the index has none of this map's keyframes, the ones observing most brute-force
    descriptor matches. (candidates, "place_index" or "brute_force")."""
    if db is not None and len(db):
        cands = db.candidates(mp, frame.descriptors)
        if cands:
            return cands, "place_index"
    return brute_force_candidates(mp, frame), "brute_force"


@dataclass(frozen=True, slots=True)
class PnPHypothesis:
    """EPnP RANSAC pose ``T_cw`` with its inlier features ``feat`` and their points."""

    T_cw: F64 = field(repr=False)
    feat: I64 = field(repr=False)
    point_ids: I64 = field(repr=False)
    point_xyz: F64 = field(repr=False)
    n_matches: int


def pnp_hypothesis(
    mp: Map, camera: StereoCamera, frame: Frame, kf: KeyFrame
) -> PnPHypothesis | None:
    """Match the frame to ``kf``'s live points and fit EPnP RANSAC (None: too few matches or
    inliers)."""
    has = np.flatnonzero(kf.point_ids >= 0)
    has = has[mp.alive[kf.point_ids[has]]]
    if has.size < orb.MIN_DESCRIPTOR_MATCHES:
        return None
    qi, ti = knn_match(
        frame.descriptors, kf.descriptors[has], ratio=orb.RELOC_RATIO, th=orb.TH_HIGH
    )
    if qi.size < orb.MIN_DESCRIPTOR_MATCHES:
        return None
    pid = kf.point_ids[has[ti]]
    obj = mp.pos[pid].astype(np.float64)
    img = frame.xy[qi].astype(np.float64)
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        obj,
        img,
        camera.K,
        None,
        iterationsCount=orb.PNP_ITERATIONS,
        reprojectionError=orb.PNP_REPROJECTION_PX,
        confidence=orb.PNP_CONFIDENCE,
        flags=cv2.SOLVEPNP_EPNP,
    )
    if not ok or inliers is None or len(inliers) < orb.MIN_POSE_INLIERS:
        log.debug("relocalisation on keyframe %d: %d matches, PnP failed", kf.id, qi.size)
        return None
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    inl = inliers.ravel()
    return PnPHypothesis(T, qi[inl], pid[inl], obj[inl], int(qi.size))
