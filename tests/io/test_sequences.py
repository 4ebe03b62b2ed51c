"""The open_sequence facade: URI parsing, auto-detection, delegation and error re-raising."""

from __future__ import annotations

import logging
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from vslam.camera import StereoCamera, StereoFrame
from vslam.errors import SequenceError
from vslam.io import base, sequences
from vslam.io.sequences import BaseSequence, detect_scheme, open_sequence, parse_uri
from vslam.sequence import StereoSequence


def test_parse_uri_parts() -> None:
    """Scheme, location, query and fragment are split as documented."""
    s = parse_uri("bag:/d/x.bag?left=/a/l&right=/a/r&tol=0.01")
    assert (s.scheme, s.location, s.fragment) == ("bag", "/d/x.bag", "")
    assert dict(s.params) == {"left": "/a/l", "right": "/a/r", "tol": "0.01"}
    k = parse_uri("kitti:/data/kitti#07")
    assert (k.scheme, k.location, k.fragment) == ("kitti", "/data/kitti", "07")
    y = parse_uri("synthetic:lemniscate?seed=3&laps=2")
    assert y.location == "lemniscate" and y.params["laps"] == "2"
    with pytest.raises(SequenceError, match="unknown sequence scheme 'foo'"):
        parse_uri("foo:bar")
    with pytest.raises(SequenceError, match="empty"):
        parse_uri("  ")


def test_detect_scheme_from_disk(tmp_path: Path) -> None:
    """mav0 → euroc, sequences/ → kitti, bag suffixes and metadata.yaml → bag."""
    (tmp_path / "e" / "mav0").mkdir(parents=True)
    (tmp_path / "k" / "sequences").mkdir(parents=True)
    (tmp_path / "b2").mkdir()
    (tmp_path / "b2" / "metadata.yaml").write_text("x")
    assert detect_scheme(tmp_path / "e") == "euroc"
    assert detect_scheme(tmp_path / "k") == "kitti"
    assert detect_scheme(tmp_path / "b2") == "bag"
    assert detect_scheme(Path("/x/y.mcap")) == "bag" and detect_scheme(Path("/x/y.db3")) == "bag"
    assert detect_scheme(tmp_path) is None
    assert parse_uri(f"{tmp_path / 'k'}#03").scheme == "kitti"
    assert parse_uri(f"{tmp_path / 'k'}#03").fragment == "03"
    assert parse_uri("/x/y.bag?left=/l").params == {"left": "/l"}


def test_synthetic_is_delegated(monkeypatch: pytest.MonkeyPatch) -> None:
    """synthetic:NAME?k=v calls vslam.io.synthetic.open_synthetic(NAME, {k: v})."""
    calls: list[tuple[str, dict[str, str]]] = []

    def fake(name: str, params: dict[str, str]) -> str:
        calls.append((name, params))
        return "opened"

    monkeypatch.setitem(sys.modules, "vslam.io.synthetic", SimpleNamespace(open_synthetic=fake))
    assert open_sequence("synthetic:square-loop?seed=4&fps=20") == "opened"
    assert calls == [("square-loop", {"seed": "4", "fps": "20"})]


def test_backend_errors_become_sequence_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    """An opener's OSError is re-raised as SequenceError naming the URI, cause kept."""

    class Broken:
        @classmethod
        def from_spec(cls, spec: object) -> None:
            raise OSError("disk on fire")

    monkeypatch.setitem(sequences._REGISTRY, "kitti", lambda: Broken)
    with pytest.raises(SequenceError, match=r"kitti:/x#1: cannot open: disk on fire") as info:
        open_sequence("kitti:/x#1")
    assert isinstance(info.value.__cause__, OSError)


class _Counting(BaseSequence):
    def __init__(self) -> None:
        super().__init__("count:", StereoCamera(1, 1, 0, 0, 1, 2, 2), None)

    def __len__(self) -> int:
        return 3

    def _frames(self) -> Iterator[StereoFrame]:
        img = np.zeros((2, 2), np.uint8)
        for i in range(3):
            if i == 1:
                self._skip("unreadable image")
                continue
            yield StereoFrame(float(i), img, img, i)


def test_base_sequence_counts_and_warns(caplog: pytest.LogCaptureFixture) -> None:
    """BaseSequence satisfies the protocol, counts skipped frames and warns once with counts."""
    seq = _Counting()
    assert isinstance(seq, StereoSequence)
    with caplog.at_level(logging.WARNING), seq:
        frames = list(seq)
    assert [f.index for f in frames] == [0, 2] and seq.skipped_frames == 1
    assert "skipped 1 frame(s) (1 unreadable image)" in caplog.text
    # the warning keeps the logger name it had before BaseSequence left vslam.io.sequences
    assert {r.name for r in caplog.records} == {"vslam.io.sequences"}
    assert np.array_equal(seq.timestamps(), [0.0, 2.0])


def test_base_sequence_lives_apart_from_the_facade() -> None:
    """The synthetic world subclasses BaseSequence without importing the ``open_sequence``
    facade that opens it (the former sequences <-> synthetic import circle); the facade
    re-exports the same class."""
    code = "import sys, vslam.io.synthetic; print('vslam.io.sequences' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == "False"
    assert sequences.BaseSequence is base.BaseSequence
    assert sequences.SkippedFrame is base.SkippedFrame


def test_decode_gray_image_says_why(tmp_path: Path) -> None:
    """Missing, empty, truncated PNG and JPEG, garbage: None with the reason; a complete file
    decodes to its pixels. A truncated JPEG would otherwise decode to a partly grey image."""
    import cv2

    from vslam.io.sequences import decode_gray_image

    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    png, jpg = tmp_path / "a.png", tmp_path / "a.jpg"
    cv2.imwrite(str(png), img)
    cv2.imwrite(str(jpg), img)
    got, why = decode_gray_image(png)
    assert why == "" and got is not None and np.array_equal(got, img)
    cases = {
        "missing.png": (None, "file missing"),
        "empty.png": (b"", "empty file (0 bytes)"),
        "cut.png": (png.read_bytes()[:-1], "truncated PNG"),
        "cut.jpg": (jpg.read_bytes()[: jpg.stat().st_size * 2 // 3], "truncated JPEG"),
        "junk.png": (b"GIF89a" + rng.bytes(200), "cannot be decoded"),
    }
    for name, (data, needle) in cases.items():
        if data is not None:
            (tmp_path / name).write_bytes(data)
        got, why = decode_gray_image(tmp_path / name)
        assert got is None and needle in why, (name, why)
    # OpenCV alone would hand back an image for the cut JPEG: the check is what refuses it
    assert cv2.imread(str(tmp_path / "cut.jpg"), cv2.IMREAD_UNCHANGED) is not None
