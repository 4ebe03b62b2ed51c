"""``reports.rerun_log``: a closed-loop run recorded to an ``.rrd`` file, read back with Rerun's
own reader (``rerun.chunk.RrdReader``): which entities are logged, on which timeline, with which
values (reference and robot paths, decimated robot poses and E(t), SLAM points, camera images)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

from reports.rerun_log import ClosedLoopRecording
from vslam.trajectory import Trajectory

rr = pytest.importorskip("rerun")

BASE = "/runs/asphalt_full"


def _result(n: int = 25) -> SimpleNamespace:
    """A stand-in ``ScenarioResult``: the fields the recorder reads, at 10 Hz."""
    t = np.arange(n) * 0.1
    pose = np.column_stack([t, np.sin(t), 0.1 * t])  # x, y, yaw
    ref = np.column_stack([t, 0.5 * t, np.zeros(n)])
    return SimpleNamespace(terrain="asphalt", config="full", t=t, pose=pose, E=0.01 * t, ref=ref)


class _World:
    """Renders an image whose value encodes the camera's x (dm), so a logged image can be
    traced back to the pose it was rendered from."""

    def __init__(self) -> None:
        self.calls: list[int] = []

    def render(self, T: np.ndarray, index: int = 0) -> tuple[np.ndarray, np.ndarray]:
        self.calls.append(index)
        img = np.full((4, 6), round(float(T[0, 3]) * 10), np.uint8)
        return img, img


class _Source:
    """A stand-in ``SlamPoseSource`` at ``rate_hz`` with 12 true camera poses 0.1 m apart."""

    def __init__(self, rate_hz: float = 10.0) -> None:
        self.rate_hz = rate_hz
        self.world = _World()
        n = 12
        q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        self.cams = Trajectory(np.arange(n) / rate_hz, np.column_stack(
            [0.1 * np.arange(n), np.zeros(n), np.full(n, 2.0)]), q)
        self.received = Trajectory(np.arange(3) * 0.5, np.arange(9.0).reshape(3, 3), q[:3])
        self.points = np.array([[1.0, 2.0, 3.0], [-1.0, 0.5, 0.0]])

    def received_trajectory(self) -> Trajectory:
        return self.received

    def world_map_points(self) -> np.ndarray:
        return self.points

    def true_camera_trajectory(self) -> Trajectory:
        return self.cams


def _read(path: Path) -> dict[str, dict[str, Any]]:
    """Entity path -> {"static": bool, column name -> list of values (rows of all chunks)}."""
    out: dict[str, dict[str, Any]] = defaultdict(lambda: defaultdict(list))
    for chunk in rr.chunk.RrdReader(path).stream():
        rb = chunk.to_record_batch()
        ent = out[chunk.entity_path]
        ent["static"] = chunk.is_static
        for name in rb.schema.names:
            col = rb.column(name)
            if name == "sim_time":
                col = col.cast(pa.int64())
            if name in ("log_time", "rerun.controls.RowId"):
                continue
            ent[name].extend(col.to_pylist())
    return out


def _order(ent: dict[str, Any], col: str) -> list[Any]:
    """A temporal column's values sorted by ``sim_time``."""
    return [v for _, v in sorted(zip(ent["sim_time"], ent[col], strict=True))]


def _record(tmp_path: Path, source: Any = None, decimate: int = 10,
            image_period_s: float = 1.0) -> dict[str, dict[str, Any]]:
    path = tmp_path / "run.rrd"
    rec = ClosedLoopRecording(path, image_period_s=image_period_s)
    rec.log_run(_result(), source=source, decimate=decimate)
    rec.close()
    assert path.is_file()
    return _read(path)


