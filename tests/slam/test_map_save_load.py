"""Map files wired into the system (issue 16 item 3): ``Slam.save_map``/``Slam.load_map`` and
``run_slam(maps=MapRunOptions(...))`` with ``--localization-only``.

Truth is independent of the code under test: the map saved by one system must come back into
another with every keyframe pose and point position equal to the bit; a localisation run on
another noise draw of the same world, started elsewhere on the path, must relocalise early,
add nothing to the map, and its unaligned poses must match the sequence's exact truth
re-expressed (here, by hand) in the mapping run's first camera frame — which is the map's
frame, as the mapping run's first frame initialises the map at the identity.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from vslam.errors import SettingsError
from vslam.io import open_sequence, read_trajectory
from vslam.metrics import ape
from vslam.slam.backend.map_io import MapFileError
from vslam.slam.frontend.track_types import TrackState
from vslam.slam.run import RunResult, run_slam
from vslam.slam.run_map import MapRunOptions
from vslam.slam.settings import Settings
from vslam.slam.system import Slam

#: The mapping run and the runs after it: 72 and 30 frames of the built-in world, small images.
SMALL = "speed=1&rate=10&width=320&height=240"
MAPPING = f"synthetic:lemniscate?laps=0.12&{SMALL}"
#: Starts 0.04 of a lap along the path (inside the mapped stretch), other sensor noise.
LOCALISE = f"synthetic:lemniscate?laps=0.05&start=0.04&noise_seed=1&{SMALL}"
DET = Settings(deterministic=True)
#: The issue's bound: unaligned APE of the localisation run <= 1.5x the mapping run's.
APE_FACTOR = 1.5


def _truth_in_first_camera(uri: str, mapping_uri: str = MAPPING) -> object:
    """The exact truth of ``uri`` in the frame of ``mapping_uri``'s first camera (by hand)."""
    with open_sequence(mapping_uri) as seq:
        T0 = seq.ground_truth[0:1].matrices()[0]
    with open_sequence(uri) as seq:
        gt = seq.ground_truth
    inv = np.linalg.inv(T0)
    return gt.transform(inv[:3, :3], inv[:3, 3])


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, RunResult | Path]:
    """A deterministic mapping run that saves its map, a localisation run and a mapping run
    from the saved map."""
    root = tmp_path_factory.mktemp("maps")
    path = root / "lemniscate.vmap"
    mapping = run_slam(MAPPING, DET, root / "map", progress=False,
                       maps=MapRunOptions(save=path))
    loc = run_slam(LOCALISE, DET, root / "loc", progress=False,
                   maps=MapRunOptions(load=path, localization_only=True))
    more = run_slam(LOCALISE, DET, root / "more", progress=False, maps=MapRunOptions(load=path))
    return {"path": path, "mapping": mapping, "loc": loc, "more": more}


@pytest.mark.slow
def test_mapping_run_saves_its_map_in_its_own_frame(runs: dict) -> None:
    mapping: RunResult = runs["mapping"]
    s = mapping.summary
    assert s["saved_map"] == str(runs["path"]) and s["saved_map_bytes"] == runs["path"].stat(
    ).st_size
    assert s["map_save_error"] is None and s["ground_truth_frame"] == "map 0"
    # ground_truth.tum is the truth in the first camera's frame, computed here by hand
    written = read_trajectory(mapping.out_dir / "ground_truth.tum")
    by_hand = _truth_in_first_camera(MAPPING)
    np.testing.assert_allclose(written.positions, by_hand.positions, atol=1e-6)
    own = ape(by_hand, mapping.online, align="none").stats.rmse
    assert own == pytest.approx(s["ape_odom_rmse_noalign_truth"], abs=1e-6)
    assert own < 0.05  # a map worth localising in: centimetres without any alignment


@pytest.mark.slow
def test_localisation_run_relocalises_and_adds_nothing(runs: dict) -> None:
    loc: RunResult = runs["loc"]
    mapping: RunResult = runs["mapping"]
    s = loc.summary
    assert s["loaded_map"] == str(runs["path"]) and s["localization_only"] is True
    assert s["keyframes_loaded"] == mapping.summary["keyframes"]
    assert s["first_pose_frame"] is not None and s["first_pose_frame"] < 10
    assert s["keyframes_created"] == 0 and s["maps"] == 1
    assert s["map_points"] == mapping.summary["map_points"]  # no point added
    assert s["tracked_frames"] >= s["frames"] - 10
    # unaligned APE against the exact truth put in the map's frame by hand
    truth = _truth_in_first_camera(LOCALISE)
    err = ape(truth, loc.online, align="none").stats.rmse
    assert err == pytest.approx(s["ape_odom_rmse_noalign_truth"], abs=1e-6)
    own = mapping.summary["ape_odom_rmse_noalign_truth"]
    assert err <= APE_FACTOR * own, (err, own)
    # the poses are the map's, not a new origin: the first one is far from the identity
    assert np.linalg.norm(loc.online.positions[0]) > 1.0


