"""vslam.slam.run_map: where a run's maps lie in the truth's world, without running SLAM.

A stand-in system (the few attributes run_map reads) holds real :class:`Map` objects whose
keyframe poses are set by hand: the map's frame sits at a known transform M in the truth's
world (T_ref_map = M), so the truth re-expressed in the map's frame must be M⁻¹·T_ref,i,
computed here with numpy's general inverse; after the whole map is re-anchored by W (what an
optimisation of the root does), it must be W·M⁻¹·T_ref,i. Unaligned APE in the summary is
checked on an estimate offset by a known 0.1 m. The full runs that save, load and localise in
a map are in tests/slam/test_map_save_load.py.
"""

from __future__ import annotations

import logging
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.errors import SettingsError, VslamError
from vslam.fileio import OutputPathError
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.run_map import ORIGIN_MAX_DT, MapPlacement, MapRunOptions, pose_at, start_from_map
from vslam.slam.settings import Settings
from vslam.trajectory import Trajectory

N = 20


def _rigid(rotvec: list[float], t: list[float]) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    m[:3, 3] = t
    return m


def _truth(name: str = "ground_truth") -> Trajectory:
    """A curved path, stamps 0.1 s apart from 10 s."""
    s = np.arange(N) * 0.1
    p = np.column_stack([np.cos(s), np.sin(s), 0.1 * s])
    q = Rotation.from_euler("zyx", np.column_stack([s, 0.1 * s, 0.05 * s])).as_quat()
    return Trajectory(10.0 + s, p, q, name=name)


#: The map's frame in the truth's world.
M = _rigid([0.1, -0.3, 0.6], [2.0, -1.0, 0.5])


def _keyframe(kf_id: int, stamp: float, T_cw: np.ndarray) -> KeyFrame:
    z = np.zeros(0)
    return KeyFrame(id=kf_id, frame_index=kf_id, timestamp=stamp, T_cw=T_cw, xy=z.reshape(0, 2),
                    octave=np.zeros(0, np.int32), angle=np.zeros(0, np.float32),
                    descriptors=np.zeros((0, 32), np.uint8), u_right=z, depth=z,
                    point_ids=np.zeros(0, np.int64))


def _map(map_id: int, gt: Trajectory, frames: list[int], frame: np.ndarray = M) -> Map:
    """A map whose keyframes sit at the truth's poses of ``frames``, expressed in a map frame
    placed at ``frame`` in the truth's world: T_map_c = frame⁻¹·T_ref_c, T_cw = its inverse."""
    mp = Map(Pyramid.from_settings(Settings()), map_id=map_id, capacity=4)
    mats = gt.matrices()
    for k, i in enumerate(frames):
        T_map_c = np.linalg.inv(frame) @ mats[i]
        mp.add_keyframe(_keyframe(100 * map_id + k, float(gt.timestamps[i]),
                                  np.linalg.inv(T_map_c)))
    return mp


def _slam(maps: list[Map], loaded: tuple[int, ...] = (), save: object = None) -> SimpleNamespace:
    """The attributes of ``Slam`` that run_map reads; the last map is the active one."""
    return SimpleNamespace(
        tracker=SimpleNamespace(maps=maps), map=maps[-1], loaded_map_ids=loaded,
        save_map=save or (lambda path, extra: 1234), keyframes_loaded=0, first_pose_index=0,
        localization_only=False,
    )


def _in_frame(traj: Trajectory, T: np.ndarray) -> np.ndarray:
    """(N,4,4) poses of ``traj`` left-multiplied by T (numpy products)."""
    return T @ traj.matrices()


def test_options_are_checked_when_built(tmp_path: Path) -> None:
    """Localisation needs a map to load; the save path may not be a folder; ``used`` says
    whether a map file is involved at all."""
    with pytest.raises(SettingsError, match="--localization-only: needs --load-map"):
        MapRunOptions(localization_only=True)
    with pytest.raises(OutputPathError, match="is a folder"):
        MapRunOptions(save=tmp_path)
    assert not MapRunOptions().used
    assert MapRunOptions(load=tmp_path / "a.vmap").used
    assert MapRunOptions(save=tmp_path / "b.vmap").used
    assert MapRunOptions(load=tmp_path / "a.vmap", localization_only=True).localization_only


