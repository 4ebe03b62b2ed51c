"""Fuzz: ORB-SLAM3 settings files (``vslam.slam.settings.load_settings``): OpenCV-YAML text
with the SLAM keys and a camera block (legacy ``Camera.*``, v1 Rectified, v1 PinHole rig),
one value or line mutated, comments, BOM, damaged bytes.

Property: valid Settings or a VslamError, never another exception; a valid file reads back the
values written.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from hypothesis import event, given, settings
from hypothesis import strategies as st

from tests.support.fuzz import LogRecorder, call_reader, examples, fresh_dir
from vslam.errors import VslamError
from vslam.slam.settings import KEYS, Settings, load_settings

ODD_VALUES = [".nan", ".inf", "-.inf", "-1", "0", "1e400", "1.5", '"abc"', "abc", "[1, 2]",
              "{a: 1}", "", "~", "2147483648", "-99999999999", "0x1F", "1_000", "'12'",
              "!!opencv-matrix\n   rows: 1\n   cols: 1\n   dt: d\n   data: [1.0]",
              "!!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [1.0, 2.0]",
              "!!opencv-matrix\n   rows: 2\n   cols: 2\n   dt: q\n   data: [1, 2, 3, 4]"]
T_C1_C2 = ("!!opencv-matrix\n   rows: 4\n   cols: 4\n   dt: f\n   data: [1.0, 0.0, 0.0, {b},"
           " 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]")


def _num(v: float | int) -> str:
    """OpenCV YAML spelling of a number (reals keep a decimal point)."""
    return str(v) if isinstance(v, int) else repr(float(v))


@st.composite
def slam_values(draw: st.DrawFn) -> dict[str, int | float]:
    """In-range values for a few SLAM keys (minThFAST <= iniThFAST kept)."""
    out: dict[str, int | float] = {}
    for name in draw(st.lists(st.sampled_from(sorted(KEYS)), max_size=5, unique=True)):
        key = KEYS[name]
        if key.kind is int:
            out[name] = draw(st.integers(int(key.lo), int(key.hi)))
        else:
            out[name] = draw(st.floats(key.lo, key.hi))
    if out.get("Camera.fps", 0) > 0 and round(out["Camera.fps"]) < 1:
        out["Camera.fps"] = 0.0  # a rate rounding to a 0-frame window is refused (tested apart)
    ini = out.get("ORBextractor.iniThFAST", 20)
    if out.get("ORBextractor.minThFAST", 7) > ini:
        out["ORBextractor.minThFAST"] = ini
    return out


@st.composite
def camera_lines(draw: st.DrawFn) -> list[tuple[str, str]]:
    """A camera block: none, legacy rectified, v1 Rectified, or a v1 PinHole rig."""
    kind = draw(st.sampled_from(["none", "legacy", "rectified", "pinhole"]))
    f = draw(st.floats(100.0, 2000.0))
    w, h = draw(st.integers(64, 1280)), draw(st.integers(48, 960))
    b = draw(st.floats(0.05, 1.0))
    size = [("Camera.width", str(w)), ("Camera.height", str(h))]
    if kind == "legacy":
        return [("Camera.fx", _num(f)), ("Camera.fy", _num(f)), ("Camera.cx", _num(w / 2)),
                ("Camera.cy", _num(h / 2)), ("Camera.bf", _num(f * b)), *size]
    if kind == "rectified":
        return [("File.version", '"1.0"'), ("Camera.type", '"Rectified"'),
                ("Camera1.fx", _num(f)), ("Camera1.fy", _num(f)), ("Camera1.cx", _num(w / 2)),
                ("Camera1.cy", _num(h / 2)), ("Stereo.b", _num(b)), *size]
    if kind == "pinhole":
        cam = []
        for i in (1, 2):
            cam += [(f"Camera{i}.fx", _num(f)), (f"Camera{i}.fy", _num(f)),
                    (f"Camera{i}.cx", _num(w / 2)), (f"Camera{i}.cy", _num(h / 2)),
                    *((f"Camera{i}.{k}", "0.0") for k in ("k1", "k2", "p1", "p2"))]
        return [("File.version", '"1.0"'), ("Camera.type", '"PinHole"'), *cam,
                ("Stereo.T_c1_c2", T_C1_C2.format(b=_num(b))), *size]
    return []


@st.composite
def settings_file(draw: st.DrawFn) -> tuple[bytes, dict[str, int | float] | None, str]:
    """(bytes, SLAM values expected back or None when mutated, description)."""
    values = draw(slam_values())
    lines = [(k, _num(v)) for k, v in values.items()] + draw(camera_lines())
    lines = draw(st.permutations(lines))
    expect: dict[str, int | float] | None = values if lines else None
    mutation = draw(st.sampled_from(["none", "none", "value", "key", "dup", "indent",
                                     "truncate", "insert", "bytes", "no_header", "extra"]))
    desc = mutation
    if lines and mutation == "value":
        i = draw(st.integers(0, len(lines) - 1))
        lines[i] = (lines[i][0], draw(st.sampled_from(ODD_VALUES)))
        desc += f" {lines[i][0]}={lines[i][1]!r}"
        expect = None
    elif lines and mutation == "key":
        i = draw(st.integers(0, len(lines) - 1))
        lines[i] = (draw(st.sampled_from([lines[i][0] + "x", lines[i][0].lower(), "IMU.NoiseGyro",
                                          "Viewer.KeyFrameSize", "a b", "1abc", "-"])),
                    lines[i][1])
        desc += f" {lines[i][0]}"
        expect = None
    elif lines and mutation == "dup":
        lines.append(lines[draw(st.integers(0, len(lines) - 1))])
        expect = None
    elif mutation == "extra":
        lines.append((draw(st.text(min_size=1, max_size=10).filter(lambda s: ":" not in s)),
                      draw(st.sampled_from(ODD_VALUES))))
        expect = None
    head = draw(st.sampled_from(["", "# ORB-SLAM3 settings\n", "\ufeff"]))
    text = head + ("" if mutation == "no_header" else "%YAML:1.0\n---\n")
    indent = " " if mutation == "indent" else ""
    for k, v in lines:
        text += f"{indent}{k}: {v}\n"
        if draw(st.integers(0, 7)) == 0:
            text += "# a comment\n\n"
    data = text.encode("utf-8")
    if mutation == "truncate":
        data = data[: draw(st.integers(0, len(data)))]
        expect = None
    elif mutation == "insert":
        at = draw(st.integers(0, len(data)))
        data = data[:at] + draw(st.binary(min_size=1, max_size=6)) + data[at:]
        expect = None
    elif mutation == "bytes":
        data = draw(st.binary(max_size=80))
        expect = None
    elif mutation in ("indent", "no_header"):
        expect = None
    return data, expect, desc


def _check(value: Settings, expect: dict[str, int | float] | None, what: str) -> None:
    """Returned Settings pass their own validation; a valid file's values are the ones written."""
    assert isinstance(value, Settings), what
    Settings(**{f: getattr(value, f) for f in Settings.__slots__})  # re-validates
    if expect is not None:
        got = value.to_dict()
        for name, v in expect.items():
            assert math.isclose(got[name], v, rel_tol=1e-12), f"{name}: {got[name]} != {v}: {what}"


