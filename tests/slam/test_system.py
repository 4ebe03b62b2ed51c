"""The Slam system: trajectories it exposes, the map's covisibility graph, and the issue's
accuracy targets on the real reference clips (KITTI clip, static EuRoC start)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.support.slam_planar_world import PlanarCorridor
from vslam.errors import SettingsError
from vslam.metrics import ape
from vslam.slam.backend.local_mapping import LocalMappingOptions
from vslam.slam.backend.map import COVIS_MIN_SHARED
from vslam.slam.settings import Settings
from vslam.slam.system import Slam
from vslam.trajectory import Trajectory

#: Local mapping inline at each keyframe: deterministic runs.
INLINE = LocalMappingOptions(threaded=False)


def track_all(uri: str) -> tuple[Slam, Trajectory | None]:
    """Every frame of sequence ``uri`` through a default (concurrent) Slam: it and the
    sequence's ground truth, as a user's first run would be."""
    from vslam.io import open_sequence

    with open_sequence(uri) as seq:
        slam = Slam(Settings(), seq.camera)
        for f in seq:
            slam.track(f)
        return slam, seq.ground_truth


@pytest.fixture(scope="module")
def tracked() -> tuple[PlanarCorridor, Slam]:
    seq = PlanarCorridor(n=24, step=0.25, seed=2)
    slam = Slam(Settings(), seq.camera, mapping_options=INLINE)
    for f in seq:
        slam.track(f)
    slam.close()
    return seq, slam


def test_needs_a_camera() -> None:
    with pytest.raises(SettingsError, match="camera"):
        Slam(Settings())


def test_trajectories_and_counts(tracked: tuple[PlanarCorridor, Slam]) -> None:
    seq, slam = tracked
    online, final, kfs = (slam.online_trajectory(), slam.final_trajectory(),
                          slam.keyframe_trajectory())
    assert len(online) == len(final) == len(seq)
    assert 2 <= len(kfs) <= len(seq) == slam.frames_seen
    np.testing.assert_allclose(online.timestamps, seq.stamps)
    # the world is the first camera: the first online pose is the identity
    np.testing.assert_allclose(online.positions[0], 0.0, atol=1e-12)
    # keyframes that were frames: final pose == keyframe pose
    common = np.isin(final.timestamps, kfs.timestamps)
    np.testing.assert_allclose(final.positions[common], kfs.positions, atol=1e-9)
    path = seq.ground_truth.path_length()
    for traj in (online, final, kfs):
        assert ape(seq.ground_truth, traj, align="se3").stats.rmse < 0.01 * path
    assert slam.n_map_points > 100


def test_covisibility_graph_and_spanning_tree(tracked: tuple[PlanarCorridor, Slam]) -> None:
    _, slam = tracked
    mp = slam.map
    ids = sorted(mp.keyframes)
    for k in ids:
        mp.update_connections(k)
        shared = mp.shared_counts(k)
        expect = {o: c for o, c in shared.items() if c >= COVIS_MIN_SHARED}
        if not expect and shared:  # a keyframe with no strong neighbour keeps its best one
            best = max(shared, key=shared.__getitem__)
            expect = {best: shared[best]}
        assert mp.covis[k] == expect
        for other, w in mp.covis[k].items():
            assert mp.covis[other][k] == w  # symmetric weights
    # every keyframe but the first has a parent in the spanning tree, earlier in time
    for k in ids[1:]:
        assert mp.parent[k] in mp.keyframes and mp.parent[k] != k
    assert ids[0] not in mp.parent


@pytest.mark.shared
@pytest.mark.slow
def test_kitti_clip_ape_target(shared_data: Path) -> None:
    """Issue 4 target: APE odometry RMSE ≤ 0.10 m on kitti_clip#90 with default settings."""
    slam, gt = track_all(f"kitti:{shared_data / 'kitti_clip'}#90")
    assert gt is not None and slam.lost_frames == 0
    assert ape(gt, slam.online_trajectory(), align="se3").stats.rmse <= 0.10
    assert ape(gt, slam.keyframe_trajectory(), align="se3").stats.rmse <= 0.10


@pytest.mark.shared
@pytest.mark.slow
def test_static_euroc_clip_stays_put(shared_data: Path) -> None:
    """Issue 4 target: the MAV stands still; every position within 0.02 m of the first."""
    slam, _ = track_all(f"euroc:{shared_data / 'euroc_v101_start'}")
    p = slam.online_trajectory().positions
    assert len(p) >= 90
    assert np.linalg.norm(p - p[0], axis=1).max() < 0.02


def test_loop_closing_is_wired_to_the_mappers_worker_and_tracking() -> None:
    """The loop closer gets the mapper's BA worker (its large pose graphs run in the spawned
    process) and the tracker's correction flag, at construction; it is called outside the
    map lock, after the user's hooks."""
    import os

    seen: list[int] = []
    slam = Slam(Settings(), PlanarCorridor(n=2).camera, hooks=[lambda mp, kf: seen.append(kf.id)])
    try:
        closer = slam.loop_closer
        assert closer is not None
        assert slam.mapper.hooks[0] is not closer
        # map merging runs first (ORB-SLAM3 looks for a merge before a loop), then loop closing
        assert slam.mapper.locking_hooks == [slam.map_merger, closer]
        assert closer.offload is not None and closer.offload(os.getpid) != os.getpid()
        assert slam.mapper.worker.started
        assert closer.on_correction is not None
        assert not slam.tracker._map_corrected.is_set()
        closer.on_correction()
        assert slam.tracker._map_corrected.is_set()
    finally:
        slam.close()
    assert not slam.mapper.worker.started  # closed with the system


def test_loop_closing_asked_for_but_unavailable_is_an_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With loop closing's module missing, a system asked to close loops refuses to start
    (one VslamError naming the setting) instead of running without loops; with loop closing
    off it starts."""
    import dataclasses
    import sys

    from vslam.errors import VslamError

    cam = PlanarCorridor(n=2).camera
    monkeypatch.setitem(sys.modules, "vslam.slam.places.loop_closing", None)  # import fails
    with pytest.raises(VslamError, match=r"System\.LoopClosing: loop closing cannot run") as ei:
        Slam(Settings(), cam, mapping_options=INLINE)
    assert isinstance(ei.value, RuntimeError)
    slam = Slam(dataclasses.replace(Settings(), loop_closing=0), cam, mapping_options=INLINE)
    try:
        assert slam.loop_closer is None
    finally:
        slam.close()
