"""``vslam vocab train|info`` through the CLI entry point: which frames are used (stride, frame
cap, right images), the trained tree's size, ``info`` agreeing with the file, determinism by
seed, and every bad input ending in one ``vslam: error:`` line with exit 2 and no traceback."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vslam.cli.main import main
from vslam.slam.places.vocabulary import Vocabulary


def _kitti(root: Path, n: int = 5, flat: bool = False) -> str:
    """A KITTI-layout sequence of ``n`` 240x320 stereo frames of random 10-px blocks (plenty of
    FAST corners), or of flat grey (none); returns its URI."""
    seq = root / "sequences" / "00"
    rng = np.random.default_rng(0)
    for cam in ("image_0", "image_1"):
        (seq / cam).mkdir(parents=True)
        for i in range(n):
            small = rng.integers(0, 256, (24, 32)).astype(np.uint8)
            img = cv2.resize(small, (320, 240), interpolation=cv2.INTER_NEAREST)
            cv2.imwrite(str(seq / cam / f"{i:06d}.png"), np.full_like(img, 128) if flat else img)
    (seq / "calib.txt").write_text("P0: 300 0 160 0 0 300 120 0 0 0 1 0\n"
                                   "P1: 300 0 160 -90 0 300 120 0 0 0 1 0\n")
    (seq / "times.txt").write_text("\n".join(f"{0.1 * i}" for i in range(n)) + "\n")
    return f"kitti:{root}#00"


@pytest.fixture(scope="module")
def uri(tmp_path_factory: pytest.TempPathFactory) -> str:
    return _kitti(tmp_path_factory.mktemp("kitti"))


def _json_out(capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1, out  # one JSON line
    return json.loads(out[0])


def _one_error_line(code: int, capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vslam: error: "), err
    return lines[0]


def test_train_uses_every_stride_th_frame_and_info_matches_the_file(
        uri: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Stride 2 over 5 frames uses frames 0, 2, 4: 3 images. k = 3, 2 levels on hundreds of
    descriptors is a full tree: 3^2 = 9 words, 1 + 3 + 9 = 13 nodes. Descriptors are at most
    150 per image. ``vocab info`` prints what the saved file holds."""
    out = tmp_path / "v.npz"
    code = main(["vocab", "train", uri, "--out", str(out), "--k", "3", "--levels", "2",
                 "--stride", "2", "--n-features", "150"])
    assert code == 0, capsys.readouterr().err
    summary = _json_out(capsys)
    assert summary["images"] == 3
    assert (summary["k"], summary["levels"], summary["words"]) == (3, 2, 9)
    assert 9 <= int(summary["descriptors"]) <= 3 * 150  # type: ignore[call-overload]
    assert summary["out"] == str(out)
    assert main(["vocab", "info", str(out)]) == 0
    info = _json_out(capsys)
    v = Vocabulary.load(out)
    assert info == {"vocab": str(out), "k": v.k, "levels": v.levels, "words": v.n_words,
                    "nodes": len(v.node_desc)}
    assert (info["words"], info["nodes"]) == (9, 13)


def test_frame_cap_and_right_images_and_seed(uri: str, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """``--max-frames-per-source 2 --right``: 2 frames x 2 cameras = 4 images; the same seed
    gives the same tree node for node (files trained twice are equal)."""
    paths = [tmp_path / "a.npz", tmp_path / "b.npz"]
    for p in paths:
        code = main(["vocab", "train", uri, "--out", str(p), "--k", "2", "--levels", "3",
                     "--max-frames-per-source", "2", "--right", "--n-features", "100",
                     "--seed", "7"])
        assert code == 0, capsys.readouterr().err
        assert _json_out(capsys)["images"] == 4
    a, b = (Vocabulary.load(p) for p in paths)
    np.testing.assert_array_equal(a.node_desc, b.node_desc)
    np.testing.assert_array_equal(a.idf, b.idf)
    assert a.n_words <= 2**3


@pytest.mark.parametrize(("extra", "needle"), [
    (["--levels", "0"], "--levels must be >= 1, got 0"),
    (["--stride", "0"], "--stride must be >= 1, got 0"),
    (["--n-features", "0"], "--n-features must be >= 1, got 0"),
    (["--max-frames-per-source", "0"], "--max-frames-per-source must be >= 1, got 0"),
    (["--k", "2000", "--levels", "2"], "k^levels = 4000000 words is too many"),
])
def test_bad_train_options_exit_2_with_one_line(
        extra: list[str], needle: str, uri: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    """Out-of-range options are refused before any image is read, and nothing is written."""
    out = tmp_path / "v.npz"
    line = _one_error_line(main(["vocab", "train", uri, "--out", str(out), *extra]), capsys)
    assert needle in line
    assert not out.exists()


def test_featureless_images_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Flat grey frames give no descriptors: training has nothing to cluster (exit 2)."""
    flat = _kitti(tmp_path / "flat", n=2, flat=True)
    line = _one_error_line(main(["vocab", "train", flat, "--out", str(tmp_path / "v.npz"),
                                 "--k", "3", "--levels", "1"]), capsys)
    assert "need at least k=3 descriptors" in line


def test_info_of_a_file_that_is_not_a_vocabulary_exits_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A text file named .npz, and an .npz without the vocabulary's arrays, are named."""
    text = tmp_path / "text.npz"
    text.write_text("not a zip\n")
    assert "text.npz: not a vocabulary .npz" in _one_error_line(
        main(["vocab", "info", str(text)]), capsys)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    assert "other.npz: not a vocabulary .npz" in _one_error_line(
        main(["vocab", "info", str(other)]), capsys)


@pytest.mark.parametrize("argv", [
    ["vocab"],  # no action
    ["vocab", "train", "x", "--out", "v.npz", "--k", "three"],
    ["vocab", "train", "x"],  # --out is required
])
def test_argument_errors_exit_2_with_one_line(argv: list[str],
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """argparse's own errors are one ``vslam: error:`` line and exit 2, no usage block."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    _one_error_line(int(exc.value.code or 0), capsys)
