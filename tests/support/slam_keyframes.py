"""Test helper shared by the back-end tests: a keyframe at an estimated pose observing the true
3-D points its true pose sees, with pixel noise (the drifted-map fixture of loop closing and
global BA), and a small hand-built map of such keyframes (the map-file tests)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.geometry import invert
from vslam.slam.settings import Settings

__all__ = ["CAM", "hand_map", "observing_keyframe"]

CAM = StereoCamera(450.0, 450.0, 376.0, 240.0, 0.32, 752, 480)


def observing_keyframe(
    kf_id: int,
    T_wc_est: NDArray[np.float64],
    T_wc_true: NDArray[np.float64],
    pts_w: NDArray[np.float64],
    rng: np.random.Generator,
    noise_px: float,
    camera: StereoCamera = CAM,
) -> tuple[KeyFrame, NDArray[np.int64]]:
    """(keyframe, indices of the visible points) with ``noise_px`` σ on (u, v, u_right)."""
    pc = (pts_w - T_wc_true[:3, 3]) @ T_wc_true[:3, :3]
    uvr = camera.project(pc)
    vis = np.flatnonzero(
        (pc[:, 2] > 1.0) & (uvr[:, 0] > 0) & (uvr[:, 0] < camera.width) & (uvr[:, 1] > 0)
        & (uvr[:, 1] < camera.height) & (uvr[:, 2] > 0)
    )
    uvr = uvr[vis] + rng.normal(0.0, noise_px, (len(vis), 3))
    n = len(vis)
    kf = KeyFrame(
        id=kf_id, frame_index=kf_id, timestamp=float(kf_id), T_cw=invert(T_wc_est),
        xy=uvr[:, :2].copy(), octave=np.zeros(n, np.int32), angle=np.zeros(n, np.float32),
        descriptors=rng.integers(0, 256, (n, 32), dtype=np.uint8), u_right=uvr[:, 2].copy(),
        depth=camera.bf / (uvr[:, 0] - uvr[:, 2]), point_ids=np.full(n, -1, np.int64),
    )
    return kf, vis


def hand_map(map_id: int, first_id: int, *, n_keyframes: int = 3, n_points: int = 60,
             seed: int = 0, settings: Settings | None = None) -> Map:
    """``n_keyframes`` exact keyframes 0.15 m apart along x over ``n_points`` random points
    (0.3 px noise), connected by their shared points: a map without a SLAM run."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform([-3, -2, 5], [3, 2, 12], (n_points, 3))
    mp = Map(Pyramid.from_settings(settings or Settings()), map_id=map_id, capacity=8)
    ids = np.full(len(pts), -1, np.int64)
    for i in range(n_keyframes):
        T = np.eye(4)
        T[0, 3] = 0.15 * i
        kf, vis = observing_keyframe(first_id + i, T, T, pts, rng, 0.3, CAM)
        kf.map_id = map_id
        mp.add_keyframe(kf)
        seen = ids[vis] >= 0
        mp.add_observations(kf, np.flatnonzero(seen), ids[vis[seen]])
        ids[vis[~seen]] = mp.create_points(kf, np.flatnonzero(~seen), pts[vis[~seen]])
        mp.update_connections(kf.id)
    return mp
