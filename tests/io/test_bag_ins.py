"""The robot bag of a synthetic sequence and its INS read back (issue 14 item 5).

Truth is the synthetic sequence itself: its INS (left camera, world frame), exact ground
truth, the given calibration, its frames and its path's motion. The local ENU frame of a
decoded INS starts at the first fix, i.e. at the first INS base position (documented).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.support.bag_ins import write_ins_bag
from vslam.errors import FormatError, SequenceError
from vslam.io import open_sequence
from vslam.io.bag_poses import read_bag_trajectory
from vslam.io.synthetic import SyntheticSequence, open_synthetic
from vslam.io.synthetic.bagwriter import (
    ROBOT_TOPICS,
    SYNTH_ORIGIN,
    WHEEL_JOINTS,
    RobotBagOptions,
    wheel_speeds,
    write_robot_bag,
)
from vslam.trajectory import Trajectory

#: 0.5 s on a lemniscate (11 frames, 11 INS fixes), tiny images, a wrong given baseline and cx,
#: no objects (the world builds in a third of the time).
PARAMS = {"duration": "0.5", "width": "96", "height": "64", "calib_baseline_scale": "1.003",
          "calib_cx_px": "0.5", "density": "0"}


@pytest.fixture(scope="module")
def seq() -> Iterator[SyntheticSequence]:
    """The synthetic sequence every bag of this module is written from (world built once)."""
    s = open_synthetic("lemniscate", PARAMS)
    yield s
    s.close()


@pytest.fixture(scope="module")
def bag(seq: SyntheticSequence, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ROS 1 robot bag with raw images."""
    return write_robot_bag(seq, tmp_path_factory.mktemp("bag") / "r.bag", RobotBagOptions())


def _expected_local_ins(seq: SyntheticSequence) -> Trajectory:
    """The synthetic INS in the reader's local frame: shifted by the first INS base position."""
    base0 = seq.ins.matrices()[0] @ np.linalg.inv(seq.mount.T_base_cleft())
    return Trajectory(seq.ins.timestamps, seq.ins.positions - base0[:3, 3], seq.ins.quaternions)


def _assert_ins_equal(got: Trajectory | None, want: Trajectory, tol_m: float = 1e-3) -> None:
    assert got is not None and len(got) == len(want)
    assert np.abs(got.timestamps - want.timestamps).max() < 1e-6
    assert np.abs(got.positions - want.positions).max() < tol_m
    assert (got.rotations.inv() * want.rotations).magnitude().max() < 1e-6


def test_decoded_ins_equals_synthetic_ins_to_1mm(seq: SyntheticSequence, bag: Path) -> None:
    """NavSatFix (lat/lon round trip) + Imu + the /tf_static lever arm give back the INS."""
    with open_sequence(f"bag:{bag}") as b:
        assert b.ins_topic == ROBOT_TOPICS["fix"]
        _assert_ins_equal(b.ins, _expected_local_ins(seq))
        gt = b.ground_truth
    assert gt is not None
    assert np.abs(gt.positions - seq.ground_truth.positions).max() < 1e-9  # type: ignore


def test_tf_chain_is_the_ins_in_the_world_frame(seq: SyntheticSequence, bag: Path) -> None:
    """/tf map → base_link (the INS) composed with /tf_static base_link → cam0 is the
    synthetic INS in the world frame (map = ENU at SYNTH_ORIGIN = the world)."""
    tf = read_bag_trajectory(bag, "/tf:map.cam0")
    _assert_ins_equal(tf, seq.ins, tol_m=1e-9)


def test_camera_info_is_the_given_calibration_and_frames_equal(seq: SyntheticSequence,
                                                                bag: Path) -> None:
    """CameraInfo holds what SLAM is told (0.3 % long baseline), not the true rig."""
    with open_sequence(f"bag:{bag}") as b:
        assert b.camera == seq.camera
        assert b.camera.baseline == pytest.approx(seq.true_camera.baseline * 1.003, rel=1e-12)
        frames = list(b)
    assert len(frames) == len(seq)
    for i in (0, len(seq) - 1):
        want = seq.frame(i)
        assert np.array_equal(frames[i].left, want.left)
        assert np.array_equal(frames[i].right, want.right)
        assert frames[i].timestamp == pytest.approx(want.timestamp, abs=1e-9)


