"""Losing tracking on purpose in the built-in world (issue 16 item 2): ``blackout=T0:T1``
(black frames), ``kidnap=T[:F]`` (the camera jumps F of a lap ahead at T s), ``start=F`` (the
run begins F of a lap along the path) and ``noise_seed=N`` (another sensor-noise draw of the
same world).

Truth is the plain sequence and a dense sampling of one lap of its camera poses: a kidnapped or
shifted camera must sit on the path (nearest dense pose within 1 mm and 0.01°) at the arc
length the option names, and everything the option does not touch must be byte-identical.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.support.bad_input import Case, check_case
from vslam.errors import SequenceError
from vslam.io import open_sequence
from vslam.io.synthetic.rig import camera_poses_from_robot

SMALL = "width=160&height=120"
#: Only the options under test change between a sequence and its plain twin.
PLAIN = f"synthetic:lemniscate?laps=0.02&{SMALL}"


N_DENSE = 20000


def _dense_lap():
    """Camera poses along one whole lap from the curve itself, sampled densely (the reference
    the jumps must land on): flat ground, the sequence's own mount."""
    seq = open_sequence(PLAIN)
    s = np.linspace(0.0, seq.path.curve.lap_length, N_DENSE + 1)
    mats = camera_poses_from_robot(*seq.path.curve.evaluate(s), seq.mount)
    return seq, mats[:, :3, 3], mats[:, :3, :3]


def _arc_fraction(pos: np.ndarray, rot: np.ndarray, dense) -> tuple[float, float]:
    """(fraction of a lap, distance m) of the dense-lap pose nearest to (pos, rot)."""
    _seq, dpos, drot = dense
    d = np.linalg.norm(dpos - pos, axis=1) + np.linalg.norm(drot - rot, axis=(1, 2))
    k = int(np.argmin(d))
    return k / (len(dpos) - 1), float(np.linalg.norm(dpos[k] - pos))


def test_blackout_frames_are_black_and_every_other_frame_is_unchanged() -> None:
    plain = open_sequence(PLAIN)
    dark = open_sequence(f"{PLAIN}&blackout=0.5:1.0,1.5:1.6")
    t = plain.timestamps()
    want_black = ((t >= 0.5) & (t < 1.0)) | ((t >= 1.5) & (t < 1.6))
    assert want_black.sum() == 12  # 20 Hz: 0.50…0.95 s and 1.50, 1.55 s
    np.testing.assert_array_equal(dark.ground_truth.positions, plain.ground_truth.positions)
    edges = np.flatnonzero(np.diff(want_black.astype(int)))
    check = sorted({0, len(t) - 1, *edges, *(edges + 1)})  # each side of every edge
    assert want_black[check].any() and not want_black[check].all()
    for i in check:
        f = dark.frame(i)
        if want_black[i]:
            assert not f.left.any() and not f.right.any(), f"frame {i} at {t[i]} s not black"
            assert f.left.shape == plain.frame(i).left.shape
        else:
            g = plain.frame(i)
            np.testing.assert_array_equal(f.left, g.left)
            np.testing.assert_array_equal(f.right, g.right)


def test_kidnap_moves_the_camera_a_quarter_lap_ahead_on_the_path() -> None:
    dense = _dense_lap()
    lap_s = dense[0].path.curve.lap_length / dense[0].path.speed
    seq = open_sequence(f"{PLAIN}&kidnap=1.0")
    plain = open_sequence(PLAIN)
    t = seq.timestamps()
    before, after = t < 1.0, t >= 1.0
    pos, rot = seq.ground_truth.positions, seq.ground_truth.rotations.as_matrix()
    np.testing.assert_array_equal(pos[before], plain.ground_truth.positions[before])
    for i in np.flatnonzero(after):
        frac, dist = _arc_fraction(pos[i], rot[i], dense)
        assert dist < dense[0].path.curve.lap_length / N_DENSE, f"frame {i}: {dist} m off"
        want = (t[i] / lap_s + 0.25) % 1.0
        assert abs(frac - want) < 2.0 / N_DENSE, (i, frac, want)
    jump = np.linalg.norm(pos[np.argmax(after)] - pos[np.argmax(after) - 1])
    assert jump > 10 * dense[0].path.speed / 20.0  # far more than one frame's travel


def test_kidnap_with_a_fraction_lands_where_start_begins() -> None:
    """After the jump (T=0: from the first frame) the kidnapped camera and a run starting at
    the same fraction see the same poses and the same images."""
    a = open_sequence(f"{PLAIN}&kidnap=0:0.5")
    b = open_sequence(f"{PLAIN}&start=0.5")
    np.testing.assert_array_equal(a.ground_truth.positions, b.ground_truth.positions)
    for i in (0, len(a) - 1):
        np.testing.assert_array_equal(a.frame(i).left, b.frame(i).left)