def test_pose_at_takes_the_nearest_sample_within_ten_milliseconds() -> None:
    """The sample nearest the stamp, as a 4×4 matrix built here from its quaternion; None
    when the nearest is more than 0.01 s away, or without a reference."""
    gt = _truth()
    T = pose_at(gt, 10.305)  # nearest 10.3 (pose 3), 5 ms away
    assert T is not None
    want = np.eye(4)
    want[:3, :3] = Rotation.from_quat(gt.quaternions[3]).as_matrix()
    want[:3, 3] = gt.positions[3]
    np.testing.assert_allclose(T, want, atol=1e-12)
    assert ORIGIN_MAX_DT == 0.01
    assert pose_at(gt, 10.315) is None  # 15 ms from 10.3, 85 ms from 10.4
    assert pose_at(gt, 9.0) is None
    assert pose_at(None, 10.0) is None and pose_at(gt[0:0], 10.0) is None


def test_truth_is_written_in_the_active_maps_frame() -> None:
    """With the map's frame at M, the truth and the INS come out as M⁻¹·T_ref,i."""
    gt, ins = _truth(), _truth("ins")
    mp = _map(0, gt, [4, 8, 12])
    slam = _slam([mp])
    place = MapPlacement.of(slam, MapRunOptions(save=Path("x.vmap")), None, gt, ins)
    assert place is not None
    assert place.roots["truth"]["0"]["root"] == 0 == place.roots["ins"]["0"]["root"]
    for traj, name in ((gt, "truth"), (ins, "ins")):
        out = place.in_map(traj, name)
        assert out is not None and out.name == traj.name
        np.testing.assert_allclose(out.matrices(), _in_frame(traj, np.linalg.inv(M)), atol=1e-9)
        assert place.frame_name(name) == "map 0"
    assert place.in_map(None, "truth") is None


def test_the_origin_follows_the_root_when_the_map_moves() -> None:
    """Roots recorded, then the whole map re-anchored by W (every T_cw ← T_cw·W⁻¹, as a
    global optimisation may do): the truth comes out as W·M⁻¹·T_ref,i."""
    gt = _truth()
    mp = _map(0, gt, [2, 6])
    place = MapPlacement.of(_slam([mp]), MapRunOptions(save=Path("x.vmap")), None, gt, None)
    assert place is not None
    W = _rigid([0.0, 0.2, -0.1], [0.3, 0.0, -0.4])
    for kf in mp.keyframes.values():
        kf.T_cw = kf.T_cw @ np.linalg.inv(W)
    out = place.in_map(gt, "truth")
    np.testing.assert_allclose(out.matrices(), _in_frame(gt, W @ np.linalg.inv(M)), atol=1e-9)


def test_the_first_keyframe_stands_in_for_a_culled_root() -> None:
    """Root 0 gone from the map: the lowest remaining keyframe id is the root recorded, and
    the frame is still found exactly."""
    gt = _truth()
    mp = _map(0, gt, [3, 5, 9])
    del mp.keyframes[0]
    place = MapPlacement.of(_slam([mp]), MapRunOptions(save=Path("x.vmap")), None, gt, None)
    assert place is not None and place.roots["truth"]["0"]["root"] == 1
    np.testing.assert_allclose(place.in_map(gt, "truth").matrices(),
                               _in_frame(gt, np.linalg.inv(M)), atol=1e-9)