def _messages(path: Path, topic: str) -> list[Any]:
    from vslam.io.bag_poses import open_reader

    reader = open_reader(path)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        return [reader.deserialize(raw, c.msgtype)
                for c, _, raw in reader.messages(connections=conns)]
    finally:
        reader.close()


def test_navsatfix_fields_and_origin(seq: SyntheticSequence, bag: Path) -> None:
    """An RTK fix with the INS's quoted accuracy as covariance; 1e-5° of latitude ≈ 1.11 m."""
    fixes = _messages(bag, ROBOT_TOPICS["fix"])
    assert len(fixes) == len(seq.ins)
    f = fixes[0]
    assert f.status.status == 2 and f.header.frame_id == "base_link"
    cov = np.asarray(f.position_covariance).reshape(3, 3)
    np.testing.assert_allclose(np.diag(cov), [0.05**2 / 2, 0.05**2 / 2, 0.03**2], rtol=1e-12)
    base = seq.ins.matrices() @ np.linalg.inv(seq.mount.T_base_cleft())
    north_m_per_deg = 111_412.0  # WGS-84 meridian arc per degree at 60° N
    lat = np.array([m.latitude for m in fixes])
    np.testing.assert_allclose((lat - SYNTH_ORIGIN.latitude) * north_m_per_deg,
                               base[:, 1, 3], atol=2e-3)


def test_wheel_joint_states_in_the_bag(seq: SyntheticSequence, bag: Path) -> None:
    """JointState at the wheel rate over the sequence; mean wheel speed · r = path speed."""
    msgs = _messages(bag, ROBOT_TOPICS["wheels"])
    assert list(msgs[0].name) == list(WHEEL_JOINTS)
    opts = RobotBagOptions()
    t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs])
    assert len(t) == int(seq.path.timestamps[-1] * opts.wheel_rate) + 1
    assert np.abs(np.diff(t) - 1 / opts.wheel_rate).max() < 1e-6
    vel = np.array([m.velocity for m in msgs])
    np.testing.assert_allclose(vel.mean(axis=1) * opts.wheel_radius, seq.config.speed,
                               rtol=1e-4)


def test_wheel_speeds_follow_the_turns() -> None:
    """Skid steer on a square loop (no rendering): (right − left)·r / (2c) = the path's yaw
    rate, ±90° per corner; left = left, right = right wheels."""
    sq = open_synthetic("square-loop", {"side": "4", "duration": "30"})
    t = np.arange(0.0, 30.0, 0.02)
    vel = wheel_speeds(sq, t, radius=0.5, half_track=0.9)
    assert np.array_equal(vel[:, 0], vel[:, 1]) and np.array_equal(vel[:, 2], vel[:, 3])
    yaw_rate = np.gradient(sq.path.yaw, sq.path.timestamps)
    inner = (t > 0.1) & (t < 29.9)
    want = np.interp(t[inner], sq.path.timestamps, yaw_rate)
    got = (vel[inner, 2] - vel[inner, 0]) * 0.5 / (2 * 0.9)
    assert np.abs(want).max() > 0.1  # the corners turn: the test can tell left from right
    np.testing.assert_allclose(got, want, atol=0.02 * np.abs(want).max())
    np.testing.assert_allclose((vel[:, 0] + vel[:, 2]) * 0.5 / 2, 0.3, rtol=1e-3)


def _compression_of(path: Path) -> tuple[str, str]:
    """(format, mode) the written bag says it is compressed with (as its readers see it)."""
    if path.is_file():  # ROS 1: each chunk header names its compression
        raw = path.read_bytes()
        return next(((c, "") for c in ("bz2", "lz4") if b"compression=" + c.encode() in raw),
                    ("none", ""))
    meta = (path / "metadata.yaml").read_text()
    mcap = next(path.glob("*.mcap"), None)
    if mcap is not None and b"zstd" in mcap.read_bytes():  # MCAP's own chunk compression
        return "zstd", "storage"
    for mode in ("file", "message"):
        if f"compression_mode: {mode}" in meta:
            return "zstd", mode
    return "none", "message"


