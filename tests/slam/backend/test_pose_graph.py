"""Essential-graph optimisation closes a drifted loop; points follow their keyframes."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vslam.slam.backend.pose_graph import (
    EDGE_COVIS,
    EDGE_LOOP,
    EDGE_TREE,
    PoseGraphError,
    PoseGraphParams,
    correct_points,
    optimize_essential_graph,
    relative_poses,
)


def circle_truth(n: int = 40, radius: float = 10.0) -> NDArray[np.float64]:
    """n camera poses T_wc on a horizontal circle, heading along the tangent."""
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = radius * np.sin(th)
    T[:, 1, 3] = radius * (1 - np.cos(th))
    T[:, :3, :3] = Rotation.from_euler("z", th[:, None]).as_matrix()
    return T


def compose_chain(T0: NDArray[np.float64], rel: NDArray[np.float64]) -> NDArray[np.float64]:
    """Dead reckoning: T_k = T_{k-1} rel_{k-1,k}."""
    out = [T0]
    for R in rel:
        out.append(out[-1] @ R)
    return np.array(out)


def drifted_loop(seed: int = 0) -> tuple[NDArray[np.float64], NDArray[np.float64], dict]:
    """Truth, dead-reckoned poses and the essential-graph edges of a drifted 40-pose loop."""
    rng = np.random.default_rng(seed)
    truth = circle_truth()
    n = len(truth)
    i = np.arange(n - 1)
    rel_true = relative_poses(truth, i, i + 1)
    bias = np.eye(4)
    bias[:3, :3] = Rotation.from_euler("zyx", [0.4, 0.15, 0.1], degrees=True).as_matrix()
    odo = rel_true @ bias
    odo[:, :3, 3] *= 1.02  # 2 % scale-like drift in translation
    odo[:, :3, 3] += rng.normal(0.0, 0.005, (n - 1, 3))
    drifted = compose_chain(truth[0], odo)
    # Covisibility edges i -> i+2 measured from the drifted map (as ORB-SLAM takes them).
    ci = np.arange(n - 2)
    edges = {
        "i": np.concatenate([i, ci, [n - 1]]),
        "j": np.concatenate([i + 1, ci + 2, [0]]),
        "rel": np.concatenate(
            [odo, relative_poses(drifted, ci, ci + 2), relative_poses(truth, [n - 1], [0])]
        ),
        "kind": np.concatenate(
            [np.full(n - 1, EDGE_TREE), np.full(n - 2, EDGE_COVIS), [EDGE_LOOP]]
        ),
    }
    return truth, drifted, edges


def path_length(T: NDArray[np.float64]) -> float:
    return float(np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1).sum())


# Cauchy is left out on purpose: it is non-convex and, from a drifted start where the loop edge
# carries a ~50-sigma residual, it down-weights the true loop and does not close it.
@pytest.mark.parametrize(("robust", "kernel"), [(True, "huber"), (False, "huber")])
def test_loop_edge_brings_end_pose_back(robust: bool, kernel: str) -> None:
    truth, drifted, e = drifted_loop()
    length = path_length(truth)
    end_err_before = np.linalg.norm(drifted[-1, :3, 3] - truth[-1, :3, 3])
    # The drift is large enough that the test means something (several % of the path).
    assert end_err_before > 0.03 * length
    out = optimize_essential_graph(
        drifted,
        e["i"],
        e["j"],
        e["rel"],
        e["kind"],
        fixed_kf=0,
        robust=robust,
        params=PoseGraphParams(kernel=kernel),  # type: ignore[arg-type]
    )
    end_err = np.linalg.norm(out[-1, :3, 3] - truth[-1, :3, 3])
    assert end_err < 0.01 * length
    # Every pose improves on average, and height drift (from the pitch/roll bias) is removed.
    err_before = np.linalg.norm(drifted[:, :3, 3] - truth[:, :3, 3], axis=1)
    err_after = np.linalg.norm(out[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert err_after.mean() < 0.3 * err_before.mean()
    assert np.abs(out[:, 2, 3]).max() < 0.5 * np.abs(drifted[:, 2, 3]).max()
    np.testing.assert_array_equal(out[0], drifted[0])
    # Rotations stay rotations.
    R = out[:, :3, :3]
    np.testing.assert_allclose(
        R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )


def test_without_loop_edge_nothing_is_corrected() -> None:
    _truth, drifted, e = drifted_loop()
    keep = e["kind"] != EDGE_LOOP
    out = optimize_essential_graph(
        drifted, e["i"][keep], e["j"][keep], e["rel"][keep], e["kind"][keep]
    )
    np.testing.assert_allclose(out[:, :3, 3], drifted[:, :3, 3], atol=1e-6)


def test_relative_poses_matches_matrix_algebra() -> None:
    truth = circle_truth(8)
    rel = relative_poses(truth, [1, 5], [3, 0])
    np.testing.assert_allclose(rel[0], np.linalg.inv(truth[1]) @ truth[3], atol=1e-12)
    np.testing.assert_allclose(rel[1], np.linalg.inv(truth[5]) @ truth[0], atol=1e-12)


def test_correct_points_moves_points_with_reference_keyframe() -> None:
    rng = np.random.default_rng(1)
    old = circle_truth(6)
    new = old.copy()
    new[3] = old[3] @ np.vstack(
        [
            np.hstack([Rotation.from_euler("z", 0.2).as_matrix(), [[0.5], [-0.2], [0.1]]]),
            [0, 0, 0, 1],
        ]
    )
    pts = rng.normal(0.0, 5.0, (50, 3))
    ref = rng.integers(0, 6, 50)
    out = correct_points(pts, ref, old, new)
    for p, q, r in zip(pts, out, ref, strict=True):  # reference: per-point matrix algebra
        expect = (new[r] @ np.linalg.inv(old[r]) @ np.append(p, 1.0))[:3]
        np.testing.assert_allclose(q, expect, atol=1e-9)
    # Points of unchanged keyframes do not move; their position relative to the keyframe holds.
    np.testing.assert_allclose(out[ref != 3], pts[ref != 3], atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"edges_j": np.array([5])}, "index keyframes"),
        ({"edges_j": np.array([0])}, "self-edges"),
        ({"edge_kind": np.array([7])}, "edge_kind"),
        ({"rel_ij": np.full((1, 4, 4), np.nan)}, "rel_ij"),
        ({"fixed_kf": 9}, "fixed_kf"),
    ],
)
def test_bad_inputs_raise(kwargs: dict, needle: str) -> None:
    args = {
        "kf_poses_wc": circle_truth(3),
        "edges_i": np.array([0]),
        "edges_j": np.array([1]),
        "rel_ij": np.eye(4)[None],
        "edge_kind": np.array([EDGE_TREE]),
    }
    args.update(kwargs)
    with pytest.raises(PoseGraphError, match=needle):
        optimize_essential_graph(**args)