def test_without_a_reference_sample_the_sequence_frame_is_kept(
        caplog: pytest.LogCaptureFixture) -> None:
    """A root keyframe 0.05 s away from every truth sample: no origin, the truth is returned
    unchanged with a warning that unaligned APE means nothing; the frame is 'sequence'."""
    gt = _truth()
    mp = _map(0, gt, [4])
    mp.keyframes[0].timestamp += 0.05
    place = MapPlacement.of(_slam([mp]), MapRunOptions(save=Path("x.vmap")), None, gt, None)
    assert place is not None and place.roots["truth"] == {}
    with caplog.at_level(logging.WARNING, logger="vslam.slam.run_map"):
        assert place.in_map(gt, "truth") is gt
    assert "map 0 has no truth origin" in caplog.text
    assert place.frame_name("truth") == "sequence" and place.frame_name("ins") == "sequence"


def test_loaded_maps_keep_the_files_origins() -> None:
    """A loaded map's keyframe stamps belong to another run: its origin comes from the file's
    ``roots`` (here M2), never from this run's truth; this run's new map gets its own."""
    gt = _truth()
    M2 = _rigid([0.0, 0.0, 1.0], [5.0, 5.0, 0.0])
    loaded_map = _map(0, gt, [1, 3], frame=M2)
    new_map = _map(1, gt, [10, 15])
    root_pose = gt.matrices()[1]  # the loaded root's truth pose, as the mapping run saw it
    meta = SimpleNamespace(extra={"roots": {"truth": {"0": {"root": 0,
                                                             "T_ref_root": root_pose.tolist()}}}})
    slam = _slam([loaded_map, new_map], loaded=(0,))
    place = MapPlacement.of(slam, MapRunOptions(load=Path("in.vmap")), meta, gt, gt)
    assert place is not None
    assert place.roots["truth"]["0"]["T_ref_root"] == root_pose.tolist()
    assert "0" not in place.roots["ins"]  # not in the file, and not taken from this run
    assert place.roots["ins"]["1"]["root"] == 100
    np.testing.assert_allclose(place.in_map(gt, "truth").matrices(),
                               _in_frame(gt, np.linalg.inv(M)), atol=1e-9)  # active: map 1
    place.active = loaded_map
    np.testing.assert_allclose(place.in_map(gt, "truth").matrices(),
                               _in_frame(gt, np.linalg.inv(M2)), atol=1e-9)
    assert place.frame_name("ins") == "sequence"


def test_no_map_file_means_no_placement() -> None:
    """Neither --load-map nor --save-map: no placement, truth and INS passed through as is."""
    gt = _truth()
    slam = _slam([_map(0, gt, [0])])
    assert MapPlacement.of(slam, MapRunOptions(), None, gt, None) is None
    assert MapPlacement.place(slam, None, None, gt, gt, "u") == (None, gt, gt)
    assert MapPlacement.place(slam, MapRunOptions(), None, gt, None, "u") == (None, gt, None)


def test_place_saves_with_the_roots_and_keeps_errors_for_later(tmp_path: Path) -> None:
    """The map is saved with ``roots`` and the sequence; a VslamError or an OSError while
    saving is kept (as an OutputPathError for the OSError), not raised."""
    gt = _truth()
    calls: list[tuple[Path, dict]] = []

    def save(path: Path, extra: dict) -> int:
        calls.append((path, extra))
        return 4321

    slam = _slam([_map(0, gt, [5])], save=save)
    opts = MapRunOptions(save=tmp_path / "out.vmap")
    place, gt_map, ins_map = MapPlacement.place(slam, opts, None, gt, None, "synthetic:x")
    assert place is not None and ins_map is None
    np.testing.assert_allclose(gt_map.matrices(), _in_frame(gt, np.linalg.inv(M)), atol=1e-9)
    assert calls == [(opts.save, {"roots": place.roots, "sequence": "synthetic:x"})]
    assert place.record["saved_map_bytes"] == 4321 and place.save_error is None

    def refuse(path: Path, extra: dict) -> int:
        raise VslamError("map too large")

    def disk_full(path: Path, extra: dict) -> int:
        raise OSError(28, "No space left on device")

    for bad, kind, text in ((refuse, VslamError, "map too large"),
                            (disk_full, OutputPathError, "cannot write the map file (No space")):
        place, _, _ = MapPlacement.place(_slam([_map(0, gt, [5])], save=bad), opts, None, gt,
                                         None, "u")
        assert isinstance(place.save_error, kind) and text in str(place.save_error)
        assert "saved_map_bytes" not in place.record


