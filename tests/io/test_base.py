"""``vslam.io.base``: the skipped-frame record and the plumbing every sequence source shares.

Truth is hand-built: a tiny subclass whose drops are known, and the messages the docstrings
promise (``FILE: reason (frame N)``, one summary warning per iteration counting its drops).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Iterator

import numpy as np
import pytest

from vslam.camera import StereoCamera, StereoFrame
from vslam.io.base import BaseSequence, SkippedFrame
from vslam.trajectory import Trajectory

CAM = StereoCamera(10.0, 10.0, 1.5, 1.0, 0.2, 4, 3)


class _Dropping(BaseSequence):
    """Four recorded frames at 0.0, 0.1, 0.2, 0.3 s; the ones in ``drop`` are skipped while
    iterating (with ``warn=True``); ``open_drops`` frames are dropped at open time."""

    def __init__(self, drop: tuple[int, ...] = (), open_drops: int = 0,
                 ground_truth: Trajectory | None = None) -> None:
        super().__init__("drop:test", CAM, ground_truth)
        self.drop = drop
        self.closed = 0
        for k in range(open_drops):
            self._skip("bad stamp", f"row {k}", index=10 + k, file="times.txt")

    def __len__(self) -> int:
        return 4 - len(self.drop)

    def _frames(self) -> Iterator[StereoFrame]:
        img = np.zeros((3, 4), np.uint8)
        for i in range(4):
            if i in self.drop:
                self._skip("unreadable image", "truncated PNG", index=i, file=f"{i}.png",
                           warn=True)
                continue
            yield StereoFrame(0.1 * i, img, img, i)

    def close(self) -> None:
        self.closed += 1


def test_skipped_frame_describe_names_the_file_and_the_frame() -> None:
    """describe() is ``FILE: reason (frame N)``, falls back to ``frame N`` / ``frame`` when
    there is no file or no index (the three forms the docstring promises)."""
    assert SkippedFrame(3, "unreadable", "a.png").describe() == "a.png: unreadable (frame 3)"
    assert SkippedFrame(3, "unreadable").describe() == "frame 3: unreadable"
    assert SkippedFrame(None, "unreadable").describe() == "frame: unreadable"
    assert SkippedFrame(None, "unreadable", "a.png").describe() == "a.png: unreadable (frame)"


def test_skipped_frame_as_dict_is_json_ready_and_frozen() -> None:
    """as_dict() survives a JSON round trip with every field, and records are immutable
    (run.json copies them; a later change must not alter what was reported)."""
    rec = SkippedFrame(None, "gap", "left/7.png")
    assert json.loads(json.dumps(rec.as_dict())) == {"index": None, "reason": "gap",
                                                     "file": "left/7.png"}
    assert SkippedFrame(7, "gap").as_dict() == {"index": 7, "reason": "gap", "file": ""}
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.reason = "other"  # type: ignore[misc]


def test_skip_records_reason_detail_index_and_file() -> None:
    """_skip counts per reason (not per detail) and records ``reason: detail``, the index and
    the file as a string; without a detail the reason is recorded alone."""
    seq = _Dropping(open_drops=2)
    seq._skip("gap", index=None)
    assert seq.skipped_frames == 3
    assert seq.skip_reasons == {"bad stamp": 2, "gap": 1}
    assert seq.skipped == [SkippedFrame(10, "bad stamp: row 0", "times.txt"),
                           SkippedFrame(11, "bad stamp: row 1", "times.txt"),
                           SkippedFrame(None, "gap", "")]


def test_iteration_warns_at_each_drop_and_once_at_the_end(
        caplog: pytest.LogCaptureFixture) -> None:
    """warn=True logs each drop with its describe() text when it happens, then one summary
    with the count; the frames left are exactly the ones not dropped."""
    seq = _Dropping(drop=(1, 3))
    with caplog.at_level(logging.WARNING, logger="vslam.io.sequences"):
        frames = list(seq)
    assert [f.index for f in frames] == [0, 2]
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["drop:test: frame skipped: 1.png: unreadable image: truncated PNG (frame 1)",
                    "drop:test: frame skipped: 3.png: unreadable image: truncated PNG (frame 3)",
                    "drop:test: skipped 2 frame(s) (2 unreadable image)"]


def test_no_warning_when_nothing_is_dropped(caplog: pytest.LogCaptureFixture) -> None:
    """A clean iteration is silent, even after open-time drops (the reader summarises those
    itself): the end-of-iteration warning is only for drops during the iteration."""
    with caplog.at_level(logging.DEBUG, logger="vslam.io.sequences"):
        seq = _Dropping(open_drops=2)
        frames = list(seq)
    assert len(frames) == 4
    assert [r.levelno for r in caplog.records] == [logging.DEBUG, logging.DEBUG]
    assert "bad stamp (row 0)" in caplog.records[0].getMessage()


def test_each_iteration_reports_its_own_drops(caplog: pytest.LogCaptureFixture) -> None:
    """Iterating twice drops the same frame twice: both summaries say 1 frame; the running
    totals still count both."""
    seq = _Dropping(drop=(2,))
    with caplog.at_level(logging.WARNING, logger="vslam.io.sequences"):
        list(seq)
        list(seq)
    summaries = [r.getMessage() for r in caplog.records if "skipped 1 frame(s)" in r.getMessage()]
    assert len(summaries) == 2
    assert seq.skipped_frames == 2 and len(seq.skipped) == 2


def test_summary_breakdown_adds_up_to_its_count(caplog: pytest.LogCaptureFixture) -> None:
    """The per-reason breakdown in the summary must add up to the frame count it reports:
    with 2 open-time drops and 1 drop while iterating it says ``skipped 1 frame(s) (1
    unreadable image)``, not a breakdown that also lists the open-time ``bad stamp`` ones."""
    seq = _Dropping(drop=(0,), open_drops=2)
    with caplog.at_level(logging.WARNING, logger="vslam.io.sequences"):
        list(seq)
    summary = caplog.records[-1].getMessage()
    assert summary == "drop:test: skipped 1 frame(s) (1 unreadable image)"


def test_timestamps_default_iterates_and_ground_truth_is_passed_through() -> None:
    """The default timestamps() are the yielded frames' stamps (dropped ones absent) as
    float64; ground_truth is the trajectory given to the constructor, None by default."""
    gt = Trajectory(np.array([0.0, 0.1]), np.zeros((2, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)))
    seq = _Dropping(drop=(1,), ground_truth=gt)
    ts = seq.timestamps()
    assert ts.dtype == np.float64
    np.testing.assert_allclose(ts, [0.0, 0.2, 0.3], rtol=0, atol=1e-15)
    assert seq.ground_truth is gt
    assert _Dropping().ground_truth is None


def test_context_manager_closes_and_repr_counts_frames() -> None:
    """``with`` calls close() once, also when the body raises; repr names the class, the URI
    and len()."""
    seq = _Dropping(drop=(0,))
    with pytest.raises(RuntimeError), seq as same:
        assert same is seq
        raise RuntimeError("body failed")
    assert seq.closed == 1
    assert repr(seq) == "_Dropping('drop:test', frames=3)"


def test_base_class_needs_len_and_frames() -> None:
    """A bare BaseSequence has no frames to give: len() and iteration raise
    NotImplementedError rather than pretending to be empty; close() is a no-op."""
    seq = BaseSequence("bare:", CAM)
    with pytest.raises(NotImplementedError):
        len(seq)
    with pytest.raises(NotImplementedError):
        list(seq)
    seq.close()
    assert (seq.uri, seq.camera, seq.skipped_frames, seq.skipped) == ("bare:", CAM, 0, [])