def test_run_without_slam_logs_paths_poses_and_error(tmp_path: Path) -> None:
    """25 samples decimated by 10 -> samples 0, 10, 20 at sim_time 0, 1, 2 s; each robot
    transform is (x, y, 0) turned by yaw about +z, E the logged scalar; the reference and robot
    paths are static line strips of the (x, y) columns on z = 0; the world is right-handed z-up."""
    res = _result()
    ents = _record(tmp_path)
    assert set(ents) >= {"/world", f"{BASE}/reference", f"{BASE}/robot_path", f"{BASE}/robot",
                         f"{BASE}/E"}
    assert not any("slam" in e or "camera" in e or "map_points" in e for e in ents)
    # right-handed z-up is RFU; Rerun numbers view directions Up 1, Right 3, Forward 5
    assert ents["/world"]["ViewCoordinates:xyz"] == [[[3, 5, 1]]]
    ref = ents[f"{BASE}/reference"]
    assert ref["static"]
    (strip,) = ref["LineStrips3D:strips"][0]
    np.testing.assert_allclose(strip, np.column_stack([res.ref[:, :2], np.zeros(25)]), atol=1e-6)
    (trail,) = ents[f"{BASE}/robot_path"]["LineStrips3D:strips"][0]
    np.testing.assert_allclose(trail, np.column_stack([res.pose[:, :2], np.zeros(25)]),
                               atol=1e-6)
    robot = ents[f"{BASE}/robot"]
    assert not robot["static"]
    assert sorted(robot["sim_time"]) == [0, 1_000_000_000, 2_000_000_000]
    for k, tr, rot in zip((0, 10, 20), _order(robot, "Transform3D:translation"),
                          _order(robot, "Transform3D:rotation_axis_angle"), strict=True):
        np.testing.assert_allclose(tr[0], [res.pose[k, 0], res.pose[k, 1], 0.0], atol=1e-6)
        np.testing.assert_allclose(rot[0]["axis"], [0, 0, 1])
        assert rot[0]["angle"] == pytest.approx(res.pose[k, 2], abs=1e-6)
    err = ents[f"{BASE}/E"]
    np.testing.assert_allclose([v[0] for v in _order(err, "Scalars:scalars")],
                               res.E[[0, 10, 20]])


def test_decimate_below_one_logs_every_sample(tmp_path: Path) -> None:
    """``decimate=0`` is taken as 1: all 25 samples, 0.1 s apart."""
    ents = _record(tmp_path, decimate=0)
    times = sorted(ents[f"{BASE}/E"]["sim_time"])
    np.testing.assert_allclose(np.array(times) / 1e9, np.arange(25) * 0.1, atol=1e-9)


def test_slam_run_logs_received_poses_map_points_and_images(tmp_path: Path) -> None:
    """Received positions and map points are static point clouds equal to the source's; with
    images every 0.5 s at 10 Hz (step 5), frames 0, 5, 10 of the 12 camera poses are rendered and
    logged at their stamps, each image the one rendered at that frame's pose (x = 0, 0.5, 1 m)."""
    src = _Source(rate_hz=10.0)
    ents = _record(tmp_path, source=src, image_period_s=0.5)
    slam = ents[f"{BASE}/slam_received"]
    assert slam["static"]
    np.testing.assert_allclose(slam["Points3D:positions"], [src.received.positions])  # one row
    pts = ents[f"{BASE}/map_points"]
    np.testing.assert_allclose(pts["Points3D:positions"], [src.points])
    assert src.world.calls == [0, 5, 10]
    cam = ents[f"{BASE}/camera/left"]
    assert sorted(cam["sim_time"]) == [0, 500_000_000, 1_000_000_000]
    buffers = [np.asarray(b[0], np.uint8) for b in _order(cam, "Image:buffer")]
    assert [set(b.tolist()) for b in buffers] == [{0}, {5}, {10}]
    assert all(b.size == 4 * 6 for b in buffers)
    assert all(f[0]["width"] == 6 and f[0]["height"] == 4 for f in cam["Image:format"])


def test_empty_slam_outputs_log_nothing_for_them(tmp_path: Path) -> None:
    """No received poses, no map points, no camera poses: none of those entities exist."""
    src = _Source()
    q = np.zeros((0, 4))
    src.received = Trajectory(np.zeros(0), np.zeros((0, 3)), q)
    src.cams = Trajectory(np.zeros(0), np.zeros((0, 3)), q)
    src.points = np.zeros((0, 3))
    ents = _record(tmp_path, source=src)
    assert not any(e.startswith(f"{BASE}/slam") or e.startswith(f"{BASE}/map")
                   or e.startswith(f"{BASE}/camera") for e in ents)
    assert src.world.calls == []
    assert f"{BASE}/robot" in ents  # the run itself is still there


def test_two_runs_share_one_file_under_their_own_names(tmp_path: Path) -> None:
    """``runs/<terrain>_<config>`` keeps two runs of one recording apart."""
    path = tmp_path / "two.rrd"
    rec = ClosedLoopRecording(path)
    a, b = _result(), _result(11)
    b.terrain, b.config = "soft-soil", "no-nmpc"
    rec.log_run(a)
    rec.log_run(b)
    rec.close()
    ents = _read(path)
    assert len(ents["/runs/soft-soil_no-nmpc/robot_path"]["LineStrips3D:strips"][0][0]) == 11
    assert len(ents[f"{BASE}/robot_path"]["LineStrips3D:strips"][0][0]) == 25