def test_start_begins_the_run_at_a_fraction_of_the_lap_and_the_ins_follows() -> None:
    dense = _dense_lap()
    seq = open_sequence(f"{PLAIN}&start=0.5")
    frac, dist = _arc_fraction(seq.ground_truth.positions[0],
                               seq.ground_truth.rotations.as_matrix()[0], dense)
    assert dist < 1e-3 and abs(frac - 0.5) < 1e-2
    plain = open_sequence(PLAIN)
    assert np.linalg.norm(seq.ground_truth.positions[0] - plain.ground_truth.positions[0]) > 1.0
    # The INS sees the same (shifted) motion: within its noise (5 cm) of the truth.
    ins0 = seq.ins.positions[0]
    assert np.linalg.norm(ins0 - seq.ground_truth.positions[0]) < 0.3


def test_noise_seed_redraws_the_sensor_noise_of_the_same_world() -> None:
    """Read noise and the auto-exposure wander are the sensor's: with the wander off, two
    draws differ by read noise only; with both off they are the same images."""
    a = open_sequence(f"{PLAIN}&exposure=0")
    b = open_sequence(f"{PLAIN}&exposure=0&noise_seed=7")
    np.testing.assert_array_equal(a.ground_truth.positions, b.ground_truth.positions)
    fa, fb = a.frame(3).left.astype(float), b.frame(3).left.astype(float)
    diff = np.abs(fa - fb).mean()
    # Two independent N(0, 2²) draws: E|d| = 2·√2·√(2/π) ≈ 2.26 grey levels (less where clipped).
    assert 1.0 < diff < 3.5, diff
    quiet_a = open_sequence(f"{PLAIN}&noise=0&exposure=0").frame(3).left
    quiet_b = open_sequence(f"{PLAIN}&noise=0&exposure=0&noise_seed=7").frame(3).left
    np.testing.assert_array_equal(quiet_a, quiet_b)


def test_the_new_options_round_trip_through_the_uri() -> None:
    seq = open_sequence(f"{PLAIN}&blackout=0.5:1,2:2.5&kidnap=1.5:0.3&start=0.2&noise_seed=4")
    again = open_sequence(seq.uri)
    assert again.config == seq.config
    assert "blackout=0.5%3A1%2C2%3A2.5" in seq.uri


@pytest.mark.parametrize("query, expect", [
    ("blackout=1:0.5", "expected T0:T1"),
    ("blackout=nan:1", "expected T0:T1"),
    ("blackout=1", "expected T0:T1"),
    ("kidnap=1:1.5", "expected T[:F]"),
    ("kidnap=-1", "expected T[:F]"),
    ("start=1", "start"),
    ("noise_seed=-3", "noise_seed"),
])
def test_bad_values_are_refused_with_the_option_named(query: str, expect: str) -> None:
    with pytest.raises(SequenceError, match=query.split("=")[0]) as err:
        open_sequence(f"{PLAIN}&{query}")
    assert expect in str(err.value)


def test_kidnap_and_start_need_a_closed_path() -> None:
    with pytest.raises(SequenceError, match="expected a closed path"):
        open_sequence("synthetic:straight?distance=2&kidnap=1")


CASES = [
    Case("synthetic_blackout_reversed", ["run", f"{PLAIN}&blackout=2:1", "--out", "{tmp}/o"],
         ("blackout", "expected T0:T1")),
    Case("synthetic_kidnap_straight", ["run", "synthetic:straight?kidnap=1", "--out", "{tmp}/o"],
         ("kidnap", "expected a closed path")),
]


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_cli_refuses_bad_tracking_loss_options(case: Case, tmp_path, capsys) -> None:
    check_case(case, tmp_path, None, capsys)


def test_wheel_speeds_follow_the_path_across_a_kidnap() -> None:
    """The robot bag's wheels turn at the path speed through the jump (no spike at T): the
    wheels know nothing of the teleport, like a real kidnapped robot's."""
    from vslam.io.synthetic.bagwriter import wheel_speeds

    seq = open_sequence(f"{PLAIN}&kidnap=1.0&start=0.3")
    t = np.arange(0.0, float(seq.timestamps()[-1]), 0.01)
    w = wheel_speeds(seq, t, radius=0.5, half_track=0.6)
    v = 0.5 * 0.5 * (w[:, 0] + w[:, 2])  # r·(left + right)/2
    np.testing.assert_allclose(v[t > 0.01], seq.path.speed, rtol=1e-4)