@pytest.mark.slow
def test_mapping_from_a_loaded_map_extends_it(runs: dict) -> None:
    more: RunResult = runs["more"]
    s = more.summary
    assert s["localization_only"] is False and s["first_pose_frame"] < 10
    assert s["maps"] == 1  # relocalised into the loaded map, not a new one
    err = ape(_truth_in_first_camera(LOCALISE), more.online, align="none").stats.rmse
    assert err <= APE_FACTOR * runs["mapping"].summary["ape_odom_rmse_noalign_truth"]


@pytest.fixture(scope="module")
def small_map(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Slam]:
    """A map of 20 frames saved by one (closed) system."""
    path = tmp_path_factory.mktemp("small") / "m.vmap"
    with open_sequence(f"synthetic:lemniscate?laps=0.033&{SMALL}") as seq:
        slam = Slam(DET, seq.camera)
        for frame in seq:
            slam.track(frame)
        slam.close()
    size = slam.save_map(path, {"note": "test"})
    assert size == path.stat().st_size
    return path, slam


def test_round_trip_through_slam(small_map: tuple[Path, Slam]) -> None:
    path, saved = small_map
    slam = Slam(DET, saved.camera)
    meta = slam.load_map(path)
    try:
        assert meta.extra["note"] == "test" and meta.active_map == saved.map.map_id
        a, b = saved.map, slam.map
        assert list(a.keyframes) == list(b.keyframes) and len(a.keyframes) >= 3
        for k in a.keyframes:
            assert np.array_equal(a.keyframes[k].T_cw, b.keyframes[k].T_cw)
        ids = a.point_ids()
        assert np.array_equal(ids, b.point_ids()) and np.array_equal(a.pos[ids], b.pos[ids])
        # tracking relocalises into the map; new keyframes get fresh ids
        assert slam.tracker.state is TrackState.LOST
        assert slam.tracker.next_kf_id == saved.tracker.next_kf_id > max(a.keyframes)
        assert slam.keyframes_loaded == a.n_keyframes and slam.loaded_map_ids == (a.map_id,)
        # indexed for relocalisation and for loop closing, in the saved order
        assert slam.mapper.database is not None and len(slam.mapper.database) == a.n_keyframes
        assert slam.loop_closer is not None and len(slam.loop_closer.index) == a.n_keyframes
        # a new map after failed relocalisation gets the next free id
        slam.tracker._start_new_map()
        assert slam.map.map_id == a.map_id + 1 and len(slam.tracker.maps) == 2
    finally:
        slam.close()


def test_map_for_another_camera_is_refused(small_map: tuple[Path, Slam]) -> None:
    path, saved = small_map
    other = dataclasses.replace(saved.camera, fx=saved.camera.fx * 1.1)
    slam = Slam(DET, other)
    try:
        with pytest.raises(MapFileError, match=r"m\.vmap: camera"):
            slam.load_map(path)
    finally:
        slam.close()


def test_map_for_other_settings_names_the_setting(small_map: tuple[Path, Slam]) -> None:
    path, saved = small_map
    slam = Slam(dataclasses.replace(DET, n_features=1500), saved.camera)
    try:
        with pytest.raises(MapFileError, match=r"settings_hash.*ORBextractor\.nFeatures "
                                               r"\(map 1000, this run 1500\)"):
            slam.load_map(path)
    finally:
        slam.close()


def test_localisation_needs_a_map(small_map: tuple[Path, Slam]) -> None:
    with pytest.raises(SettingsError, match="--localization-only: needs --load-map"):
        MapRunOptions(localization_only=True)
    with open_sequence(f"synthetic:lemniscate?laps=0.01&{SMALL}") as seq:
        slam = Slam(DET, seq.camera)
        slam.localization_only = True
        try:
            with pytest.raises(SettingsError, match="no map to localise in"):
                slam.track(next(iter(seq)))
        finally:
            slam.close()


def test_load_after_tracking_started_is_refused(small_map: tuple[Path, Slam]) -> None:
    path, saved = small_map
    with pytest.raises(SettingsError, match="before the first frame"):
        saved.load_map(path)
