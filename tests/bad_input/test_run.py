"""Bad-input corpus of ``vslam run`` (and ``closed-loop``'s ``--settings``), issue 13 part B.

Every case must end in one ``vslam: error: ...`` line naming the file or key and what was
expected, exit code 2, no traceback and no numpy RuntimeWarning (``tests/support/bad_input.py``):
damaged images under ``--strict`` (copies of the shared KITTI clip and EuRoC span, damaged
frame only, the rest symlinked), settings files that are not ORB-SLAM3 settings, ``--out`` on
a file. The helpers also build the damaged copies the positive tests in ``tests/cli/test_run.py``
use.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SHARED_DATA
from tests.support.bad_input import Case, check_case
from tests.support.bag_ins import write_ins_bag

SHARED_OR_NONE = SHARED_DATA if SHARED_DATA.is_dir() else None

#: Frame indices damaged in the copies (early, so a --strict run stops after a few frames).
KITTI_BAD, EUROC_BAD = 2, 2


def kitti_copy(tmp: Path, damage: dict[str, int], shared: Path = SHARED_DATA) -> Path:
    """``tmp/kitti`` = the shared KITTI clip with files ``image_X/NNNNNN.png`` cut to the
    given byte counts (0 = empty); everything else is a symlink. Returns the root."""
    src = shared / "kitti_clip"
    root = tmp / "kitti"
    seq = root / "sequences" / "90"
    (root / "poses").mkdir(parents=True, exist_ok=True)
    (root / "poses" / "90.txt").symlink_to(src / "poses" / "90.txt")
    for name in ("calib.txt", "times.txt"):
        (seq / name).parent.mkdir(parents=True, exist_ok=True)
        (seq / name).symlink_to(src / "sequences" / "90" / name)
    for cam in ("image_0", "image_1"):
        (seq / cam).mkdir()
        for f in sorted((src / "sequences" / "90" / cam).iterdir()):
            rel = f"{cam}/{f.name}"
            if rel in damage:
                (seq / rel).write_bytes(f.read_bytes()[: damage[rel]])
            else:
                (seq / rel).symlink_to(f)
    return root


def euroc_names(shared: Path = SHARED_DATA) -> list[str]:
    """File names of cam0's frames in the shared EuRoC span, in data.csv order."""
    csv = shared / "euroc_v101_start" / "mav0" / "cam0" / "data.csv"
    return [ln.split(",")[1].strip() for ln in csv.read_text().splitlines()
            if ln.strip() and not ln.startswith("#")]


def euroc_copy(tmp: Path, damage: dict[str, int], shared: Path = SHARED_DATA) -> Path:
    """``tmp/euroc`` = the shared EuRoC span with files ``camX/NAME`` cut to the given byte
    counts (0 = empty); everything else is a symlink. Returns the folder holding mav0."""
    src = shared / "euroc_v101_start" / "mav0"
    root = tmp / "euroc"
    for cam in ("cam0", "cam1"):
        d = root / "mav0" / cam
        (d / "data").mkdir(parents=True)
        for name in ("data.csv", "sensor.yaml"):
            (d / name).symlink_to(src / cam / name)
        for f in sorted((src / cam / "data").iterdir()):
            rel = f"{cam}/{f.name}"
            if rel in damage:
                (d / "data" / f.name).write_bytes(f.read_bytes()[: damage[rel]])
            else:
                (d / "data" / f.name).symlink_to(f)
    return root


def _kitti_setup(damage: dict[str, int]) -> Callable[[Path], None]:
    def setup(tmp: Path) -> None:
        kitti_copy(tmp, damage)
    return setup


def _euroc_setup(cam: str, size: int) -> Callable[[Path], None]:
    def setup(tmp: Path) -> None:
        euroc_copy(tmp, {f"{cam}/{euroc_names()[EUROC_BAD]}": size})
    return setup


# ORB-SLAM3's legacy Stereo-Inertial EuRoC.yaml, shortened, with its one defect: the first row
# of the IMU matrix Tbc lacks a comma (OpenCV 4.x+ refuses the file). Calibration values are
# ASL's EuRoC ones.
STEREO_INERTIAL_LEGACY = """%YAML:1.0

# Camera Parameters
Camera.type: "PinHole"
Camera.fx: 435.2046959714599
Camera.fy: 435.2046959714599
Camera.cx: 367.4517211914062
Camera.cy: 252.2008514404297
Camera.k1: 0.0
Camera.k2: 0.0
Camera.p1: 0.0
Camera.p2: 0.0
Camera.width: 752
Camera.height: 480
Camera.fps: 20.0
Camera.bf: 47.90639384423901
Camera.RGB: 1
ThDepth: 35.0

# Transformation from camera 0 to body-frame (imu)
Tbc: !!opencv-matrix
   rows: 4
   cols: 4
   dt: f
   data: [1.0, 0.0, 0.0, 0.0
          0.0,-1.0, 0.0, 0.0,
          0.0, 0.0,-1.0, 0.0,
          0.0, 0.0, 0.0, 1.0]

# IMU noise
IMU.NoiseGyro: 1.7e-04 # 1.6968e-04
IMU.NoiseAcc: 2.0e-03 # 2.0000e-3
IMU.GyroWalk: 1.9393e-05
IMU.AccWalk: 3.e-03 # 3.0000e-3
IMU.Frequency: 200

ORBextractor.nFeatures: 1200
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
Viewer.KeyFrameSize: 0.05
Viewer.PointSize:2
"""


