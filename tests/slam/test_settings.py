"""Settings: ORB-SLAM3 defaults, real ORB-SLAM3 stereo YAML files, overrides and their errors."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from vslam.errors import FormatError, InputFileError, SettingsError
from vslam.slam.settings import (
    Settings,
    apply_overrides,
    load_settings,
    settings_hash,
    valid_keys,
)

# EuRoC.yaml as ORB-SLAM3 ships it for stereo (legacy Camera.* + Camera.bf, ThDepth), with the
# rectification blocks that ORB-SLAM3 reads and we ignore. Values from ORB-SLAM3's file except
# nFeatures/iniThFAST/ThDepth, changed so the test sees they are read rather than defaulted.
EUROC_LEGACY = """%YAML:1.0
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
LEFT.height: 480
LEFT.width: 752
LEFT.D: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data:[-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0]
ORBextractor.nFeatures: 1200
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 12
ORBextractor.minThFAST: 7
Viewer.KeyFrameSize: 0.05
"""

# ORB-SLAM3 v1.0 settings format (Camera1.*, Stereo.*), rectified.
EUROC_V1 = """%YAML:1.0
File.version: "1.0"
Camera.type: "Rectified"
Camera1.fx: 435.2046959714599
Camera1.fy: 435.2046959714599
Camera1.cx: 367.4517211914062
Camera1.cy: 252.2008514404297
Stereo.b: 0.1100778
Camera.width: 752
Camera.height: 480
Camera.fps: 20
Stereo.ThDepth: 50.0
ORBextractor.nFeatures: 3000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
"""


def _write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_are_orbslam3_stereo_defaults() -> None:
    s = Settings()
    assert (s.n_features, s.scale_factor, s.n_levels) == (1000, 1.2, 8)
    assert (s.ini_th_fast, s.min_th_fast, s.th_depth) == (20, 7, 40.0)


def test_legacy_euroc_yaml_values_are_used(tmp_path: Path) -> None:
    s = load_settings(_write(tmp_path, EUROC_LEGACY))
    assert s.n_features == 1200 and s.ini_th_fast == 12 and s.min_th_fast == 7
    assert s.th_depth == 35.0 and s.fps == 20.0
    assert s.camera is not None
    assert s.camera.fx == pytest.approx(435.2046959714599)
    assert s.camera.cy == pytest.approx(252.2008514404297)
    assert s.camera.baseline == pytest.approx(47.90639384423901 / 435.2046959714599)
    assert (s.camera.width, s.camera.height) == (752, 480)
    # ThDepth × baseline is the close/far cutoff in metres
    assert s.depth_threshold(s.camera) == pytest.approx(35.0 * 0.110078, rel=1e-4)


def test_v1_yaml_values_are_used(tmp_path: Path) -> None:
    s = load_settings(_write(tmp_path, EUROC_V1))
    assert s.n_features == 3000 and s.th_depth == 50.0
    assert s.camera is not None and s.camera.baseline == pytest.approx(0.1100778)


def test_overrides_change_values_and_hash() -> None:
    base = Settings()
    s = apply_overrides(base, ["ORBextractor.nFeatures=2000", "ThDepth=50", "Stereo.ThDepth=45"])
    assert s.n_features == 2000 and s.th_depth == 45.0
    assert settings_hash(s) != settings_hash(base)
    assert settings_hash(apply_overrides(base, ["ORBextractor.nFeatures=1000"])) == settings_hash(
        base
    )


@pytest.mark.parametrize(
    ("item", "needle"),
    [
        ("ORBextractor.nFeaturez=10", "valid keys: Camera.fps"),
        ("ORBextractor.nFeatures=0", "out of range"),
        ("ORBextractor.nFeatures=12.5", "integer"),
        ("ORBextractor.scaleFactor=abc", "expects a number"),
        ("ORBextractor.minThFAST=30", "minThFAST (30) must be <="),
        ("nFeatures", "KEY=VALUE"),
    ],
)
def test_bad_overrides_are_rejected(item: str, needle: str) -> None:
    with pytest.raises(SettingsError, match=None) as info:
        apply_overrides(Settings(), [item])
    assert needle in str(info.value)


def test_valid_keys_lists_orbslam3_names() -> None:
    keys = valid_keys()
    for k in ("ORBextractor.nFeatures", "ORBextractor.iniThFAST", "Stereo.ThDepth"):
        assert k in keys


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(InputFileError):
        load_settings(tmp_path / "missing.yaml")
    text = EUROC_LEGACY.replace("ORBextractor.nLevels: 8", "ORBextractor.nLevels: 0")
    bad = _write(tmp_path, text)
    with pytest.raises(SettingsError, match="nLevels"):
        load_settings(bad)


def test_comment_line_before_yaml_directive_loads(tmp_path: Path) -> None:
    """ORB-SLAM-style dashed comment lines before %YAML:1.0 (and a UTF-8 BOM) load as usual."""
    dashes = "#" + "-" * 92 + "\n# my robot\n"
    s = load_settings(_write(tmp_path, dashes + EUROC_V1))
    assert s.n_features == 3000 and s.camera is not None
    assert s.camera.baseline == pytest.approx(0.1100778)
    bom = tmp_path / "bom.yaml"
    bom.write_bytes(b"\xef\xbb\xbf" + EUROC_V1.encode())
    assert load_settings(bom).th_depth == 50.0


def test_unknown_and_unused_keys_in_one_warning(tmp_path: Path,
                                                caplog: pytest.LogCaptureFixture) -> None:
    """A typo, a foreign key and IMU keys: one warning naming all of them (with the likely
    meant key); viewer keys pass; the value of the typo is not used; strict refuses."""
    text = EUROC_LEGACY + ("ORBextractor.nFeature: 500\nfoo: bar\nIMU.NoiseGyro: 1.7e-04\n"
                           "IMU.Frequency: 200\n")
    path = _write(tmp_path, text)
    with caplog.at_level(logging.WARNING, logger="vslam.slam.settings"):
        s = load_settings(path)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1, [r.getMessage() for r in warnings]
    msg = warnings[0].getMessage()
    assert "4 key(s) ignored" in msg
    assert "ORBextractor.nFeature (did you mean ORBextractor.nFeatures?)" in msg
    for name in ("foo", "IMU.Frequency", "IMU.NoiseGyro"):
        assert name in msg
    assert "Viewer" not in msg
    assert s.n_features == 1200  # the file's real nFeatures, not the typo's 500
    with pytest.raises(SettingsError, match=r"--strict refuses .*nFeature \(did you mean"):
        load_settings(path, strict=True)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="vslam.slam.settings"):
        load_settings(_write(tmp_path, EUROC_LEGACY, "clean.yaml"))
    assert not caplog.records  # ORB-SLAM3's own stereo file: nothing to warn about


def test_file_without_any_key_a_run_reads_is_refused(tmp_path: Path) -> None:
    """``foo: bar`` used to run silently with defaults."""
    with pytest.raises(SettingsError, match=r"none of the keys a stereo run reads.*found foo"):
        load_settings(_write(tmp_path, "foo: bar\n"))


def test_legacy_stereo_inertial_euroc_loads_without_its_broken_imu_matrix(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """ORB-SLAM3's legacy Stereo-Inertial EuRoC.yaml has a Tbc row without a comma, which
    OpenCV refuses: the stereo keys load, Tbc is named as malformed and left out."""
    from tests.bad_input.test_run import STEREO_INERTIAL_LEGACY

    path = _write(tmp_path, STEREO_INERTIAL_LEGACY)
    with caplog.at_level(logging.WARNING, logger="vslam.slam.settings"):
        s = load_settings(path)
    assert s.n_features == 1200 and s.th_depth == 35.0 and s.fps == 20.0
    assert s.camera is not None and s.camera.bf == pytest.approx(47.90639384423901)
    assert "malformed, left out: Tbc" in caplog.text and "IMU.NoiseGyro" in caplog.text
    with pytest.raises(FormatError, match=r"yaml:2\d: not valid OpenCV YAML \(in Tbc\)"):
        load_settings(path, strict=True)


@pytest.mark.shared
def test_v1_raw_camera_is_compared_after_rectification(tmp_path: Path,
                                                       shared_data: Path) -> None:
    """A v1 PinHole file written from the EuRoC span's own sensor.yaml files: the settings
    camera is the rectified one (fx ≈ 435, not Camera1.fx 458.654) and equals the sequence's,
    so no mismatch is reported; a 2 % focal error is."""
    import dataclasses

    import numpy as np

    from vslam.io.euroc import EurocSequence, read_euroc_rig
    from vslam.slam.run import camera_mismatch

    mav0 = shared_data / "euroc_v101_start" / "mav0"
    rig, _ = read_euroc_rig(mav0 / "cam0" / "sensor.yaml", mav0 / "cam1" / "sensor.yaml")
    t12 = np.linalg.inv(rig.T_c1_c0)
    lines = ["%YAML:1.0", 'File.version: "1.0"', 'Camera.type: "PinHole"',
             "Camera.width: 752", "Camera.height: 480"]
    for i, (k, d) in ((1, (rig.K0, rig.D0)), (2, (rig.K1, rig.D1))):
        vals = dict(zip(("fx", "fy", "cx", "cy"), (k[0, 0], k[1, 1], k[0, 2], k[1, 2]),
                        strict=True))
        vals.update(zip(("k1", "k2", "p1", "p2"), d[:4], strict=True))
        lines += [f"Camera{i}.{n}: {float(v)!r}" for n, v in vals.items()]
    data = ", ".join(repr(float(v)) for v in t12.ravel())
    lines += ["Stereo.T_c1_c2: !!opencv-matrix", "   rows: 4", "   cols: 4", "   dt: f",
              f"   data: [{data}]", "Stereo.ThDepth: 60.0"]
    s = load_settings(_write(tmp_path, "\n".join(lines) + "\n"))
    seq = EurocSequence(shared_data / "euroc_v101_start")
    assert s.camera is not None and abs(s.camera.fx - 458.654) > 10
    assert camera_mismatch(s.camera, seq.camera) == ""
    off = dataclasses.replace(s.camera, fx=s.camera.fx * 1.02)
    assert camera_mismatch(off, seq.camera).startswith("fx ")
