"""The BA worker process (vslam.slam.backend.ba_worker): work goes to another process when
enabled, runs in this one when disabled, and a bundle-adjustment problem solved there equals
the in-process solve."""

from __future__ import annotations

import os

import numpy as np

from vslam.slam.backend.ba_worker import BAWorker


def test_disabled_worker_runs_in_this_process_and_never_spawns() -> None:
    w = BAWorker(False)
    assert w.run(os.getpid) == os.getpid()
    assert w.solve(None, None) is None  # type: ignore[arg-type]  # the caller solves it
    assert not w.started
    w.set_abort()  # no process: a no-op, not an error
    w.shutdown()


def test_enabled_worker_runs_in_a_spawned_process_until_shut_down() -> None:
    w = BAWorker(True)
    try:
        assert not w.started  # spawned on first use
        assert w.run(os.getpid) != os.getpid()
        assert w.started
    finally:
        w.shutdown()
    assert not w.started


def test_local_ba_in_the_worker_equals_the_in_process_one() -> None:
    """A two-keyframe window with one fixed pose: the worker's result is the same solve."""
    from tests.support.slam_keyframes import CAM
    from vslam.slam.backend.ba_problem import BAProblem
    from vslam.slam.backend.local_ba import bundle_adjust

    rng = np.random.default_rng(4)
    pts = rng.uniform([-2, -1, 4], [2, 1, 8], (40, 3))
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, 0, 3] = -0.3  # T_cw of a camera 0.3 m to the right
    obs_kf = np.repeat([0, 1], 40)
    obs_pt = np.tile(np.arange(40), 2)
    pc = np.concatenate([pts @ p[:3, :3].T + p[:3, 3] for p in poses])
    obs_uvr = CAM.project(pc) + rng.normal(0, 0.5, (80, 3))
    noisy = pts + rng.normal(0, 0.05, pts.shape)
    problem = BAProblem(poses, np.array([True, False]), noisy, obs_kf, obs_pt, obs_uvr,
                        np.zeros(80, np.int64), np.ones(8), iterations=10)
    w = BAWorker(True)
    try:
        remote = w.solve(CAM, problem)
    finally:
        w.shutdown()
    local = bundle_adjust(CAM, problem)
    assert remote is not None
    np.testing.assert_allclose(remote.kf_poses_cw, local.kf_poses_cw, atol=1e-9)
    np.testing.assert_allclose(remote.points_w, local.points_w, atol=1e-9)
    # and the BA did its job: from ~4 px (5 cm point noise) down to the 0.5 px pixel noise
    assert local.final_rms_px < 0.6 < 2.0 < local.initial_rms_px
