"""vslam.slam.geometry: the SE(3)/SO(3) helpers against independent implementations.

Truth: scipy's ``Rotation`` (rotation vectors ↔ matrices), scipy's matrix exponential and
logarithm of the 4×4 twist (the SE(3) exp/log by definition), ``np.cross`` (skew matrices),
``np.linalg.inv`` (rigid inverses), homogeneous matrix products (transforms) and scipy's polar
decomposition (the nearest rotation). The exp/log round trip and ``orthonormalize`` of a
scaled matrix are already in tests/slam/frontend/test_tracking.py and not repeated.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from vslam.slam.geometry import (
    invert,
    orthonormalize,
    se3_exp,
    se3_log,
    skew,
    so3_exp,
    so3_log,
    transform,
)


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n,3) random unit axes."""
    a = rng.normal(size=(n, 3))
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def _twist(xi: np.ndarray) -> np.ndarray:
    """The 4×4 Lie-algebra matrix of ``(rho, phi)``: [[phi^, rho], [0, 0]] (written out)."""
    rho, (x, y, z) = xi[:3], xi[3:]
    m = np.zeros((4, 4))
    m[:3, :3] = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
    m[:3, 3] = rho
    return m


def test_skew_is_the_cross_product_matrix() -> None:
    """skew(v) @ w == v × w, for one vector and for a stack (the batched form)."""
    rng = np.random.default_rng(0)
    v, w = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    k = skew(v)
    assert k.shape == (5, 3, 3)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", k, w), np.cross(v, w), atol=1e-14)
    np.testing.assert_allclose(skew(v[0]) @ w[0], np.cross(v[0], w[0]), atol=1e-14)
    np.testing.assert_array_equal(k, -np.swapaxes(k, -1, -2))  # skew-symmetric


def test_so3_exp_equals_scipy_rotvec() -> None:
    """Rodrigues' formula equals scipy's rotation-vector conversion, tiny to large angles."""
    rng = np.random.default_rng(1)
    axes = _unit(rng, 40)
    angles = np.concatenate([[0.0, 1e-12, 1e-9, 5e-9, 1e-7, 1e-4], rng.uniform(0, np.pi, 30),
                             [np.pi - 1e-6, np.pi, 2.5 * np.pi, 7.0]])
    for a, th in zip(axes, angles, strict=True):
        want = Rotation.from_rotvec(a * th).as_matrix()
        np.testing.assert_allclose(so3_exp(a * th), want, atol=2e-15)


@pytest.mark.parametrize("scale", [0.0, 1e-12, 1e-9, 1e-6, 1e-3, 0.5, 2.0, 3.0])
def test_so3_log_equals_scipy_rotvec(scale: float) -> None:
    """so3_log(R) is scipy's rotation vector of R (angles in [0, π), away from π)."""
    rng = np.random.default_rng(2)
    for a in _unit(rng, 25):
        v = a * scale
        got = so3_log(Rotation.from_rotvec(v).as_matrix())
        # |error| ≤ 1e-12 rad (scipy's own round trip is ~1e-15 here)
        np.testing.assert_allclose(got, v, atol=1e-12, rtol=0)


def test_so3_log_at_a_half_turn_gives_back_the_rotation() -> None:
    """At exactly π the axis sign is free: the result has angle π and exponentiates to R."""
    rng = np.random.default_rng(3)
    for a in _unit(rng, 20):
        R = Rotation.from_rotvec(a * np.pi).as_matrix()
        got = so3_log(R)
        assert np.linalg.norm(got) == pytest.approx(np.pi, abs=1e-9)
        np.testing.assert_allclose(so3_exp(got), R, atol=1e-9)


def test_so3_log_near_a_half_turn_equals_scipy() -> None:
    """Within 1e-4 of π, so3_log still agrees with scipy's rotation vector to 1e-9 rad."""
    rng = np.random.default_rng(4)
    for gap in (1e-4, 2e-5, 9e-6, 1e-6):
        for a in _unit(rng, 50):
            v = a * (np.pi - gap)
            # scipy recovers v from this matrix to ~1e-15 (Shepperd's method, then atan2)
            got = so3_log(Rotation.from_rotvec(v).as_matrix())
            np.testing.assert_allclose(got, v, atol=1e-9, rtol=0)


def test_se3_exp_equals_the_matrix_exponential_of_the_twist() -> None:
    """se3_exp(ξ) == expm(ξ^) (scipy's Padé matrix exponential), small to large rotations."""
    rng = np.random.default_rng(5)
    for scale in (1e-10, 1e-6, 0.1, 1.0, 2.5):
        for _ in range(8):
            xi = np.concatenate([rng.normal(scale=3.0, size=3), _unit(rng, 1)[0] * scale])
            want = scipy.linalg.expm(_twist(xi))
            np.testing.assert_allclose(se3_exp(xi), want, atol=1e-11)


