"""vslam.metrics.ape: absolute pose error on trajectories whose errors are known in closed form.

Truth: an estimate offset by a constant transform has a constant, analytic error per pose
(the offset's norm and angle; ‖R − I‖_F = 2√2·sin(θ/2)); after the right alignment it is 0;
a scaled estimate has the scale recovered and an error |1 − 1/s|·‖p‖ without it; and every
relation equals evo's definition E = T_est⁻¹·T_ref evaluated with plain numpy 4×4 matrices.
The evo reference numbers (tests/metrics/test_reference.py) and the random SE(3)/Sim(3)
recovery (tests/metrics/test_properties.py) are not repeated here.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.errors import AssociationError, SettingsError
from vslam.io.kitti_poses import MatrixTrajectory
from vslam.metrics import AssociationSettings, ape, ape_errors
from vslam.metrics.ape import RELATIONS, pose_error_values
from vslam.trajectory import Trajectory

N = 40


def _ref(seed: int = 0, n: int = N) -> Trajectory:
    """A curved 3-D path with varied orientations, stamps 0.1 s apart."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 2 * np.pi, n)
    p = np.column_stack([5 * np.cos(t), 3 * np.sin(t), 0.5 * t + rng.normal(0, 0.1, n)])
    q = Rotation.from_rotvec(rng.normal(scale=0.8, size=(n, 3))).as_quat()
    return Trajectory(np.arange(n) * 0.1, p, q, name="ref")


def _rigid(rotvec: list[float], t: list[float]) -> np.ndarray:
    """4×4 rigid transform."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    m[:3, 3] = t
    return m


def _matrix_errors(ref: Trajectory, est: Trajectory) -> dict[str, np.ndarray]:
    """Every relation from E = inv(T_est) @ T_ref with numpy's general inverse (evo's text)."""
    E = np.linalg.inv(est.matrices()) @ ref.matrices()
    R = E[:, :3, :3]
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)
    return {
        "trans": np.linalg.norm(E[:, :3, 3], axis=1),
        "rot-rad": np.arccos(cos),
        "rot-deg": np.degrees(np.arccos(cos)),
        "rot-part": np.linalg.norm(R - np.eye(3), axis=(1, 2)),
        "full": np.linalg.norm(E - np.eye(4), axis=(1, 2)),
    }


def test_constant_translation_offset_is_its_norm_then_zero_after_se3() -> None:
    """est = ref shifted by c: every APE (trans) is ‖c‖ unaligned, 0 after SE(3) alignment."""
    ref = _ref()
    c = np.array([0.3, -0.4, 1.2])  # ‖c‖ = 1.3
    est = Trajectory(ref.timestamps, ref.positions + c, ref.quaternions, name="est")
    res = ape(ref, est)
    np.testing.assert_allclose(res.errors, 1.3, rtol=1e-12)
    assert res.stats.rmse == pytest.approx(1.3, rel=1e-12) and res.stats.pairs == N
    al = ape(ref, est, align="se3")
    assert al.stats.max < 1e-9
    np.testing.assert_allclose(al.alignment.translation, -c, atol=1e-9)
    np.testing.assert_allclose(al.alignment.rotation, np.eye(3), atol=1e-12)
    # rotations were untouched: rotational APE is 0 either way
    assert ape(ref, est, relation="rot-deg").stats.max < 1e-6


def test_global_rigid_offset_has_the_offsets_angle_at_every_pose() -> None:
    """ref = G·est: E_i = T_ref,i⁻¹·G·T_ref,i is a conjugate of G, so the rotation error is
    G's angle θ at every pose (rot-part 2√2·sin(θ/2)); SE(3) alignment removes it."""
    ref = _ref(1)
    theta = 0.5
    G = _rigid([0.0, theta * 0.6, theta * 0.8], [2.0, -1.0, 0.5])
    Ginv = np.linalg.inv(G)
    est = Trajectory.from_matrices(ref.timestamps, Ginv @ ref.matrices(), "est")
    deg = ape(ref, est, relation="rot-deg").errors
    np.testing.assert_allclose(deg, np.degrees(theta), rtol=1e-9)
    np.testing.assert_allclose(ape(ref, est, relation="rot-rad").errors, theta, rtol=1e-9)
    np.testing.assert_allclose(ape(ref, est, relation="rot-part").errors,
                               2 * np.sqrt(2) * np.sin(theta / 2), rtol=1e-9)
    for relation in RELATIONS:
        assert ape(ref, est, relation=relation, align="se3").stats.max < 1e-6, relation