def _settings_files(tmp: Path) -> None:
    """Settings files that are not (usable) ORB-SLAM3 settings, and a plain file for --out."""
    files = {
        "foo.yaml": "foo: bar\n",
        "viewer_only.yaml": "%YAML:1.0\nViewer.KeyFrameSize: 0.05\nViewer.PointSize: 2\n",
        "typo.yaml": "%YAML:1.0\nORBextractor.nFeature: 500\nStereo.ThDepth: 40\n",
        "imu.yaml": "%YAML:1.0\nORBextractor.nFeatures: 1500\nIMU.NoiseGyro: 1.7e-04\n"
                    "IMU.Frequency: 200\n",
        "unparsable.yaml": "%YAML:1.0\nORBextractor.nFeatures: 1500\nStereo.ThDepth: [40, 50\n",
        "tab.yaml": "%YAML:1.0\nORBextractor.nFeatures: 1500\t\n",
        "stereo_inertial.yaml": STEREO_INERTIAL_LEGACY,
        "empty.yaml": "",
        "list.yaml": "- ORBextractor.nFeatures\n- 1500\n",
        "matrix_value.yaml": "%YAML:1.0\nORBextractor.nFeatures: [1000, 2000]\n",
        "no_bf.yaml": "%YAML:1.0\nCamera.fx: 718.856\nCamera.fy: 718.856\nCamera.cx: 607.19\n"
                      "Camera.cy: 185.21\nCamera.width: 1241\nCamera.height: 376\n",
        "out_file.txt": "not a folder\n",
    }
    for name, text in files.items():
        (tmp / name).write_text(text)
    rng = np.random.default_rng(1)
    (tmp / "binary.yaml").write_bytes(b"\x89PNG\r\n\x1a\n" + rng.bytes(500))


def _run(name: str, argv: str, *expect: str) -> Case:
    """A ``vslam run synthetic:lemniscate ARGV`` case over the settings files (fails before
    any frame is tracked)."""
    return Case(name=name, argv=["run", "synthetic:lemniscate", "--quiet", *argv.split()],
                expect=expect, setup=_settings_files, tags=("run",))


def _ins_bag(**kw: object) -> Callable[[Path], None]:
    """Setup writing the tiny INS bag ``{tmp}/b`` (``tests/support/bag_ins.write_ins_bag``)."""
    def setup(tmp: Path) -> None:
        write_ins_bag(tmp / "b", **kw)  # type: ignore[arg-type]
    return setup


OUT = "--out {tmp}/o"

#: A small image size of the built-in world: the map files below are built for this camera.
SMALL = "speed=1&rate=10&width=320&height=240"
SMALL_RUN = ["run", f"synthetic:lemniscate?laps=0.01&{SMALL}", "--out", "{tmp}/o", "--quiet"]


@functools.cache
def small_map_bytes() -> bytes:
    """A real map file (12 frames of the built-in world at 320x240, default settings)."""
    import tempfile

    from vslam.io import open_sequence
    from vslam.slam.settings import Settings
    from vslam.slam.system import Slam

    with open_sequence(f"synthetic:lemniscate?laps=0.02&{SMALL}") as seq:
        slam = Slam(Settings(deterministic=True), seq.camera)
        for frame in seq:
            slam.track(frame)
        slam.close()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.vmap"
        slam.save_map(path)
        return path.read_bytes()


def _map_file(name: str, cut: float | None = None) -> Callable[[Path], None]:
    """Setup writing ``{tmp}/NAME``: the small map, or its first ``cut`` fraction of bytes."""
    def setup(tmp: Path) -> None:
        data = small_map_bytes()
        (tmp / name).write_bytes(data if cut is None else data[: int(len(data) * cut)])
    return setup


def _foreign_files(tmp: Path) -> None:
    """``{tmp}/other.npz`` (a numpy archive, not a map) and ``{tmp}/notes.vmap`` (text)."""
    np.savez(tmp / "other.npz", a=np.arange(3), header=np.zeros(2))
    (tmp / "notes.vmap").write_text("map of the site, v2\n")
