"""KITTI odometry reader: the shared clip's reference numbers and damaged-folder handling."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from vslam.errors import CalibrationError, FormatError, SequenceError
from vslam.io.kitti import KittiSequence
from vslam.io.sequences import open_sequence

FX, CX, CY, BF = 707.0912, 601.8873, 183.1104, 379.8145  # shared/data/README.md


@pytest.mark.shared
def test_shared_clip_reference_numbers(shared_data: Path) -> None:
    """51 frames, fx 707.0912, baseline 379.8145/707.0912 = 0.5372 m, images unmodified."""
    root = shared_data / "kitti_clip"
    with open_sequence(f"kitti:{root}#90") as seq:
        assert len(seq) == 51
        cam = seq.camera
        assert cam.fx == pytest.approx(FX) and cam.fy == pytest.approx(FX)
        assert (cam.cx, cam.cy) == (pytest.approx(CX), pytest.approx(CY))
        assert cam.baseline == pytest.approx(BF / FX, abs=1e-12)
        assert round(cam.baseline, 4) == 0.5372
        assert (cam.width, cam.height) == (1226, 370)
        frames = list(seq)
    assert len(frames) == 51 and seq.skipped_frames == 0
    assert np.allclose([f.timestamp for f in frames], np.arange(51) * 0.1)
    raw = cv2.imread(str(root / "sequences/90/image_1/000037.png"), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(frames[37].right, raw)
    gt = seq.ground_truth
    assert gt is not None and len(gt) == 51
    assert np.allclose(gt.matrices()[0], np.eye(4), atol=1e-9)
    # README: about 60 m nearly straight, ~1.2 m between frames.
    assert 55 < gt.path_length() < 65
    assert np.median(gt.step_lengths()) == pytest.approx(1.2, abs=0.15)


@pytest.mark.shared
def test_bare_root_autodetects(shared_data: Path) -> None:
    """A bare KITTI root with one sequence opens without a scheme or '#SEQ'."""
    seq = open_sequence(str(shared_data / "kitti_clip"))
    assert isinstance(seq, KittiSequence) and len(seq) == 51


def _make_kitti(root: Path, n: int = 5, times: list[float] | None = None,
                bf: float = 50.0) -> Path:
    seq = root / "sequences" / "07"
    rng = np.random.default_rng(0)
    for cam in ("image_0", "image_1"):
        (seq / cam).mkdir(parents=True)
        for i in range(n):
            img = rng.integers(0, 256, (24, 40), dtype=np.uint8)
            cv2.imwrite(str(seq / cam / f"{i:06d}.png"), img)
    p0 = [100, 0, 20, 0, 0, 100, 12, 0, 0, 0, 1, 0]
    p1 = [100, 0, 20, -bf, 0, 100, 12, 0, 0, 0, 1, 0]
    (seq / "calib.txt").write_text(
        "P0: " + " ".join(map(str, p0)) + "\nP1: " + " ".join(map(str, p1)) + "\n"
    )
    stamps = times if times is not None else [0.1 * i for i in range(n)]
    (seq / "times.txt").write_text("\n".join(f"{t:.6f}" for t in stamps) + "\n")
    return seq


def test_missing_and_corrupt_images_are_skipped_counted_warned(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A missing right file drops its pair at open; an undecodable file drops it in iteration."""
    seq_dir = _make_kitti(tmp_path, n=6)
    (seq_dir / "image_1" / "000002.png").unlink()
    (seq_dir / "image_0" / "000004.png").write_bytes(b"not a png")
    with caplog.at_level(logging.WARNING):
        seq = open_sequence(f"kitti:{tmp_path}#07")
        assert len(seq) == 5 and seq.skipped_frames == 1
        frames = list(seq)
    assert [f.index for f in frames] == [0, 1, 3, 5]
    assert seq.skipped_frames == 2
    assert seq.skip_reasons["missing right image"] == 1
    assert seq.skip_reasons["unreadable image"] == 1
    assert "skipped 1 frame" in caplog.text and "missing image" in caplog.text
    assert seq.camera.baseline == pytest.approx(0.5)
    # each drop is recorded with its frame and file (run.json lists them)
    assert [(r.index, Path(r.file).relative_to(seq_dir).as_posix()) for r in seq.skipped] == [
        (2, "image_1/000002.png"), (4, "image_0/000004.png")]
    assert "cannot be decoded" in seq.skipped[1].reason


def test_empty_and_truncated_pngs_warn_at_their_frame(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A 0-byte right PNG and a left PNG cut short: each is warned while its frame is read
    (before the next frame is yielded), with the file and the reason."""
    seq_dir = _make_kitti(tmp_path, n=5)
    (seq_dir / "image_1" / "000001.png").write_bytes(b"")
    left3 = seq_dir / "image_0" / "000003.png"
    left3.write_bytes(left3.read_bytes()[:100])
    seq = open_sequence(f"kitti:{tmp_path}#07")
    it = iter(seq)
    with caplog.at_level(logging.WARNING):
        assert next(it).index == 0 and not caplog.records
        assert next(it).index == 2
        assert len(caplog.records) == 1
        assert "image_1/000001.png" in caplog.text and "empty file (0 bytes)" in caplog.text
        assert next(it).index == 4
        assert len(caplog.records) == 2 and "000003.png: unreadable image: truncated PNG" in (
            caplog.records[1].getMessage())
    assert [r.index for r in seq.skipped] == [1, 3] and seq.skipped_frames == 2


def test_damaged_first_image_does_not_hide_the_sequence(tmp_path: Path) -> None:
    """The image size comes from the first decodable left image; frame 0 is skipped."""
    seq_dir = _make_kitti(tmp_path, n=3)
    (seq_dir / "image_0" / "000000.png").write_bytes(b"")
    seq = open_sequence(f"kitti:{tmp_path}#07")
    assert (seq.camera.width, seq.camera.height) == (40, 24)
    assert [f.index for f in seq] == [1, 2] and seq.skipped[0].index == 0


def test_non_monotonic_times_error_names_file(tmp_path: Path) -> None:
    """times.txt going backwards is a FormatError naming times.txt and the line."""
    _make_kitti(tmp_path, n=4, times=[0.0, 0.1, 0.05, 0.3])
    with pytest.raises(FormatError, match=r"times\.txt.*line 3"):
        open_sequence(f"kitti:{tmp_path}#07")


def test_bad_baseline_and_unknown_sequence(tmp_path: Path) -> None:
    """Swapped cameras (negative baseline) and a wrong '#SEQ' are clear errors."""
    _make_kitti(tmp_path, n=2, bf=-50.0)
    with pytest.raises(CalibrationError, match="baseline"):
        open_sequence(f"kitti:{tmp_path}#07")
    with pytest.raises(SequenceError, match=r"sequence '99' not found.*07"):
        open_sequence(f"kitti:{tmp_path}#99")
    with pytest.raises(SequenceError, match="unknown option"):
        open_sequence(f"kitti:{tmp_path}?colour=1#07")


def test_poses_count_mismatch(tmp_path: Path) -> None:
    """A poses file with a different count than times.txt names the poses file."""
    _make_kitti(tmp_path, n=3)
    (tmp_path / "poses").mkdir()
    (tmp_path / "poses" / "07.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(FormatError, match=r"07\.txt: 1 poses but times\.txt has 3"):
        open_sequence(f"kitti:{tmp_path}#07")