@settings(max_examples=examples("settings"))
@given(settings_file(), st.booleans())
def test_fuzz_load_settings(case: tuple[bytes, Any, str], strict: bool) -> None:
    """load_settings on one generated file: valid Settings (equal to what was written when
    nothing was mutated) or a VslamError."""
    data, expect, desc = case
    with fresh_dir() as d:
        path = d / "settings.yaml"
        path.write_bytes(data)
        what = f"{desc} strict={strict}: {data[:600]!r}"
        with LogRecorder():
            result = call_reader(lambda: load_settings(path, strict=strict), what)
    event(f"{desc.split()[0]} -> {'error' if isinstance(result, VslamError) else 'value'}")
    if expect is not None and expect:
        assert not isinstance(result, VslamError), f"valid file refused ({result}): {what}"
    if not isinstance(result, VslamError):
        _check(result, expect, what)


LEGACY = ("%YAML:1.0\n---\nCamera.fx: 500.0\nCamera.fy: 500.0\nCamera.cx: 320.0\n"
          "Camera.cy: 240.0\nCamera.bf: 50.0\nCamera.width: 640\nCamera.height: 480\n")
PINHOLE = ("%YAML:1.0\n---\nFile.version: \"1.0\"\nCamera.type: \"PinHole\"\n"
           + "".join(f"Camera{i}.{k}: {v}\n" for i in (1, 2)
                     for k, v in (("fx", "500.0"), ("fy", "500.0"), ("cx", "320.0"),
                                  ("cy", "240.0"), ("k1", "0.0"), ("k2", "0.0"), ("p1", "0.0"),
                                  ("p2", "0.0")))
           + "Stereo.T_c1_c2: " + T_C1_C2.format(b="0.1") + "\n"
           + "Camera.width: 640\nCamera.height: 480\n")


def _set(text: str, key: str, value: str) -> str:
    """``text`` with the value of top-level ``key`` replaced (matrices: up to the next key)."""
    lines = text.splitlines(keepends=True)
    i = next(i for i, ln in enumerate(lines) if ln.startswith(f"{key}:"))
    j = next((j for j in range(i + 1, len(lines)) if not lines[j].startswith(" ")), len(lines))
    return "".join([*lines[:i], f"{key}: {value}\n", *lines[j:]])


def test_regression_inputs_the_fuzzing_found(tmp_path: Path) -> None:
    """Inputs that once escaped as other exceptions (or read a list as 1.8e308) are one error;
    the unmutated files read (independent check of the two camera blocks)."""
    path = tmp_path / "s.yaml"
    for base in (LEGACY, PINHOLE):
        path.write_text(base)
        cam = load_settings(path).camera
        assert cam is not None and (cam.width, cam.height) == (640, 480)
    cases = [(LEGACY, "Camera.width", v) for v in (".nan", ".inf", "2147483648", "640.5")]
    cases += [(LEGACY, "Camera.fx", "0.0"), (LEGACY, "Camera.cx", "[1, 2]"),
              (LEGACY, "Camera.cy", "{a: 1}"), (PINHOLE, "Stereo.T_c1_c2", ".nan"),
              (PINHOLE, "Stereo.T_c1_c2", "[1, 2]"), (PINHOLE, "Camera1.k1", "[0, 0]")]
    for base, key, value in cases:
        path.write_text(_set(base, key, value))
        result = call_reader(lambda: load_settings(path), f"{key}: {value}")
        assert isinstance(result, VslamError), f"{key}: {value} accepted"
        assert key.split(".")[-1] in str(result) or "Camera" in str(result), str(result)
