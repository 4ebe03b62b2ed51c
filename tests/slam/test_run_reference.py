"""``run_slam(reference="ins")`` on a sequence without an INS is refused before any frame is
tracked (not after a whole run)."""

from __future__ import annotations

from pathlib import Path

import pytest

import vslam.slam.run as run_mod
from vslam.errors import SettingsError
from vslam.io import open_sequence
from vslam.slam.settings import Settings


def test_reference_ins_without_ins_is_refused_before_tracking(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seq = open_sequence("synthetic:straight?distance=0.5&width=160&height=120")
    seq.ins = None  # a sequence without an INS channel (as a KITTI folder or a bare bag)

    def no_slam(*_a: object, **_k: object) -> None:
        raise AssertionError("a Slam was built: the refusal came after tracking started")

    monkeypatch.setattr(run_mod, "Slam", no_slam)
    with pytest.raises(SettingsError, match="--reference ins but the sequence has no INS"):
        run_mod.run_slam(seq, Settings(), tmp_path / "out", progress=False, reference="ins")
    with pytest.raises(SettingsError, match="expected auto, ins or truth"):
        run_mod.run_slam(seq, Settings(), tmp_path / "out2", progress=False, reference="gps")
