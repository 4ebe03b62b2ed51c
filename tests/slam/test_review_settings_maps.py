"""Adversarial review (session 9) of what configures and persists the SLAM: settings files,
``--set`` overrides, the settings hash, map files and runs that load a map.

Truth is independent of the code under test: ORB-SLAM3's own reading rules (which key a v1 file's
stereo depth threshold comes from, ``mThDepth = bf·ThDepth/fx``), hand-computed hashes of
equal values, a scaled rotation that is not a rigid transform, and the exact truth of two bags
recorded on the same synthetic site, which places both recordings' camera paths in the
world. Each ``xfail(strict=True)`` test is a bug today; the others confirm untested
behaviour. Small: two 8-frame bags of a texture-poor world (about 2 s), hand-built maps, one
4-frame run.
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from tests.support.slam_keyframes import CAM, hand_map
from vslam.camera import StereoCamera
from vslam.errors import SettingsError
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.backend.map_io import MapFileError, MapMeta, load_map, save_map
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.run_map import MapPlacement, MapRunOptions
from vslam.slam.settings import KEYS, Settings, apply_overrides, load_settings, settings_hash
from vslam.trajectory import Trajectory

#: A world that builds in a fraction of a second: no objects, coarse single-material ground.
CHEAP_WORLD = "density: 0\nfar_structures: 0\nground_texel: 0.1\nsoil: 1.0\ngravel: 0\nasphalt: 0\n"


def _write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text("%YAML:1.0\n" + text)
    return p


def _hand_map(map_id: int = 0, first_id: int = 0, settings: Settings | None = None) -> Map:
    """Three keyframes along x over random points, connected (no SLAM run)."""
    return hand_map(map_id, first_id, seed=5, settings=settings)


# ----------------------------------------------------------------------------- settings files
def test_a_key_given_twice_is_refused_or_named(tmp_path: Path,
                                               caplog: pytest.LogCaptureFixture) -> None:
    """ORB-SLAM3's EuRoC.yaml with ``ORBextractor.nFeatures: 2000`` appended as an override:
    the file now says two things; the loader must refuse or name the key, not keep one."""
    path = _write(tmp_path, "ORBextractor.nFeatures: 1200\nStereo.ThDepth: 35.0\n"
                            "ORBextractor.nFeatures: 2000\n")
    with caplog.at_level(logging.WARNING, logger="vslam.slam.settings"):
        try:
            s = load_settings(path)
        except SettingsError as err:
            assert "ORBextractor.nFeatures" in str(err)
            return
    warned = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert any("ORBextractor.nFeatures" in m for m in warned), (
        f"silently used nFeatures={s.n_features} of the two values 1200 and 2000")


def test_both_depth_threshold_spellings_are_refused_or_read_as_orbslam3_does(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A v1 file (``File.version: "1.0"``) with ``Stereo.ThDepth: 50`` and a left-over legacy
    ``ThDepth: 35``: ORB-SLAM3's v1 parser reads Stereo.ThDepth (50) whatever the key order;
    the loader must give 50, or refuse, or warn about the conflict."""
    path = _write(tmp_path, 'File.version: "1.0"\nStereo.ThDepth: 50.0\nThDepth: 35.0\n'
                            "ORBextractor.nFeatures: 1200\n")
    with caplog.at_level(logging.WARNING, logger="vslam.slam.settings"):
        try:
            s = load_settings(path)
        except SettingsError as err:
            assert "ThDepth" in str(err)
            return
    warned = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert s.th_depth == 50.0 or any("ThDepth" in m for m in warned), (
        f"th_depth {s.th_depth} taken from whichever spelling came last, without a word")


def test_equal_values_under_both_depth_spellings_load_and_a_repeated_camera_key_is_refused(
        tmp_path: Path) -> None:
    """``ThDepth: 35`` and ``Stereo.ThDepth: 35.0`` agree: read as 35; a camera key given twice
    is refused like any key a run reads."""
    s = load_settings(_write(tmp_path, "ThDepth: 35\nStereo.ThDepth: 35.0\n"))
    assert s.th_depth == 35.0
    with pytest.raises(SettingsError, match=r"Camera\.fx given more than once"):
        load_settings(_write(tmp_path, "Camera.fx: 400\nCamera.fy: 400\nCamera.cx: 300\n"
                                       "Camera.cy: 200\nCamera.bf: 40\nCamera.fx: 410\n",
                             "c.yaml"))