def test_se3_exp_of_a_pure_translation_or_rotation() -> None:
    """ξ = (ρ, 0) is the translation ρ; ξ = (0, φ) is the rotation φ about the origin."""
    rho = np.array([1.0, -2.0, 0.5])
    T = se3_exp(np.concatenate([rho, np.zeros(3)]))
    np.testing.assert_array_equal(T[:3, :3], np.eye(3))
    np.testing.assert_allclose(T[:3, 3], rho, atol=1e-15)
    phi = np.array([0.0, 0.0, np.pi / 2])
    T = se3_exp(np.concatenate([np.zeros(3), phi]))
    np.testing.assert_allclose(T[:3, :3] @ [1.0, 0, 0], [0, 1.0, 0], atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], 0.0, atol=1e-15)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1.0])


def test_se3_log_equals_the_matrix_logarithm() -> None:
    """se3_log(T) is the twist of scipy's principal logm(T) (rotations below π), and
    expm of that twist is T again."""
    rng = np.random.default_rng(6)
    for k in range(16):
        R = Rotation.from_rotvec(_unit(rng, 1)[0] * rng.uniform(0.01, 3.0)).as_matrix()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, rng.normal(scale=2.0, size=3)
        xi = se3_log(T)
        np.testing.assert_allclose(scipy.linalg.expm(_twist(xi)), T, atol=1e-11)
        if k < 4:  # logm is ~60 ms a call: a few suffice
            L = np.real(scipy.linalg.logm(T))
            want = np.array([L[0, 3], L[1, 3], L[2, 3], L[2, 1], L[0, 2], L[1, 0]])
            np.testing.assert_allclose(xi, want, atol=1e-9)


def test_invert_equals_the_general_inverse_single_and_stacked() -> None:
    """invert(T) == np.linalg.inv(T) for rigid T, one pose and an (N,4,4) stack."""
    rng = np.random.default_rng(7)
    n = 12
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=7).as_matrix()
    T[:, :3, 3] = rng.normal(scale=5.0, size=(n, 3))
    np.testing.assert_allclose(invert(T), np.linalg.inv(T), atol=1e-12)
    np.testing.assert_allclose(invert(T[3]), np.linalg.inv(T[3]), atol=1e-12)
    np.testing.assert_allclose(invert(T[3]) @ T[3], np.eye(4), atol=1e-12)


def test_transform_equals_the_homogeneous_product() -> None:
    """transform(T, X) == (T @ [X; 1])[:3] row by row."""
    rng = np.random.default_rng(8)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=8).as_matrix()
    T[:3, 3] = [0.3, -1.0, 2.0]
    X = rng.normal(size=(30, 3))
    Xh = np.column_stack([X, np.ones(30)])
    np.testing.assert_allclose(transform(T, X), (Xh @ T.T)[:, :3], atol=1e-13)
    assert transform(T, np.zeros((0, 3))).shape == (0, 3)


def test_orthonormalize_is_the_nearest_rotation() -> None:
    """A perturbed rotation block becomes its polar factor (the nearest orthogonal matrix in
    Frobenius norm), the translation is kept and the bottom row reset to (0, 0, 0, 1)."""
    rng = np.random.default_rng(9)
    n = 6
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=9).as_matrix() + rng.normal(
        scale=1e-3, size=(n, 3, 3))
    T[:, :3, 3] = rng.normal(size=(n, 3))
    T[:, 3, :3] = 1e-9  # a drifted bottom row
    out = orthonormalize(T)
    for i in range(n):
        polar, _ = scipy.linalg.polar(T[i, :3, :3])
        np.testing.assert_allclose(out[i, :3, :3], polar, atol=1e-12)
        assert np.linalg.det(out[i, :3, :3]) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(out[:, :3, 3], T[:, :3, 3])
    np.testing.assert_array_equal(out[:, 3], np.tile([0, 0, 0, 1.0], (n, 1)))
    assert not np.shares_memory(out, T) and T[0, 3, 0] == 1e-9  # the input is not modified


def test_orthonormalize_turns_a_reflection_into_a_rotation() -> None:
    """A block with det −1 (a mirrored rotation) comes back with det +1."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", 0.4).as_matrix() @ np.diag([1.0, 1.0, -1.0])
    R = orthonormalize(T)[:3, :3]
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