KITTI_ARGS = ["run", "kitti:{tmp}/kitti#90", "--out", "{tmp}/o", "--strict", "--quiet",
              "--no-local-ba", "--no-loop-closure"]
EUROC_ARGS = ["run", "euroc:{tmp}/euroc", "--out", "{tmp}/o", "--strict", "--quiet",
              "--no-local-ba", "--no-loop-closure"]

CASES: list[Case] = [
    # damaged images are skipped with a warning; --strict makes the first one the error
    Case("kitti_left_png_cut_to_300_bytes_strict", KITTI_ARGS,
         (f"image_0/{KITTI_BAD:06d}.png", "truncated PNG", "--strict"),
         setup=_kitti_setup({f"image_0/{KITTI_BAD:06d}.png": 300}), needs_shared=True,
         tags=("run", "images")),
    Case("kitti_right_png_empty_strict", KITTI_ARGS,
         (f"image_1/{KITTI_BAD:06d}.png", "empty file (0 bytes)"),
         setup=_kitti_setup({f"image_1/{KITTI_BAD:06d}.png": 0}), needs_shared=True,
         tags=("run", "images")),
    Case("euroc_cam0_png_cut_to_200_bytes_strict", EUROC_ARGS,
         ("cam0/data/", "truncated PNG", f"frame {EUROC_BAD}"),
         setup=_euroc_setup("cam0", 200), needs_shared=True, tags=("run", "images")),
    Case("euroc_cam1_png_empty_strict", EUROC_ARGS,
         ("cam1/data/", "empty file (0 bytes)"),
         setup=_euroc_setup("cam1", 0), needs_shared=True, tags=("run", "images")),
    # --out
    _run("out_is_an_existing_file", "--out {tmp}/out_file.txt", "out_file.txt",
         "not a folder"),
    # settings files
    _run("settings_not_orbslam3_keys", f"{OUT} --settings {{tmp}}/foo.yaml", "foo.yaml",
         "none of the keys a stereo run reads", "found foo"),
    _run("settings_viewer_keys_only", f"{OUT} --settings {{tmp}}/viewer_only.yaml",
         "viewer_only.yaml", "none of the keys a stereo run reads"),
    _run("settings_typo_strict", f"{OUT} --strict --settings {{tmp}}/typo.yaml", "typo.yaml",
         "ORBextractor.nFeature (did you mean ORBextractor.nFeatures?)"),
    _run("settings_imu_keys_strict", f"{OUT} --strict --settings {{tmp}}/imu.yaml",
         "imu.yaml", "IMU.Frequency, IMU.NoiseGyro", "does not implement"),
    _run("settings_unparsable_yaml", f"{OUT} --settings {{tmp}}/unparsable.yaml",
         "unparsable.yaml:3", "in Stereo.ThDepth", "Missing , between the elements"),
    _run("settings_tab_after_value", f"{OUT} --settings {{tmp}}/tab.yaml", "tab.yaml:2",
         "Tabs are prohibited"),
    _run("settings_stereo_inertial_legacy_strict",
         f"{OUT} --strict --settings {{tmp}}/stereo_inertial.yaml", "stereo_inertial.yaml",
         "in Tbc", "Missing , between the elements"),
    _run("settings_empty_file", f"{OUT} --settings {{tmp}}/empty.yaml", "empty.yaml",
         "empty file", "%YAML:1.0"),
    _run("settings_binary_file", f"{OUT} --settings {{tmp}}/binary.yaml", "binary.yaml",
         "not a text file"),
    _run("settings_yaml_list", f"{OUT} --settings {{tmp}}/list.yaml", "list.yaml",
         "expected a mapping"),
    _run("settings_matrix_for_a_number", f"{OUT} --settings {{tmp}}/matrix_value.yaml",
         "matrix_value.yaml", "ORBextractor.nFeatures must be a number"),
    _run("settings_camera_without_bf", f"{OUT} --settings {{tmp}}/no_bf.yaml", "no_bf.yaml",
         "missing Camera.bf"),
    _run("settings_folder", f"{OUT} --settings {{tmp}}", "settings file not found"),
    # --realtime-speed: a replay speed is a finite multiple of the camera rate > 0
    _run("realtime_speed_zero", f"{OUT} --realtime --realtime-speed 0", "--realtime-speed",
         "expected a finite number > 0", "got 0.0"),
    _run("realtime_speed_negative", f"{OUT} --realtime --realtime-speed -1", "--realtime-speed",
         "expected a finite number > 0", "got -1.0"),
    _run("realtime_speed_nan", f"{OUT} --realtime --realtime-speed nan", "--realtime-speed",
         "expected a finite number > 0", "got nan"),
    _run("realtime_speed_inf", f"{OUT} --realtime --realtime-speed inf", "--realtime-speed",
         "expected a finite number > 0", "got inf"),
    _run("realtime_speed_without_realtime", f"{OUT} --realtime-speed 2", "--realtime-speed 2",
         "only with --realtime"),
    Case("sweep_realtime_speed_nan",
         ["sweep", "synthetic:lemniscate", "--realtime", "--realtime-speed", "nan", "--out",
          "{tmp}/s"], ("--realtime-speed", "expected a finite number > 0"), tags=("sweep",)),
    Case("sweep_realtime_with_optuna",
         ["sweep", "synthetic:lemniscate", "--realtime", "--search", "optuna", "--out",
          "{tmp}/s"], ("--realtime", "not available with --search optuna"), tags=("sweep",)),
    # the INS of a bag (issue 14 item 5): which topic, and a fix that is one
    Case("bag_two_navsatfix_topics", ["run", "bag:{tmp}/b", "--out", "{tmp}/o", "--quiet"],
         ("2 NavSatFix topics", "/gps_a/fix, /gps_b/fix", "give ins=TOPIC"),
         setup=_ins_bag(fixes=("/gps_a/fix", "/gps_b/fix")),
         tags=("run", "bag")),
    Case("bag_navsatfix_without_fix", ["run", "bag:{tmp}/b", "--out", "{tmp}/o", "--quiet"],
         ("/ins/fix", "no NavSatFix message has a fix", "STATUS_NO_FIX"),
         setup=_ins_bag(status=-1), tags=("run", "bag")),
    Case("bag_ins_topic_not_navsatfix",
         ["run", "bag:{tmp}/b?ins=/cam0/image_raw", "--out", "{tmp}/o", "--quiet"],
         ("ins=/cam0/image_raw", "expected a NavSatFix topic", "NavSatFix topics: /ins/fix"),
         setup=_ins_bag(), tags=("run", "bag")),
    Case("bag_without_ins_reference_ins",
         ["run", "bag:{tmp}/b", "--out", "{tmp}/o", "--quiet", "--reference", "ins"],
         ("--reference ins", "no INS channel"),
         setup=_ins_bag(fixes=(), imus=()),
         tags=("run", "bag")),
    # map files (issue 16 item 3): refused before the first frame, naming file and field
    Case("map_file_truncated", [*SMALL_RUN, "--load-map", "{tmp}/cut.vmap"],
         ("cut.vmap", "expected"), setup=_map_file("cut.vmap", 0.5), tags=("run", "map")),
    Case("map_file_foreign_npz", [*SMALL_RUN, "--load-map", "{tmp}/other.npz"],
         ("other.npz", "header"), setup=_foreign_files, tags=("run", "map")),
    Case("map_file_text", [*SMALL_RUN, "--load-map", "{tmp}/notes.vmap"],
         ("notes.vmap",), setup=_foreign_files, tags=("run", "map")),
    Case("map_file_missing", [*SMALL_RUN, "--load-map", "{tmp}/none.vmap"],
         ("none.vmap", "map file not found"), tags=("run", "map")),
    Case("map_for_another_camera",
         ["run", "synthetic:lemniscate?laps=0.01&width=480&height=320", "--out", "{tmp}/o",
          "--quiet", "--load-map", "{tmp}/m.vmap"],
         ("m.vmap", "camera"), setup=_map_file("m.vmap"), tags=("run", "map")),
    Case("map_for_other_settings",
         [*SMALL_RUN, "--load-map", "{tmp}/m.vmap", "--set", "ORBextractor.nFeatures=1500"],
         ("m.vmap", "settings_hash", "ORBextractor.nFeatures (map 1000, this run 1500)"),
         setup=_map_file("m.vmap"), tags=("run", "map")),
    Case("localization_only_without_load_map", [*SMALL_RUN, "--localization-only"],
         ("--localization-only", "needs --load-map"), tags=("run", "map")),
    Case("save_map_on_a_folder", [*SMALL_RUN, "--save-map", "{tmp}"],
         ("--save-map expects a file path",), tags=("run", "map")),
    # closed-loop reads --settings through the same loader
    Case("closed_loop_unparsable_settings",
         ["closed-loop", "--settings", "{tmp}/unparsable.yaml", "--out", "{tmp}/cl"],
         ("unparsable.yaml:3", "Missing , between the elements"), setup=_settings_files,
         tags=("closed-loop",)),
    Case("closed_loop_not_orbslam3_settings",
         ["closed-loop", "--settings", "{tmp}/foo.yaml", "--out", "{tmp}/cl"],
         ("foo.yaml", "none of the keys a stereo run reads"), setup=_settings_files,
         tags=("closed-loop",)),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_bad_input(case: Case, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    check_case(case, tmp_path, SHARED_OR_NONE, capsys)