def test_the_depth_threshold_is_thdepth_baselines_of_the_sequences_camera(
        tmp_path: Path) -> None:
    """Legacy ``Camera.bf``/``ThDepth``: ORB-SLAM3's ``mThDepth = bf·ThDepth/fx`` (m), and the
    tracker and mapper use it with the camera the run uses (the sequence's), not the file's."""
    from vslam.slam.system import Slam

    fx, bf, th = 435.2046959714599, 47.90639384423901, 35.0
    s = load_settings(_write(tmp_path, f"Camera.fx: {fx}\nCamera.fy: {fx}\nCamera.cx: 367.45\n"
                                       f"Camera.cy: 252.2\nCamera.bf: {bf}\nCamera.width: 752\n"
                                       f"Camera.height: 480\nThDepth: {th}\n"))
    assert s.camera is not None
    assert s.depth_threshold(s.camera) == pytest.approx(bf * th / fx, rel=1e-12)
    seq_cam = StereoCamera(450.0, 450.0, 376.0, 240.0, 0.5, 752, 480)
    slam = Slam(dataclasses.replace(s, deterministic=True), seq_cam)
    try:
        assert slam.tracker.th_depth == pytest.approx(th * 0.5)
        assert slam.mapper.th_depth == pytest.approx(th * 0.5)
    finally:
        slam.close()


def test_overrides_reach_the_system() -> None:
    """``--set`` values by ORB-SLAM3 name end up in the parts that use them; the last
    ``System.LoopClosing`` wins (``--no-loop-closure`` is appended after the user's)."""
    from vslam.slam.system import Slam

    s = apply_overrides(Settings(deterministic=True), [
        "ORBextractor.nLevels=4", "ORBextractor.scaleFactor=1.5", "Tracking.maxLostFrames=5",
        "Camera.fps=15", "System.LoopClosing=1", "System.LoopClosing=0"])
    slam = Slam(s, CAM)
    try:
        assert slam.loop_closer is None
        assert (slam.pyramid.n_levels, slam.pyramid.scale_factor) == (4, 1.5)
        assert slam.tracker.settings.max_lost_frames == 5 and slam.tracker.max_frames == 15
    finally:
        slam.close()


# ----------------------------------------------------------------------------- settings hash
def test_every_setting_changes_the_hash_and_the_file_path_does_not(tmp_path: Path) -> None:
    """Each key moved to another valid value changes the hash (resume would otherwise reuse a
    result of other settings); the same values read from two paths hash alike."""
    base = Settings()
    seen = {settings_hash(base)}
    for key in KEYS.values():
        cur = getattr(base, key.field)
        other = key.lo if cur != key.lo else key.hi
        if key.name == "ORBextractor.iniThFAST":
            other = 30  # the low end would fall below minThFAST
        h = settings_hash(apply_overrides(base, [f"{key.name}={other}"]))
        assert h not in seen, key.name
        seen.add(h)
    a = load_settings(_write(tmp_path, "ORBextractor.nFeatures: 1500\n", "a.yaml"))
    b = load_settings(_write(tmp_path, "ORBextractor.nFeatures: 1500.0\n", "b.yaml"))
    assert a.source != b.source and settings_hash(a) == settings_hash(b)


def test_equal_values_hash_alike_and_their_maps_load(tmp_path: Path) -> None:
    """``Settings(th_depth=35)`` (Python) and ``--set Stereo.ThDepth=35`` (CLI, float) are the
    same settings: same hash, and a map saved by one loads in a run of the other."""
    from vslam.slam.system import Slam

    py = Settings(th_depth=35, fps=20, deterministic=True)
    cli = apply_overrides(Settings(deterministic=True), ["Stereo.ThDepth=35", "Camera.fps=20"])
    assert py.to_dict() == cli.to_dict()  # equal values by Python's ==
    path = tmp_path / "m.vmap"
    save_map(path, [_hand_map()], MapMeta(CAM, settings_hash(py), extra={
        "settings": py.to_dict()}))
    slam = Slam(cli, CAM)
    try:
        slam.load_map(path)  # today: "settings_hash: ... they differ in " and nothing else
    finally:
        slam.close()
    assert settings_hash(py) == settings_hash(cli)


def test_a_refused_maps_message_names_the_differing_keys(tmp_path: Path) -> None:
    """A map built with ThDepth 35 loaded by a run with 50: the refusal names the key."""
    from vslam.slam.system import Slam

    built = Settings(th_depth=35, deterministic=True)
    path = tmp_path / "m.vmap"
    save_map(path, [_hand_map()], MapMeta(CAM, settings_hash(built), extra={
        "settings": built.to_dict()}))
    slam = Slam(Settings(th_depth=50.0, deterministic=True), CAM)
    try:
        with pytest.raises(MapFileError, match=r"differ in Stereo\.ThDepth \(map 35"):
            slam.load_map(path)
    finally:
        slam.close()