def test_start_from_map_loads_sets_the_mode_and_cleans_up_on_failure(tmp_path: Path) -> None:
    """Nothing to load: None. A load: the map's meta, the localisation mode set. A failing
    load closes the system before the error goes on."""
    closed: list[bool] = []
    slam = SimpleNamespace(load_map=lambda p: ("meta", p), close=lambda: closed.append(True),
                           localization_only=False)
    assert start_from_map(slam, None) is None and start_from_map(slam, MapRunOptions()) is None
    path = tmp_path / "in.vmap"
    assert start_from_map(slam, MapRunOptions(load=path, localization_only=True)) == (
        "meta", path)
    assert slam.localization_only is True and not closed

    def broken(p: Path) -> None:
        raise VslamError("not a map")

    slam.load_map = broken
    with pytest.raises(VslamError, match="not a map"):
        start_from_map(slam, MapRunOptions(load=path))
    assert closed == [True]


def test_summary_reports_unaligned_ape_in_the_maps_frame() -> None:
    """Online poses 0.1 m off the truth in the map's frame (keyframes exact): unaligned APE
    RMSE 0.1 and 0 (an empty keyframe trajectory gives None); with the INS scored, the truth's
    figures come with a ``_truth`` suffix."""
    gt, ins = _truth(), _truth("ins")
    slam = _slam([_map(0, gt, [0, 7])])
    slam.keyframes_loaded, slam.first_pose_index = 5, 3
    opts = MapRunOptions(save=Path("m.vmap"))
    place, gt_map, ins_map = MapPlacement.place(slam, opts, None, gt, ins, "u")
    assert place is not None
    online = Trajectory(gt_map.timestamps, gt_map.positions + np.array([0.0, 0.06, 0.08]),
                        gt_map.quaternions)
    s = place.summary(slam, gt_map, gt_map, online, gt_map, use_ins=False)
    assert s["ape_odom_rmse_noalign"] == pytest.approx(0.1, abs=1e-6)
    assert s["ape_kf_rmse_noalign"] == pytest.approx(0.0, abs=1e-6)
    assert (s["loaded_map"], s["saved_map"], s["saved_map_bytes"], s["map_save_error"]) == (
        None, "m.vmap", 1234, None)
    assert (s["keyframes_loaded"], s["first_pose_frame"], s["localization_only"]) == (5, 3, False)
    assert s["ground_truth_frame"] == "map 0" == s["ins_frame"]
    s = place.summary(slam, ins_map, gt_map, online, Trajectory.empty(), use_ins=True)
    assert s["ape_odom_rmse_noalign"] == pytest.approx(0.1, abs=1e-6)
    assert s["ape_odom_rmse_noalign_truth"] == pytest.approx(0.1, abs=1e-6)
    assert s["ape_kf_rmse_noalign"] is None and s["ape_kf_rmse_noalign_truth"] is None


def test_summary_leaves_out_ape_when_the_truth_is_in_the_sequence_frame() -> None:
    """No origin for the active map: unaligned APE would mean nothing and is not reported."""
    gt = _truth()
    mp = _map(0, gt, [4])
    mp.keyframes[0].timestamp += 0.05  # 50 ms from every truth sample
    slam = _slam([mp])
    place, gt_out, _ = MapPlacement.place(slam, MapRunOptions(save=Path("m.vmap")), None, gt,
                                          None, "u")
    s = place.summary(slam, gt_out, gt_out, gt_out, gt_out, use_ins=False)
    assert s["ground_truth_frame"] == "sequence"
    assert not any(k.startswith("ape_") for k in s)
