"""Deterministic mode (``Settings.deterministic``): local mapping and loop closing at fixed
points of the frame loop, every random choice seeded, so repeated runs write the same bytes;
the concurrent default stays as it was."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from tests.support.slam_planar_world import PlanarCorridor
from vslam.errors import SettingsError
from vslam.slam.backend.local_mapping import LocalMappingOptions
from vslam.slam.run import RunResult, run_slam
from vslam.slam.settings import Settings, settings_hash
from vslam.slam.system import Slam, deterministic_seed

#: 30 frames of the built-in world at a small image size (about 4 s a run on a free core).
SEQ = "synthetic:lemniscate?laps=0.05&speed=1&rate=10&width=480&height=320"
DET = Settings(deterministic=True)
OUTPUTS = ("frames.tum", "keyframes.tum", "frames_final.tum")
#: run.json's accuracy figures: scored against the INS channel, and against exact truth.
FIGURES = ("ape_kf_rmse", "ape_odom_rmse", "rpe_odom_rmse",
           "ape_kf_rmse_truth", "ape_odom_rmse_truth", "rpe_odom_rmse_truth")


@pytest.fixture(scope="module")
def three_runs(tmp_path_factory: pytest.TempPathFactory) -> list[RunResult]:
    """The same deterministic run three times in this process; the third with one OpenCV
    thread and every BLAS/OpenMP pool limited to one thread (the others: the defaults)."""
    root = tmp_path_factory.mktemp("det")
    runs = [run_slam(SEQ, DET, root / f"run{i}", progress=False, seed=3) for i in range(2)]
    n_cv = cv2.getNumThreads()
    try:
        cv2.setNumThreads(1)
        with threadpool_limits(limits=1):
            runs.append(run_slam(SEQ, DET, root / "run2", progress=False, seed=3))
    finally:
        cv2.setNumThreads(n_cv)
    return runs


def test_three_runs_write_the_same_bytes(three_runs: list[RunResult]) -> None:
    first = three_runs[0]
    for run in three_runs[1:]:
        for name in OUTPUTS:
            assert (run.out_dir / name).read_bytes() == (first.out_dir / name).read_bytes(), name
        assert {k: run.summary[k] for k in FIGURES} == {k: first.summary[k] for k in FIGURES}
        assert run.summary["keyframes_created"] == first.summary["keyframes_created"]
        assert run.summary["map_points"] == first.summary["map_points"]
    for run in three_runs:
        assert run.summary["mode"] == "deterministic" and run.summary["seed"] == 3


def test_the_repeated_run_is_a_real_one(three_runs: list[RunResult]) -> None:
    """Same bytes, and right: every frame tracked, poses within centimetres of exact truth."""
    s = three_runs[0].summary
    assert s["frames"] == s["tracked_frames"] == 30 and s["lost_frames"] == 0
    assert s["keyframes_created"] >= 3
    lines = (three_runs[0].out_dir / "frames.tum").read_text().splitlines()
    assert len([ln for ln in lines if ln and not ln.startswith("#")]) == 30
    assert 0.0 < s["ape_odom_rmse_truth"] < 0.02 and 0.0 < s["ape_kf_rmse_truth"] < 0.02


def _schedule(slam: Slam) -> tuple[object, ...]:
    """How a system runs: mode, seed, mapper thread, BA process, global BA, verify seed."""
    closer = slam.loop_closer
    assert closer is not None
    return (slam.mode, slam.seed, slam.mapper.options.threaded, slam.mapper.worker.enabled,
            closer.params.global_ba.mode, closer.params.seed)


def test_deterministic_schedules_inline_and_seeds() -> None:
    """Deterministic: no mapper thread, no BA process, global BA inline, loop verification and
    the global generators seeded from ``seed`` (even when the options asked for a thread);
    concurrent: the defaults as they were."""
    cam = PlanarCorridor(n=2, step=0.25, seed=2).camera
    det = Slam(DET, cam, mapping_options=LocalMappingOptions(threaded=True), seed=5)
    try:
        assert np.random.random() == np.random.RandomState(5).random_sample()
        assert _schedule(det) == ("deterministic", 5, False, False, "inline", 5)
    finally:
        det.close()
    conc = Slam(Settings(), cam, seed=5)
    try:
        assert _schedule(conc) == ("concurrent", None, True, True, "background", 0)
    finally:
        conc.close()


def test_mode_is_not_a_setting_of_the_hash() -> None:
    """The mode is how the system runs, not a tuning value: sweep keys and run.json's
    settings hash are the same in both modes; a non-bool is refused."""
    assert DET.to_dict() == Settings().to_dict()
    assert settings_hash(DET) == settings_hash(Settings())
    with pytest.raises(SettingsError, match="deterministic"):
        Settings(deterministic=1)  # type: ignore[arg-type]


def test_realtime_replay_refused(tmp_path: Path) -> None:
    """A real-time replay drops frames by the wall clock: it cannot repeat, so it is refused
    before anything is written."""
    with pytest.raises(SettingsError, match="--deterministic: not with --realtime"):
        run_slam(SEQ, DET, tmp_path / "rt", progress=False, seed=3, realtime_speed=1.0)
    assert not (tmp_path / "rt" / "run.json").exists()


@pytest.mark.shared
@pytest.mark.slow
def test_kitti_clip_repeats_byte_for_byte(shared_data: Path, tmp_path: Path) -> None:
    """The real clip (51 frames, KITTI 90) twice: the same bytes and figures, and the
    accuracy of the issue-4 target (APE odometry ≤ 0.10 m against the clip's poses)."""
    uri = f"kitti:{shared_data / 'kitti_clip'}#90"
    settings = dataclasses.replace(Settings(), deterministic=True)
    a, b = (run_slam(uri, settings, tmp_path / n, progress=False, seed=3) for n in "ab")
    for name in OUTPUTS:
        assert (a.out_dir / name).read_bytes() == (b.out_dir / name).read_bytes(), name
    figures = ("ape_kf_rmse", "ape_odom_rmse", "rpe_odom_rmse")
    assert {k: a.summary[k] for k in figures} == {k: b.summary[k] for k in figures}
    assert a.summary["mode"] == "deterministic"
    assert a.summary["tracked_frames"] == a.summary["frames"] == 51
    assert a.summary["ape_odom_rmse"] <= 0.10


@pytest.mark.parametrize("seed", [-1, 2**31, 2**32 + 7])
def test_seed_outside_c_int_seeds_both_generators(seed: int) -> None:
    """A seed outside OpenCV's C int is folded into 32 bits, not a crash: numpy gets the
    unsigned bits, OpenCV the same bits read as a signed int (two's complement)."""
    s = seed % 2**32
    np.random.seed(s)
    want_np = np.random.rand(3)
    cv2.setRNGSeed(s - 2**32 if s >= 2**31 else s)
    want_cv = cv2.randu(np.zeros(3), 0.0, 1.0).copy()
    assert deterministic_seed(seed) == s
    assert np.array_equal(np.random.rand(3), want_np)
    assert np.array_equal(cv2.randu(np.zeros(3), 0.0, 1.0), want_cv)