# ----------------------------------------------------------------------------- map files
def test_a_keyframe_pose_that_is_not_rigid_is_refused(tmp_path: Path) -> None:
    """A file whose first keyframe's rotation is scaled by 1.5 (a similarity, not a pose) is
    refused naming ``kf_T_cw``, as the reader's own message says it expects rigid ones."""
    path = tmp_path / "m.vmap"
    save_map(path, [_hand_map()], MapMeta(CAM, settings_hash(Settings())))
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    T = arrays["kf_T_cw"].copy()
    T[0, :3, :3] *= 1.5
    arrays["kf_T_cw"] = T
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    path.write_bytes(buf.getvalue())
    with pytest.raises(MapFileError, match="kf_T_cw") as err:
        load_map(path)
    assert "keyframe 0" in str(err.value)
    T = arrays["kf_T_cw"].copy()
    T[1, :3, :3] = np.diag([1.0, 1.0, -1.0]) @ T[1, :3, :3]  # a reflection: det -1
    arrays["kf_T_cw"] = T
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    path.write_bytes(buf.getvalue())
    with pytest.raises(MapFileError, match=r"keyframe 0.*2 such keyframes"):
        load_map(path)


# ----------------------------------------------------------------------------- two recordings
@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Two ROS 2 bags of the same synthetic site: A from the start of the lemniscate, B 0.05 of
    a lap further on (8 frames each at 20 Hz, 320×240), with each bag's truth and INS."""
    from vslam.io import open_sequence
    from vslam.io.synthetic.export import SynthOptions, synth

    root = tmp_path_factory.mktemp("bags")
    preset = root / "cheap.yaml"
    preset.write_text(CHEAP_WORLD)
    out: dict[str, Any] = {}
    for name, start in (("A", "0"), ("B", "0.05")):
        data = synth("lemniscate", root / name, {
            "laps": "0.002", "width": "320", "height": "240", "start": start,
            "preset": str(preset)}, SynthOptions(fmt="rosbag2"))
        uri = f"bag:{data}"
        with open_sequence(uri) as seq:
            out[name] = SimpleNamespace(uri=uri, gt=seq.ground_truth, ins=seq.ins)
    return out


def _keyframe(kf_id: int, stamp: float, T_cw: np.ndarray) -> KeyFrame:
    z = np.zeros(0)
    return KeyFrame(id=kf_id, frame_index=kf_id, timestamp=stamp, T_cw=T_cw, xy=z.reshape(0, 2),
                    octave=np.zeros(0, np.int32), angle=np.zeros(0, np.float32),
                    descriptors=np.zeros((0, 32), np.uint8), u_right=z, depth=z,
                    point_ids=np.zeros(0, np.int64))


def _stand_in(mp: Map, loaded: tuple[int, ...]) -> SimpleNamespace:
    """The attributes of ``Slam`` that run_map reads."""
    return SimpleNamespace(tracker=SimpleNamespace(maps=[mp]), map=mp, loaded_map_ids=loaded,
                           save_map=lambda path, extra: 1, keyframes_loaded=0,
                           first_pose_index=0, localization_only=True)


def _gap(a: Trajectory, b: Trajectory) -> float:
    """Largest distance between two trajectories' positions at equal stamps."""
    assert np.array_equal(a.timestamps, b.timestamps)
    return float(np.linalg.norm(a.positions - b.positions, axis=1).max())


def test_the_ins_of_another_recording_is_not_placed_in_the_maps_frame_by_its_own_origin(
        bags: dict[str, Any]) -> None:
    """The map is recording A's (its frame: A's first camera, as a mapping run makes it). A
    localisation run on recording B of the same site writes B's truth and INS in that map's
    frame; both describe B's one camera path, so they must agree as closely as in A's own run
    (INS error, cm) — or the INS must be left in the sequence's frame (``ins_frame`` says so
    and no unaligned INS APE is given)."""
    A, B = bags["A"], bags["B"]
    mp = Map(Pyramid.from_settings(Settings()), map_id=0, capacity=2)
    mp.add_keyframe(_keyframe(0, float(A.gt.timestamps[0]), np.eye(4)))
    mapping = MapPlacement.of(_stand_in(mp, ()), MapRunOptions(save=Path("m.vmap")), None,
                              A.gt, A.ins)
    assert mapping is not None
    own = _gap(mapping.in_map(A.gt, "truth"), mapping.in_map(A.ins, "ins"))
    assert own < 0.2  # in A's own run, truth and INS agree in the map's frame
    meta = SimpleNamespace(extra={"roots": mapping.roots, "sequence": A.uri})
    loc = MapPlacement.of(_stand_in(mp, (0,)), MapRunOptions(load=Path("m.vmap"),
                                                             localization_only=True),
                          meta, B.gt, B.ins)
    assert loc is not None
    if loc.frame_name("ins") == "sequence":
        return  # refusing to claim the map's frame is a correct answer too
    gap = _gap(loc.in_map(B.gt, "truth"), loc.in_map(B.ins, "ins"))
    assert gap < 0.2, f"B's INS in the map's frame is {gap:.2f} m from B's truth there"