@pytest.mark.parametrize(
    ("version", "storage", "compression", "mode", "image_format"),
    [("rosbag1", "sqlite3", "bz2", "message", None),
     ("rosbag1", "sqlite3", "lz4", "message", "png"),
     ("rosbag2", "sqlite3", "zstd", "file", None),
     ("rosbag2", "mcap", "zstd", "storage", "png"),
     ("rosbag2", "sqlite3", "none", "message", "jpeg")],
)
def test_compressed_bags_read_back(seq: SyntheticSequence, tmp_path: Path, version: str,
                                   storage: str, compression: str, mode: str,
                                   image_format: str | None) -> None:
    """Every bag kind, storage and compression reads back: same frames (PNG exact, JPEG
    close), same INS."""
    opts = RobotBagOptions(version=version, storage=storage, compression=compression,  # type: ignore[arg-type]
                           compression_mode=mode, image_format=image_format)  # type: ignore[arg-type]
    path = write_robot_bag(seq, tmp_path / ("b.bag" if version == "rosbag1" else "b"), opts)
    assert _compression_of(path) == (compression, mode if version == "rosbag2" else "")
    with open_sequence(f"bag:{path}") as b:
        assert b.left_topic.endswith("/compressed") == (image_format is not None)
        frame = next(iter(b))
        _assert_ins_equal(b.ins, _expected_local_ins(seq))
        n = len(b)
    want = seq.frame(0).left
    assert n == len(seq)
    if image_format == "jpeg":
        diff = np.abs(frame.left.astype(int) - want.astype(int))
        assert 0 < diff.mean() < 3.0
    else:
        assert np.array_equal(frame.left, want)


# ---------------------------------------------------------------- choosing the INS topic
def test_two_navsatfix_topics_ask_for_ins(tmp_path: Path) -> None:
    """Two NavSatFix topics: refused naming both; ins=TOPIC picks one, ins=none disables."""
    path = write_ins_bag(tmp_path / "two", fixes=("/gps_a/fix", "/gps_b/fix"))
    with pytest.raises(SequenceError, match=r"2 NavSatFix topics.*give ins=TOPIC"):
        open_sequence(f"bag:{path}")
    with open_sequence(f"bag:{path}?ins=/gps_b/fix") as b:
        assert b.ins_topic == "/gps_b/fix" and b.ins is not None and len(b.ins) == 4
        east = 6378137.0 * np.cos(np.radians(60.0)) * np.radians(1e-5)  # spherical approx.
        np.testing.assert_allclose(np.diff(b.ins.positions[:, 0]), east, rtol=5e-3)
    with open_sequence(f"bag:{path}?ins=none") as b:
        assert b.ins is None


def test_navsatfix_without_fix_is_an_error(tmp_path: Path) -> None:
    """All fixes STATUS_NO_FIX: one FormatError, not an empty or made-up INS."""
    path = write_ins_bag(tmp_path / "nofix", status=-1)
    with pytest.raises(FormatError, match="no NavSatFix message has a fix"):
        open_sequence(f"bag:{path}")


def test_navsatfix_without_orientation_is_not_an_ins(tmp_path: Path,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    """No Imu: the fix is not used as INS (warned); naming it without orientation is refused."""
    path = write_ins_bag(tmp_path / "noimu", imus=())
    with caplog.at_level(logging.WARNING), open_sequence(f"bag:{path}") as b:
        assert b.ins is None
    assert "not used as INS" in caplog.text
    with pytest.raises(SequenceError, match="needs an orientation"):
        open_sequence(f"bag:{path}?ins=/ins/fix")
    with pytest.raises(SequenceError, match="expected a NavSatFix topic"):
        open_sequence(f"bag:{path}?ins=/cam0/image_raw")


def test_missing_lever_arm_is_warned(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """No /tf_static from the INS frame to the camera: the INS is used as is, with a warning."""
    path = write_ins_bag(tmp_path / "nolever")
    with caplog.at_level(logging.WARNING), open_sequence(f"bag:{path}") as b:
        assert b.ins is not None
    assert "lever arm ignored" in caplog.text
