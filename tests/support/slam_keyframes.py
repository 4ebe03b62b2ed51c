"""Test helper shared by the back-end tests: a keyframe at an estimated pose observing the true
3-D points its true pose sees, with pixel noise (the drifted-map fixture of loop closing and
global BA)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.slam.backend.map import KeyFrame
from vslam.slam.geometry import invert

__all__ = ["CAM", "observing_keyframe"]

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
