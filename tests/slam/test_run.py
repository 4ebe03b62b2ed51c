"""``vslam.slam.run`` itself: run_slam on a short planar-corridor sequence with exact truth and an
INS channel, checked against truth computed here: the trajectory files are the returned
trajectories, the APE figures in run.json equal an SE(3) Umeyama alignment done with numpy's SVD,
the reference (INS or truth) and its files follow ``reference``, run.json records the camera,
the sequence and the switches, skipped frames are counted and ``strict`` stops with outputs
written; plus camera_mismatch's tolerances and the --out checks. (Output keys, --rerun, real-time
replay and damaged-image runs are in tests/cli/test_run.py; determinism in test_deterministic.)"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.support.slam_planar_world import PlanarCorridor
from vslam.camera import StereoCamera, StereoFrame
from vslam.errors import SequenceError
from vslam.fileio import OutputPathError
from vslam.io.base import SkippedFrame
from vslam.io.tum import read_tum
from vslam.slam.run import RunResult, camera_mismatch, run_slam
from vslam.slam.settings import Settings
from vslam.trajectory import Trajectory

N_FRAMES = 14  # frames tracked by the main run (of 16 rendered)


class FrameList:
    """Pre-rendered frames as a StereoSequence (rendered once per module, replayed by each
    run), with optional ground truth, INS channel and reader-dropped frame records."""

    def __init__(self, frames: list[StereoFrame], camera: StereoCamera, uri: str,
                 gt: Trajectory | None, ins: Trajectory | None = None,
                 skipped: list[SkippedFrame] | None = None) -> None:
        self.frames, self.camera, self.uri = frames, camera, uri
        self._gt, self.ins = gt, ins
        self.skipped = skipped if skipped is not None else []

    @property
    def ground_truth(self) -> Trajectory | None:
        return self._gt

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[StereoFrame]:
        return iter(self.frames)

    def __enter__(self) -> FrameList:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


@pytest.fixture(scope="module")
def corridor() -> tuple[PlanarCorridor, list[StereoFrame]]:
    """16 frames, 0.2 m apart down the textured corridor, rendered once."""
    world = PlanarCorridor(n=16, step=0.2, seed=4)
    return world, world.frames()


def _ins(gt: Trajectory) -> Trajectory:
    """An INS channel: the truth with 2 cm Gaussian position noise (seeded)."""
    noise = np.random.default_rng(9).normal(0.0, 0.02, gt.positions.shape)
    return Trajectory(gt.timestamps, gt.positions + noise, gt.quaternions, name="ins")


@pytest.fixture(scope="module")
def main_run(corridor: tuple[PlanarCorridor, list[StereoFrame]],
             tmp_path_factory: pytest.TempPathFactory) -> tuple[FrameList, RunResult]:
    """One run of the first 14 frames with truth and an INS (reference auto → INS)."""
    world, frames = corridor
    seq = FrameList(frames, world.camera, world.uri, world.ground_truth,
                    _ins(world.ground_truth))
    out = tmp_path_factory.mktemp("run") / "out"
    res = run_slam(seq, Settings(), out, max_frames=N_FRAMES, progress=False, seed=1,
                   local_ba=False)
    return seq, res


def _umeyama_se3_rmse(ref: Trajectory, est: Trajectory) -> float:
    """APE RMSE (m) after the least-squares rigid alignment of ``est`` onto ``ref`` over
    their common stamps (Umeyama 1991 without scale, via numpy's SVD)."""
    common, i_ref, i_est = np.intersect1d(ref.timestamps, est.timestamps, return_indices=True)
    assert common.size >= 3
    q, p = ref.positions[i_ref], est.positions[i_est]
    mq, mp = q.mean(axis=0), p.mean(axis=0)
    u, _, vt = np.linalg.svd((q - mq).T @ (p - mp))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    r = u @ d @ vt
    t = mq - r @ mp
    err = q - (p @ r.T + t)
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def test_trajectory_files_are_the_returned_trajectories(main_run: tuple[FrameList, RunResult]
                                                        ) -> None:
    """frames.tum, keyframes.tum and frames_final.tum read back (read_tum) as the returned
    trajectories; their stamps are frame stamps of the 14 frames run, keyframes a subset."""
    seq, res = main_run
    stamps = {f.timestamp for f in seq.frames[:N_FRAMES]}
    for name, traj in (("frames.tum", res.online), ("keyframes.tum", res.keyframes),
                       ("frames_final.tum", res.final)):
        back = read_tum(res.out_dir / name)
        assert len(back) == len(traj) > 0, name
        np.testing.assert_allclose(back.timestamps, traj.timestamps, atol=1e-9)
        np.testing.assert_array_equal(back.positions, traj.positions)
        assert {round(t, 9) for t in back.timestamps} <= {round(t, 9) for t in stamps}, name
    assert set(res.keyframes.timestamps) <= set(res.final.timestamps)


def test_ape_figures_equal_an_independent_alignment(main_run: tuple[FrameList, RunResult]
                                                    ) -> None:
    """With an INS, ape_* are scored against it and ape_*_truth against exact truth; each
    equals the numpy Umeyama RMSE of the written trajectories (run.json keeps 6 decimals), and
    the tracked poses are within 5 cm RMS of the truth on this textured corridor."""
    seq, res = main_run
    s = res.summary
    assert s["reference"] == "ins"
    assert seq.ins is not None and seq.ground_truth is not None
    for key, ref, est in (("ape_odom_rmse", seq.ins, res.online),
                          ("ape_kf_rmse", seq.ins, res.keyframes),
                          ("ape_odom_rmse_truth", seq.ground_truth, res.online),
                          ("ape_kf_rmse_truth", seq.ground_truth, res.keyframes)):
        if len(est) < 3:
            assert s[key] is None, key  # too few poses to align: None, not a number
            continue
        assert s[key] == pytest.approx(_umeyama_se3_rmse(ref, est), abs=1e-6), key
    assert s["ape_odom_rmse_truth"] < 0.05
    # the INS is truth + 2 cm noise per axis: against it the error is the larger one
    assert s["ape_odom_rmse"] > s["ape_odom_rmse_truth"]


def test_reference_files_are_the_sequences(main_run: tuple[FrameList, RunResult]) -> None:
    """ground_truth.tum and ins.tum hold the sequence's truth and INS, every pose."""
    seq, res = main_run
    for name, traj in (("ground_truth.tum", seq.ground_truth), ("ins.tum", seq.ins)):
        assert traj is not None
        back = read_tum(res.out_dir / name)
        np.testing.assert_allclose(back.timestamps, traj.timestamps, atol=1e-9)
        np.testing.assert_array_equal(back.positions, traj.positions)


def test_run_json_records_what_ran(main_run: tuple[FrameList, RunResult]) -> None:
    """run.json (equal to the returned summary) names the sequence, counts the 14 frames and
    as many tracked poses as frames.tum holds, nothing skipped, and records the camera used,
    the settings with that camera, the switches and the seed."""
    seq, res = main_run
    s = json.loads((res.out_dir / "run.json").read_text())
    assert s == json.loads(json.dumps(res.summary))
    assert s["sequence"] == seq.uri
    assert (s["completed"], s["error"], s["frames"]) == (True, None, N_FRAMES)
    assert s["tracked_frames"] == len(res.online)
    assert (s["skipped_frames"], s["skipped"], s["realtime"]) == (0, [], None)
    cam = dataclasses.asdict(seq.camera)
    assert s["camera"] == pytest.approx(cam) and s["settings"]["camera"] == pytest.approx(cam)
    assert (s["settings_file"], s["settings_file_camera"]) == (None, None)
    assert (s["local_ba"], s["strict"], s["seed"]) == (False, False, 1)
    assert s["settings"]["ORBextractor.nFeatures"] == Settings().to_dict()[
        "ORBextractor.nFeatures"]
    assert s["wall_s"] > 0 and s["fps"] == pytest.approx(N_FRAMES / s["wall_s"], rel=0.05)


def test_without_ground_truth_nothing_is_scored(corridor: tuple[PlanarCorridor,
                                                                list[StereoFrame]],
                                                tmp_path: Path) -> None:
    """No truth and no INS: no APE/RPE keys, reference None, no reference files."""
    world, frames = corridor
    seq = FrameList(frames, world.camera, "memory:no-gt", None)
    res = run_slam(seq, Settings(), tmp_path / "o", max_frames=3, progress=False,
                   local_ba=False)
    assert res.summary["reference"] is None
    assert not any(k.startswith(("ape_", "rpe_")) for k in res.summary)
    assert not (tmp_path / "o" / "ground_truth.tum").exists()
    assert not (tmp_path / "o" / "ins.tum").exists()
    assert res.summary["frames"] == 3


def test_reference_truth_ignores_the_ins_for_scoring(corridor: tuple[PlanarCorridor,
                                                                     list[StereoFrame]],
                                                     tmp_path: Path) -> None:
    """reference='truth' with an INS: scored against truth (no *_truth keys), ins.tum still
    written; a reader-dropped frame inside the run is counted with its record, one past the
    max_frames cut is left out."""
    world, frames = corridor
    dropped = [SkippedFrame(2, "unreadable image", "left/000002.png"),
               SkippedFrame(9, "empty image", "right/000009.png")]
    seq = FrameList(frames, world.camera, "memory:ref", world.ground_truth,
                    _ins(world.ground_truth), skipped=dropped)
    res = run_slam(seq, Settings(), tmp_path / "o", max_frames=4, progress=False,
                   local_ba=False, reference="truth")
    s = res.summary
    assert s["reference"] == "truth"
    assert not any(k.endswith("_truth") for k in s)
    assert (tmp_path / "o" / "ins.tum").exists()
    assert s["skipped_frames"] == 1
    assert s["skipped"] == [{"index": 2, "reason": "unreadable image",
                             "file": "left/000002.png"}]
    assert s["ape_odom_rmse"] == pytest.approx(
        _umeyama_se3_rmse(world.ground_truth, res.online), abs=1e-6)
    if len(res.keyframes) < 3:  # two keyframes cannot be aligned: None, not a number
        assert s["ape_kf_rmse"] is None
    else:
        assert s["ape_kf_rmse"] == pytest.approx(
            _umeyama_se3_rmse(world.ground_truth, res.keyframes), abs=1e-6)


def test_strict_stops_at_a_frame_dropped_when_the_sequence_opened(
        corridor: tuple[PlanarCorridor, list[StereoFrame]], tmp_path: Path) -> None:
    """strict with a frame the reader dropped on opening: no frame is tracked, the outputs
    and run.json (completed false, the error naming the file) are written, then SequenceError
    with the same message."""
    world, frames = corridor
    drop = SkippedFrame(0, "truncated PNG", "left/000000.png")
    seq = FrameList(frames, world.camera, "memory:strict", world.ground_truth, skipped=[drop])
    out = tmp_path / "strict"
    with pytest.raises(SequenceError) as err:
        run_slam(seq, Settings(), out, progress=False, local_ba=False, strict=True)
    want = (f"left/000000.png: truncated PNG (frame 0): --strict stops the run at a skipped "
            f"frame (outputs up to it written to {out})")
    assert str(err.value) == want
    s = json.loads((out / "run.json").read_text())
    assert (s["completed"], s["error"], s["frames"], s["strict"]) == (False, want, 0, True)
    assert s["skipped"] == [drop.as_dict()]
    for name in ("frames.tum", "keyframes.tum", "frames_final.tum", "ground_truth.tum"):
        assert (out / name).is_file(), name


def test_out_that_cannot_be_a_folder_is_refused_before_opening(tmp_path: Path) -> None:
    """--out on an existing file, or below one, is an OutputPathError naming it; the sequence
    is never opened (its URI would fail if it were)."""
    f = tmp_path / "notes.txt"
    f.write_text("keep\n")
    with pytest.raises(OutputPathError, match=r"notes\.txt: exists and is not a folder"):
        run_slam("synthetic:does-not-exist", Settings(), f, progress=False)
    with pytest.raises(OutputPathError, match=r"notes\.txt/sub: cannot create the output folder"):
        run_slam("synthetic:does-not-exist", Settings(), f / "sub", progress=False)
    assert f.read_text() == "keep\n"


CAM = StereoCamera(450.0, 451.0, 376.0, 240.0, 0.3, 752, 480)


@pytest.mark.parametrize(
    ("changes", "want"),
    [
        ({}, ""),
        ({"fx": 450.04, "cy": 239.96}, ""),  # within 0.05 px
        ({"fx": 450.06}, "fx 450.06 vs 450"),
        ({"fy": 450.9, "cx": 377.0}, "fy 450.9 vs 451, cx 377 vs 376"),
        ({"baseline": 0.30029}, ""),  # 0.29 mm off: within 1e-3 relative (0.3 mm)
        ({"baseline": 0.30031}, "baseline 0.30031 vs 0.3 m"),
        ({"width": 1241, "height": 376}, "size 1241x376 vs 752x480"),
    ],
)
def test_camera_mismatch_tolerances(changes: dict[str, float], want: str) -> None:
    """Intrinsics differing by more than 0.05 px, a baseline by more than 0.1 % and any size
    difference are named in the order fx fy cx cy, baseline, size; within them: ""."""
    other = dataclasses.replace(CAM, **changes)
    assert camera_mismatch(other, CAM) == want


def test_camera_mismatch_without_a_file_camera() -> None:
    """A settings file without a camera never mismatches."""
    assert camera_mismatch(None, CAM) == ""