def test_body_frame_offset_is_constant_in_every_relation() -> None:
    """est = ref·M (a fixed camera-to-body offset): E = M⁻¹ at every pose, so trans = ‖t_M‖,
    rot = angle(M) and full = √(4(1 − cos θ) + ‖t_M‖²), all constant."""
    ref = _ref(2)
    theta, t = 0.3, np.array([0.1, 0.2, -0.2])  # ‖t‖ = 0.3
    M = _rigid([theta, 0.0, 0.0], t)
    est = ref.right_multiply(M)
    want = {"trans": 0.3, "rot-rad": theta, "rot-deg": np.degrees(theta),
            "rot-part": 2 * np.sqrt(2) * np.sin(theta / 2),
            "full": np.sqrt(4 * (1 - np.cos(theta)) + 0.09)}
    for relation, value in want.items():
        np.testing.assert_allclose(ape(ref, est, relation=relation).errors, value, rtol=1e-9,
                                   err_msg=relation)


@pytest.mark.parametrize("relation", RELATIONS)
def test_relations_equal_the_matrix_definition(relation: str) -> None:
    """On a noisy estimate each relation equals evo's E = T_est⁻¹T_ref done with 4×4 matrices."""
    ref = _ref(3)
    rng = np.random.default_rng(3)
    noise = Trajectory(ref.timestamps, rng.normal(scale=0.2, size=(N, 3)),
                       Rotation.from_rotvec(rng.normal(scale=0.3, size=(N, 3))).as_quat())
    est = ref.compose(noise)
    want = _matrix_errors(ref, est)[relation]
    np.testing.assert_allclose(ape(ref, est, relation=relation).errors, want, rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_allclose(ape_errors(ref, est, relation), want, rtol=1e-9, atol=1e-12)


def test_known_scale_is_recovered_by_scale_and_sim3_alignment() -> None:
    """est = ref/s: unaligned error |1 − 1/s|·‖p_i‖; ``scale`` and ``sim3`` recover s exactly
    (ref = s·est) and leave 0; SE(3) cannot, so its error stays well above 0."""
    ref = _ref(4)
    s = 2.5
    est = Trajectory(ref.timestamps, ref.positions / s, ref.quaternions, name="est")
    np.testing.assert_allclose(ape(ref, est).errors,
                               (1 - 1 / s) * np.linalg.norm(ref.positions, axis=1), rtol=1e-12)
    for method in ("scale", "sim3"):
        res = ape(ref, est, align=method)
        assert res.scale == pytest.approx(s, rel=1e-12), method
        assert res.stats.max < 1e-9, method
        assert res.to_json()["scale"] == pytest.approx(s, rel=1e-12)
    assert ape(ref, est, align="se3").stats.rmse > 1.0
    # a rotated, shifted and scaled copy: sim3 still recovers s (ref = s·R·est + t)
    G = _rigid([0.2, -0.1, 0.7], [3.0, 1.0, -2.0])
    moved = Trajectory.from_matrices(ref.timestamps, G @ est.matrices())
    assert ape(ref, moved, align="sim3").scale == pytest.approx(s, rel=1e-9)


def test_alignment_on_the_first_poses_only() -> None:
    """est = G⁻¹·ref, plus a 0.5 m shift d after pose 20: aligning on the first 20 poses
    recovers G exactly, so those have 0 error and the rest ‖d‖ = 0.5 (a rotation keeps it)."""
    ref = _ref(5)
    G = _rigid([0.1, 0.2, 0.3], [1.0, 2.0, 3.0])
    est = Trajectory.from_matrices(ref.timestamps, np.linalg.inv(G) @ ref.matrices())
    p = est.positions.copy()
    p[20:] += [0.0, 0.3, 0.4]
    est = Trajectory(est.timestamps, p, est.quaternions)
    res = ape(ref, est, align="se3", n_to_align=20)
    np.testing.assert_allclose(res.errors[:20], 0.0, atol=1e-9)
    np.testing.assert_allclose(res.errors[20:], 0.5, rtol=1e-9)
    np.testing.assert_allclose(res.alignment.matrix(), G, atol=1e-9)


def test_pairs_come_from_the_association() -> None:
    """An estimate at every other reference stamp (+3 ms) is paired with those poses only;
    pairs are (k, k) rows of the associated trajectories, and a pose beyond max_diff is not."""
    ref = _ref(6)
    idx = np.arange(0, N, 2)
    c = np.array([0.0, 0.0, 0.25])
    stamps = ref.timestamps[idx] + 0.003
    stamps[-1] += 0.5  # 0.503 s from the nearest reference stamp: not paired
    est = Trajectory(stamps, ref.positions[idx] + c, ref.quaternions[idx], name="est")
    res = ape(ref, est)
    assert res.stats.pairs == idx.size - 1
    np.testing.assert_allclose(res.errors, 0.25, rtol=1e-12)
    np.testing.assert_array_equal(res.pairs, np.column_stack([np.arange(idx.size - 1)] * 2))
    assert res.reference is not None and res.aligned_estimate is not None
    np.testing.assert_array_equal(res.reference.positions, ref.positions[idx[:-1]])
    assert (res.metric, res.relation, res.align, res.ref_name, res.est_name) == (
        "ape", "trans", "none", "ref", "est")
    # by index: est pose k against ref pose k, whatever the stamps say
    same = Trajectory(ref.timestamps + 100.0, ref.positions + c, ref.quaternions)
    by_index = ape(ref, same, association=AssociationSettings(method="index"))
    np.testing.assert_allclose(by_index.errors, 0.25, rtol=1e-12)


def test_raw_rotation_blocks_are_used_verbatim_by_rot_part() -> None:
    """KITTI blocks R·S with a shear S (not orthonormal): E's rotation is (RS)ᵀ(RS) = SᵀS, so
    rot-part of the trajectory against itself is ‖SᵀS − I‖_F = √(2·10⁻⁶ + 10⁻¹²), not 0, as evo
    computes it; ``trans`` only reads positions and stays 0."""
    base = _ref(7, n=6)
    S = np.eye(3)
    S[0, 1] = 1e-3
    raw = base.rotations.as_matrix() @ S
    t = MatrixTrajectory(base.timestamps, base.positions, base.quaternions,
                         rotation_matrices=raw)
    np.testing.assert_allclose(ape_errors(t, t, "rot-part"), np.sqrt(2e-6 + 1e-12), rtol=1e-9)
    np.testing.assert_array_equal(ape_errors(t, t, "trans"), np.zeros(6))
    # the quaternions alone (an ordinary trajectory) give 0
    np.testing.assert_allclose(ape_errors(base, base, "rot-part"), 0.0, atol=1e-15)


def test_pose_error_values_equal_scipy_and_refuse_unknown_relations() -> None:
    """rot-rad/rot-deg are scipy's rotation magnitudes; a relation outside RELATIONS raises."""
    rot = Rotation.from_rotvec(np.random.default_rng(8).normal(size=(10, 3)))
    trans = np.ones((10, 3))
    np.testing.assert_allclose(pose_error_values(rot, trans, "rot-rad"), rot.magnitude(),
                               rtol=1e-12)
    np.testing.assert_allclose(pose_error_values(rot, trans, "rot-deg"),
                               np.degrees(rot.magnitude()), rtol=1e-12)
    np.testing.assert_allclose(pose_error_values(rot, trans, "trans"), np.sqrt(3.0), rtol=1e-15)
    with pytest.raises(SettingsError, match="unknown pose relation 'angle'"):
        pose_error_values(rot, trans, "angle")


def test_bad_arguments_are_refused() -> None:
    """Unknown relation (SettingsError) and unequal lengths to ape_errors (AssociationError)."""
    ref = _ref(9)
    with pytest.raises(SettingsError, match="unknown pose relation"):
        ape(ref, ref, relation="angle_deg")
    with pytest.raises(AssociationError, match="equal lengths, got 40 and 39"):
        ape_errors(ref, ref[0:39])
