"""Synthetic sequences: URI options, lazy frames, ground truth/INS, presets, file round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vslam.errors import SequenceError
from vslam.io.synthetic.paths import lemniscate
from vslam.io.synthetic.rig import CameraMount
from vslam.io.synthetic.sequence import load_preset_file, open_synthetic, parse_synthetic_params
from vslam.io.synthetic.world import PRESETS, WorldParams, preset
from vslam.sequence import StereoSequence

PRESET_DIR = Path(__file__).resolve().parents[3] / "datasets" / "presets"


def test_open_and_protocol() -> None:
    seq = open_synthetic("lemniscate", {"duration": "0.25", "width": "640", "height": "400"})
    assert isinstance(seq, StereoSequence)
    assert len(seq) == 6
    assert seq.camera.width == 640 and seq.camera.height == 400
    assert seq.camera.fx == pytest.approx(320.0)  # HFOV 90°
    assert seq.camera.baseline == 0.32
    assert seq.uri.startswith("synthetic:lemniscate?")
    gt = seq.ground_truth
    assert gt is not None and len(gt) == 6
    expected = lemniscate(duration=0.25).camera_trajectory(CameraMount())
    np.testing.assert_allclose(gt.positions, expected.positions)
    assert len(seq.ins) == 6
    np.testing.assert_allclose(seq.ins.timestamps, gt.timestamps)
    # The INS keeps its 20 Hz clock when the camera runs at another rate.
    fast = open_synthetic("lemniscate", {"duration": "1", "rate": "30"})
    assert len(fast) == 31 and len(fast.ins) == 21
    np.testing.assert_array_equal(seq.timestamps(), gt.timestamps)
    with seq:
        frames = list(seq)
    assert [f.index for f in frames] == list(range(6))
    assert frames[0].left.shape == (400, 640) and frames[0].left.dtype == np.uint8
    np.testing.assert_allclose([f.timestamp for f in frames], gt.timestamps)
    # Deterministic: the same frame rendered again is identical.
    again = open_synthetic("lemniscate", {"duration": "0.25", "width": "640", "height": "400"})
    np.testing.assert_array_equal(again.frame(3).right, frames[3].right)


def test_open_sequence_facade_and_unknown_key() -> None:
    from vslam.io import open_sequence

    seq = open_sequence("synthetic:square-loop?duration=0.1&side=8&seed=2")
    assert len(seq) == 3
    with pytest.raises(SequenceError) as err:
        open_sequence("synthetic:lemniscate?laps=1&colour=red")
    msg = str(err.value)
    assert "colour" in msg and "valid keys" in msg and "laps" in msg and "seed" in msg
    assert "\n" not in msg


@pytest.mark.parametrize(
    ("name", "params", "match"),
    [
        ("lemniscate", {"side": "3"}, "unknown option"),  # side is square-loop only
        ("straight", {"laps": "2"}, "unknown option"),
        ("lemniscate", {"laps": "abc"}, "laps='abc'"),
        ("lemniscate", {"laps": "-1"}, "laps"),
        ("lemniscate", {"seed": "1.5"}, "seed"),
        ("lemniscate", {"width": "nan"}, "width"),
        ("lemniscate", {"preset": "nosuch"}, "preset"),
        ("circle", {}, "unknown sequence"),
    ],
)
def test_bad_options(name: str, params: dict[str, str], match: str) -> None:
    with pytest.raises(SequenceError, match=match):
        parse_synthetic_params(name, params)


def test_path_options_and_laps() -> None:
    cfg = parse_synthetic_params("lemniscate", {"laps": "0.5", "speed": "0.5", "rate": "10"})
    p = cfg.path()
    assert p.length == pytest.approx(0.5 * p.curve.lap_length, abs=0.05)
    assert p.rate == 10.0
    assert parse_synthetic_params("lemniscate", {}).path().duration == pytest.approx(
        2 * lemniscate().curve.lap_length / 0.3)
    s = parse_synthetic_params("straight", {"distance": "5"}).path()
    assert 5.0 - 0.3 / 20 < s.x[-1] <= 5.0


def test_preset_files_match_builtins() -> None:
    for name in PRESETS:
        path = PRESET_DIR / f"{name}.yaml"
        assert path.is_file(), path
        assert WorldParams(**load_preset_file(path)) == preset(name)
    assert preset("sparse").density < preset("default").density
    assert preset("repetitive").repetition == 1.0
    cfg = parse_synthetic_params("straight", {"preset": str(PRESET_DIR / "sparse.yaml"),
                                              "seed": "4"})
    assert cfg.world_params() == preset("sparse", seed=4)


def test_depth_range_options() -> None:
    cfg = parse_synthetic_params("lemniscate", {"min_distance": "4", "max_distance": "150"})
    wp = cfg.world_params()
    assert (wp.min_distance, wp.max_distance) == (4.0, 150.0)
    assert wp.backdrop_radius >= 190.0  # the horizon ring moves out beyond the objects
    with pytest.raises(SequenceError, match="out of range"):
        parse_synthetic_params("lemniscate", {"min_distance": "30", "max_distance": "20"}
                               ).world_params()


def test_bad_preset_file(tmp_path: Path) -> None:
    bad = tmp_path / "p.yaml"
    bad.write_text("density: 1\nfoo: 2\n")
    with pytest.raises(SequenceError, match="foo"):
        load_preset_file(bad)


def test_motion_blur_option() -> None:
    opts = {"duration": "0.1", "speed": "3", "noise": "0", "density": "0", "distance": "4"}
    sharp = open_synthetic("straight", opts)
    blur = open_synthetic("straight", {**opts, "blur": "1"})
    a, b = sharp.frame(1).left.astype(float), blur.frame(1).left.astype(float)
    # Blur lowers high-frequency energy (horizontal-gradient magnitude in the lower half).
    ga = np.abs(np.diff(a[300:], axis=0)).mean()
    gb = np.abs(np.diff(b[300:], axis=0)).mean()
    assert gb < 0.95 * ga


def _roundtrip(seq_uri_params: dict[str, str], tmp_path: Path, fmt: str) -> None:
    writers = pytest.importorskip("vslam.io.writers")
    from vslam.io import open_sequence

    src = open_synthetic("lemniscate", seq_uri_params)
    if fmt == "euroc":
        writers.write_euroc(src, tmp_path / "eu")
        uri = f"euroc:{tmp_path / 'eu'}"
    else:
        target = tmp_path / ("x.bag" if fmt == "rosbag1" else "x2")
        writers.write_rosbag(src, target, fmt)
        uri = f"bag:{target}"
    with open_sequence(uri) as back:
        assert len(back) == len(src)
        cam_a, cam_b = src.camera, back.camera
        for attr in ("fx", "fy", "cx", "cy", "baseline", "width", "height"):
            assert getattr(cam_b, attr) == pytest.approx(getattr(cam_a, attr), abs=1e-9)
        for fa, fb in zip(src, back, strict=True):
            assert fb.timestamp == pytest.approx(fa.timestamp, abs=1e-9)
            np.testing.assert_array_equal(fa.left, fb.left)
            np.testing.assert_array_equal(fa.right, fb.right)
        gt_a, gt_b = src.ground_truth, back.ground_truth
        assert gt_a is not None and gt_b is not None
        np.testing.assert_allclose(gt_b.positions, gt_a.positions, atol=1e-6)
        dots = np.abs(np.einsum("ij,ij->i", gt_b.quaternions, gt_a.quaternions))
        np.testing.assert_allclose(dots, 1.0, atol=1e-6)


@pytest.mark.parametrize("fmt", ["euroc", "rosbag1", "rosbag2"])
def test_round_trip_through_files(tmp_path: Path, fmt: str) -> None:
    _roundtrip({"duration": "0.2", "seed": "0"}, tmp_path, fmt)
