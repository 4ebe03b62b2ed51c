"""``vslam synth`` bag formats (issue 14 item 5): mcap/compression flags, their refusals, and
``vslam run bag:`` of a synthesised bag scoring like ``vslam run synthetic:`` against the INS."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.support.bad_input import run_cli
from vslam.cli.main import main
from vslam.io import open_sequence

TINY = ["--set", "duration=0.1", "--set", "width=64", "--set", "height=48", "--set",
        "density=0", "--set", "distance=4", "-q"]


def test_synth_mcap_compressed_jpeg(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--format mcap --compressed jpeg --compression zstd: a ROS 2 folder with one .mcap file
    compressed by MCAP itself (the default mode for mcap), CompressedImage topics, the INS;
    stdout is the bag path."""
    rc, out, _ = run_cli(["synth", "straight", "--out", str(tmp_path), "--format", "mcap",
                          "--compressed", "jpeg", "--compression", "zstd", *TINY], capsys)
    assert rc == 0
    bag = tmp_path / "straight"
    assert out.strip() == str(bag)
    assert sorted(p.suffix for p in bag.iterdir()) == [".mcap", ".yaml"]
    assert b"zstd" in next(bag.glob("*.mcap")).read_bytes()  # MCAP chunk compression
    assert "compression_mode: ''" in (bag / "metadata.yaml").read_text()
    meta = json.loads((tmp_path / "synthetic.json").read_text())
    assert meta["format"] == "mcap" and meta["frames"] == 3
    with open_sequence(f"bag:{bag}") as seq:
        assert seq.left_topic == "/cam0/image_raw/compressed" and len(seq) == 3
        types = dict((t, m) for t, m, _ in seq.topics)
        assert types[seq.left_topic] == "sensor_msgs/msg/CompressedImage"
        assert seq.ins is not None and len(seq.ins) == 3


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--format", "rosbag2", "--compression", "bz2"], "a rosbag2 bag takes one of none, zstd"),
        (["--format", "rosbag1", "--compression", "zstd"], "a rosbag1 bag takes one of"),
        (["--format", "rosbag2", "--compression", "zstd", "--compression-mode", "storage"],
         "only with MCAP storage"),
        (["--compressed"], "only for bag formats"),
        (["--compression", "lz4"], "only for bag formats"),
        (["--format", "mcap", "--compression-mode", "file"], "only with --compression zstd"),
        (["--format", "rosbag1", "--compression", "lz4", "--compression-mode", "file"],
         "only with --compression zstd"),
    ],
)
def test_synth_bag_option_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                 args: list[str], needle: str) -> None:
    """Compression that does not fit the format: one line, exit 2, nothing written."""
    rc, _, err = run_cli(["synth", "straight", "--out", str(tmp_path / "o"), *args, *TINY],
                         capsys)
    assert rc == 2
    line = err.strip()
    assert line.startswith("vslam: error:") and needle in line and "\n" not in line
    assert not (tmp_path / "o").exists()


def _figures(out: Path) -> dict[str, float | int | None]:
    s = json.loads((out / "run.json").read_text())
    keys = ("frames", "tracked_frames", "reference", "ape_odom_rmse", "ape_odom_rmse_truth",
            "ape_kf_rmse", "ape_kf_rmse_truth")
    return {k: s[k] for k in keys}


@pytest.mark.slow
def test_run_bag_scores_like_the_synthetic_uri(tmp_path: Path) -> None:
    """``vslam run bag:X`` against the bag's INS gives the table of ``vslam run synthetic:…``
    against its INS: APE within the run-to-run spread of two synthetic runs (+ 1 mm, the INS
    decode tolerance), same frame and tracked-frame counts, scored against the INS."""
    params = {"duration": "2", "width": "320", "height": "240"}
    sets = [a for k, v in params.items() for a in ("--set", f"{k}={v}")]
    assert main(["synth", "lemniscate", "--out", str(tmp_path / "s"), "--format", "rosbag1",
                 *sets, "-q"]) == 0
    uri = "synthetic:lemniscate?" + "&".join(f"{k}={v}" for k, v in params.items())
    bag_uri = f"bag:{tmp_path / 's' / 'lemniscate.bag'}"
    runs = {}
    for name, src in (("syn1", uri), ("syn2", uri), ("bag", bag_uri)):
        assert main(["run", src, "--out", str(tmp_path / name), "--seed", "1", "--quiet"]) == 0
        runs[name] = _figures(tmp_path / name)
    syn1, syn2, bag = runs["syn1"], runs["syn2"], runs["bag"]
    assert bag["reference"] == syn1["reference"] == "ins"
    assert bag["frames"] == syn1["frames"] == 41
    assert bag["tracked_frames"] == syn1["tracked_frames"]
    for key in ("ape_odom_rmse", "ape_odom_rmse_truth"):
        a, b, c = syn1[key], syn2[key], bag[key]
        assert isinstance(a, float) and isinstance(b, float) and isinstance(c, float)
        noise = abs(a - b)
        assert abs(c - a) <= noise + 1e-3, (key, a, b, c)
    assert syn1["ape_odom_rmse"] > 0.02  # against the INS: its 5 cm noise, not truth's mm