@pytest.fixture(scope="module")
def bag_run(bags: dict[str, Any], tmp_path_factory: pytest.TempPathFactory
            ) -> Iterator[tuple[Any, dict[str, Any]]]:
    """(the Slam of a 4-frame default-settings run on bag A, its run.json)."""
    import vslam.slam.run as run_module

    made: list[Any] = []

    class Recording(run_module.Slam):  # type: ignore[misc, name-defined]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            made.append(self)

    out = tmp_path_factory.mktemp("run")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run_module, "Slam", Recording)
        run_module.run_slam(bags["A"].uri, Settings(deterministic=True), out, max_frames=4,
                            progress=False)
    yield made[0], json.loads((out / "run.json").read_text())


@pytest.mark.xfail(strict=True, reason="fidelity: ORB-SLAM3 uses fps frames; changing it "
                   "moves every figure — next session")
def test_fps_zero_takes_the_keyframe_window_from_the_sequence(
        bag_run: tuple[Any, dict[str, Any]], bags: dict[str, Any]) -> None:
    """KEYS['Camera.fps']: '0 = from the sequence's timestamps': a 20 Hz sequence (stamps
    0.05 s apart) with the default fps 0 gets ORB-SLAM3's window of fps frames, 20."""
    slam, _ = bag_run
    rate = 1.0 / float(np.median(np.diff(bags["A"].gt.timestamps)))
    assert rate == pytest.approx(20.0)
    assert "from the sequence's timestamps" in KEYS["Camera.fps"].doc
    assert slam.tracker.max_frames == round(rate)


def test_fps_zero_is_documented_as_the_ten_frame_window_and_a_window_of_zero_is_refused(
        ) -> None:
    """Until the fidelity fix: the doc says what 0 does; a rate rounding to 0 frames is refused
    (Python rounds 0.5 to 0), from a file, ``--set`` or Python alike."""
    from vslam.slam.constants import DEFAULT_MAX_FRAMES

    assert DEFAULT_MAX_FRAMES == 10 and "10-frame window" in KEYS["Camera.fps"].doc
    for fps in ("0.3", "0.5"):
        with pytest.raises(SettingsError, match=r"Camera\.fps"):
            apply_overrides(Settings(), [f"Camera.fps={fps}"])
    assert apply_overrides(Settings(), ["Camera.fps=0.6"]).fps == 0.6


def test_run_json_settings_hash_is_the_sweep_rows(bag_run: tuple[Any, dict[str, Any]]) -> None:
    """tuning.grid.settings_hash: 'a sweep row's hash equals the settings_hash its run writes
    to run.json'; a default-settings run is the sweep's empty cell."""
    from tuning.grid import settings_hash as cell_hash

    slam, rec = bag_run
    assert rec["settings"]["ORBextractor.nFeatures"] == 1000
    assert slam.map_settings_hash() == cell_hash({})  # the map file's agrees with the sweep's
    assert rec["settings_hash"] == cell_hash({})


def test_a_loaded_maps_ins_origin_is_used_only_on_its_own_recording(tmp_path: Path) -> None:
    """The same recording (however its path is spelled) keeps the file's INS origins; another
    recording, an unknown one or a file that records none drops them, saying why."""
    from vslam.slam.run_map import foreign_ins_reason

    site = tmp_path / "site"
    site.mkdir()
    meta = SimpleNamespace(extra={"sequence": f"euroc:{site}"})
    assert foreign_ins_reason(meta, f"euroc:{site}") is None
    assert foreign_ins_reason(meta, f"euroc:{tmp_path}/./site") is None
    assert foreign_ins_reason(None, "euroc:x") is None
    assert "euroc:other" in str(foreign_ins_reason(meta, "euroc:other"))
    assert foreign_ins_reason(meta, None) is not None
    assert foreign_ins_reason(SimpleNamespace(extra={}), f"euroc:{site}") is not None
