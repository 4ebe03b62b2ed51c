"""``vslam.io.synthetic.export``: ``synth`` renders a synthetic sequence to an EuRoC folder or a
robot bag, plus TUM trajectories and ``synthetic.json``.

Truth: the synthetic sequence opened independently (its frames, given camera, exact ground
truth and INS); the files are read back with the workbench's readers *and* checked by hand
(EuRoC ``data.csv`` rows, 17-column ground-truth rows with w-first quaternions, 8-number TUM
lines, PNG pixels decoded by OpenCV). Sequences are 7 frames of 64×48 px in a bare world.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vslam.errors import SequenceError
from vslam.io import open_sequence
from vslam.io.synthetic import SynthOptions, open_synthetic, synth
from vslam.io.synthetic.export import FORMATS, synth_target
from vslam.trajectory import Trajectory

TINY_WORLD = ("density: 0\nfar_structures: 0\nground_texel: 0.05\nmax_distance: 5.0\n"
              "backdrop_radius: 65.0\n")


@pytest.fixture(scope="module")
def params(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """URI options of the tiny sequence: 0.3 s of straight path (7 frames), INS at 40 Hz
    (13 samples), a 0.3 % long given baseline, a bare coarse world from a preset file."""
    world = tmp_path_factory.mktemp("preset") / "tiny.yaml"
    world.write_text(TINY_WORLD)
    return {"distance": "1", "duration": "0.3", "width": "64", "height": "48",
            "ins_rate": "40", "calib_baseline_scale": "1.003", "preset": str(world)}


@pytest.fixture(scope="module")
def euroc(params: dict[str, str], tmp_path_factory: pytest.TempPathFactory
          ) -> tuple[Path, Path, int]:
    """synth(..., euroc): (out folder, returned path, on_frame calls)."""
    out = tmp_path_factory.mktemp("synth") / "run"
    calls = []
    written = synth("straight", out, params, on_frame=lambda: calls.append(1))
    return out, written, len(calls)


def _tum(path: Path) -> np.ndarray:
    """Rows of a TUM file, checked by hand: 8 numbers per non-comment line."""
    rows = []
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        vals = line.split()
        assert len(vals) == 8, line
        rows.append([float(v) for v in vals])
    return np.array(rows)


def _assert_traj_rows(rows: np.ndarray, traj: Trajectory) -> None:
    """TUM rows t x y z qx qy qz qw equal the trajectory (quaternion up to sign)."""
    np.testing.assert_allclose(rows[:, 0], traj.timestamps, atol=1e-9)
    np.testing.assert_allclose(rows[:, 1:4], traj.positions, atol=1e-9)
    dots = np.abs(np.einsum("ij,ij->i", rows[:, 4:8], traj.quaternions))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)


def test_options_refuse_what_a_format_cannot_hold() -> None:
    """Unknown formats, image compression for EuRoC, and a compression mode without zstd are
    SequenceErrors naming the option."""
    with pytest.raises(SequenceError, match="--format 'kitti'"):
        SynthOptions(fmt="kitti")
    with pytest.raises(SequenceError, match="only for bag formats"):
        SynthOptions(fmt="euroc", image_format="png")
    with pytest.raises(SequenceError, match="only for bag formats"):
        SynthOptions(fmt="euroc", compression="zstd")
    for comp in ("none", "bz2", "lz4"):
        with pytest.raises(SequenceError, match="only with --compression zstd"):
            SynthOptions(fmt="rosbag1", compression=comp, compression_mode="file")
    assert FORMATS == ("euroc", "rosbag1", "rosbag2", "mcap")


@pytest.mark.parametrize(("fmt", "given", "mode"), [
    ("mcap", None, "storage"), ("rosbag2", None, "message"), ("rosbag1", None, "message"),
    ("mcap", "file", "file"), ("rosbag2", "file", "file")])
def test_compression_mode_defaults_to_mcap_chunks_else_per_message(
        fmt: str, given: str | None, mode: str) -> None:
    """The effective mode: as given, else MCAP's own chunk compression for mcap (as
    ``ros2 bag record`` does) and per message otherwise."""
    comp = "zstd" if given else "none"
    assert SynthOptions(fmt=fmt, compression=comp, compression_mode=given).mode == mode


def test_targets_per_format(tmp_path: Path) -> None:
    """EuRoC writes into out itself (holding mav0), rosbag1 out/NAME.bag, ROS 2 formats the
    folder out/NAME; dashes in the name become underscores."""
    assert synth_target("square-loop", tmp_path, "euroc") == tmp_path
    assert synth_target("square-loop", tmp_path, "rosbag1") == tmp_path / "square_loop.bag"
    assert synth_target("square-loop", tmp_path, "rosbag2") == tmp_path / "square_loop"
    assert synth_target("lemniscate", tmp_path, "mcap") == tmp_path / "lemniscate"


def test_euroc_folder_reads_back_as_the_sequence(params: dict[str, str],
                                                 euroc: tuple[Path, Path, int]) -> None:
    """The EuRoC folder, opened with the workbench's reader, has the sequence's frames
    (pixel-exact), stamps, given camera and ground truth; synth returned the folder and
    called on_frame once per frame."""
    out, written, calls = euroc
    src = open_synthetic("straight", params)
    assert written == out and calls == len(src) == 7
    with open_sequence(f"euroc:{out}") as back:
        assert len(back) == len(src)
        for attr in ("fx", "fy", "cx", "cy", "baseline", "width", "height"):
            assert getattr(back.camera, attr) == pytest.approx(getattr(src.camera, attr),
                                                               rel=1e-12)
        for a, b in zip(src, back, strict=True):
            assert b.timestamp == pytest.approx(a.timestamp, abs=1e-9)
            np.testing.assert_array_equal(a.left, b.left)
            np.testing.assert_array_equal(a.right, b.right)
        gt = back.ground_truth
    assert gt is not None and src.ground_truth is not None
    np.testing.assert_allclose(gt.positions, src.ground_truth.positions, atol=1e-12)


def test_euroc_files_by_hand(params: dict[str, str], euroc: tuple[Path, Path, int]) -> None:
    """data.csv: the ASL header then one ``NS,NS.png`` row per frame at the frame time in
    integer ns (same rows for cam0 and cam1); each PNG decodes to the frame; the ground-truth
    CSV has 17 columns per row (ns, p, q as w x y z, 9 zeros)."""
    out, _, _ = euroc
    src = open_synthetic("straight", params)
    ns = [round(float(t) * 1e9) for t in src.timestamps()]
    for cam, side in (("cam0", "left"), ("cam1", "right")):
        lines = (out / "mav0" / cam / "data.csv").read_text().splitlines()
        assert lines[0] == "#timestamp [ns],filename"
        assert lines[1:] == [f"{n},{n}.png" for n in ns]
        for i in (0, len(ns) - 1):
            img = cv2.imread(str(out / "mav0" / cam / "data" / f"{ns[i]}.png"),
                             cv2.IMREAD_UNCHANGED)
            assert img.dtype == np.uint8 and img.shape == (48, 64)
            np.testing.assert_array_equal(img, getattr(src.frame(i), side))
    gt = src.ground_truth
    assert gt is not None
    rows = (out / "mav0" / "state_groundtruth_estimate0" / "data.csv").read_text().splitlines()
    assert rows[0].startswith("#timestamp [ns],p_RS_R_x [m]")
    vals = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    assert vals.shape == (7, 17)
    assert [int(v) for v in vals[:, 0]] == ns
    np.testing.assert_allclose(vals[:, 1:4], gt.positions, atol=1e-12)
    wxyz = gt.quaternions[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", vals[:, 4:8], wxyz)), 1.0,
                               atol=1e-12)
    assert not vals[:, 8:].any()


def test_tum_trajectories_are_the_ins_and_the_exact_truth(
        params: dict[str, str], euroc: tuple[Path, Path, int]) -> None:
    """ins_left_cam.tum holds the INS (13 samples at 40 Hz), ground_truth_left_cam.tum the
    exact left-camera poses at the frame times; 8 numbers per line."""
    out, _, _ = euroc
    src = open_synthetic("straight", params)
    assert src.ground_truth is not None
    ins = _tum(out / "ins_left_cam.tum")
    assert ins.shape == (13, 8)
    _assert_traj_rows(ins, src.ins)
    np.testing.assert_allclose(np.diff(ins[:, 0]), 1 / 40, atol=1e-9)
    _assert_traj_rows(_tum(out / "ground_truth_left_cam.tum"), src.ground_truth)


def test_synthetic_json_names_what_reproduces_the_sequence(
        params: dict[str, str], euroc: tuple[Path, Path, int]) -> None:
    """synthetic.json: the canonical URI (opening it gives the same frames), the format, the
    data path, the frame count, the given camera and the two TUM file names."""
    out, _, _ = euroc
    meta = json.loads((out / "synthetic.json").read_text())
    src = open_synthetic("straight", params)
    assert meta["uri"] == src.uri and meta["format"] == "euroc"
    assert meta["data"] == str(out) and meta["frames"] == 7
    c = src.camera
    assert meta["camera"] == {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy,
                              "baseline": c.baseline, "width": 64, "height": 48}
    assert (meta["ins"], meta["ground_truth"]) == ("ins_left_cam.tum",
                                                   "ground_truth_left_cam.tum")
    with open_sequence(meta["uri"]) as again:
        np.testing.assert_array_equal(next(iter(again)).left, src.frame(0).left)


def test_rosbag1_target_reads_back(params: dict[str, str], tmp_path: Path) -> None:
    """--format rosbag1 writes out/straight.bag (returned), which the workbench's bag reader
    opens with the sequence's frames and given camera; the TUM files and synthetic.json sit
    beside it naming the bag."""
    calls = []
    written = synth("straight", tmp_path, params, SynthOptions(fmt="rosbag1"),
                    on_frame=lambda: calls.append(1))
    assert written == tmp_path / "straight.bag" and written.is_file()
    assert len(calls) == 7
    src = open_synthetic("straight", params)
    with open_sequence(f"bag:{written}") as back:
        assert len(back) == 7 and back.camera == src.camera
        frames = list(back)
    np.testing.assert_array_equal(frames[-1].left, src.frame(6).left)
    np.testing.assert_array_equal(frames[0].right, src.frame(0).right)
    meta = json.loads((tmp_path / "synthetic.json").read_text())
    assert meta["format"] == "rosbag1" and meta["data"] == str(written)
    assert _tum(tmp_path / "ins_left_cam.tum").shape == (13, 8)


def test_refusals_leave_existing_data_alone(params: dict[str, str], tmp_path: Path,
                                            euroc: tuple[Path, Path, int]) -> None:
    """An out that is a file, an existing bag target and an existing mav0 are refused and
    left as they were; a compression the bag kind cannot take is refused before anything is
    created."""
    f = tmp_path / "file"
    f.write_text("keep")
    with pytest.raises(SequenceError, match="not a folder"):
        synth("straight", f, params)
    assert f.read_text() == "keep"
    bag = tmp_path / "straight.bag"
    bag.write_bytes(b"old bag")
    with pytest.raises(SequenceError, match="exists already"):
        synth("straight", tmp_path, params, SynthOptions(fmt="rosbag1"))
    assert bag.read_bytes() == b"old bag" and not (tmp_path / "synthetic.json").exists()
    out, _, _ = euroc
    before = (out / "mav0" / "cam0" / "data.csv").read_text()
    with pytest.raises(SequenceError, match="exists already"):
        synth("straight", out, params)
    assert (out / "mav0" / "cam0" / "data.csv").read_text() == before
    fresh = tmp_path / "never"
    with pytest.raises(SequenceError):
        synth("straight", fresh, params, SynthOptions(fmt="rosbag1", compression="zstd"))
    assert not fresh.exists()
