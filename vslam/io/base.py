"""What every stereo-sequence source shares: :class:`BaseSequence` and :class:`SkippedFrame`.

Its own module so the readers (EuRoC, KITTI, bags) and the synthetic world subclass it without
importing the ``open_sequence`` facade, which in turn opens them (no import circle).

**For other sequence authors** — :class:`BaseSequence` is the small base class every source here
subclasses (the synthetic world too). Constructor: ``BaseSequence(uri, camera,
ground_truth=None)``. A subclass overrides ``__len__`` and ``_frames()`` (a generator of
``StereoFrame``; ``__iter__`` wraps it), optionally ``timestamps()`` (frame stamps without
reading images; the default iterates) and ``close()``. It counts frames it had to drop in
``skipped_frames`` (call ``self._skip(reason, index=..., file=..., warn=True)`` for each; the
records land in ``skipped``, which ``run_slam`` copies into ``run.json`` and which
``--strict`` turns into an error).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera, StereoFrame
from vslam.trajectory import Trajectory

__all__ = ["BaseSequence", "SkippedFrame"]

#: The skipped-frame warnings keep the logger name they had before this module was split
#: out of :mod:`vslam.io.sequences`, so existing log filters and handlers still see them.
log = logging.getLogger("vslam.io.sequences")


@dataclass(frozen=True, slots=True)
class SkippedFrame:
    """One frame a source dropped: its index in the recording (None when unknown), why, and the
    file at fault (empty when there is none), so a run can say exactly what it left out."""

    index: int | None
    reason: str
    file: str = ""

    def as_dict(self) -> dict[str, object]:
        """JSON-ready record for ``run.json``."""
        return {"index": self.index, "reason": self.reason, "file": self.file}

    def describe(self) -> str:
        """``FILE: reason (frame N)`` for one-line messages."""
        where = f"frame {self.index}" if self.index is not None else "frame"
        return f"{self.file or where}: {self.reason}" + (f" ({where})" if self.file else "")


class BaseSequence:
    """Shared plumbing of file-backed and generated stereo sequences (satisfies StereoSequence).

    Subclasses implement ``__len__`` and ``_frames()``; frames they drop are counted in
    ``skipped_frames`` (with reasons in ``skip_reasons``) and summarised in one warning when
    iteration ends, so a damaged recording is never silently shortened.
    """

    def __init__(
        self, uri: str, camera: StereoCamera, ground_truth: Trajectory | None = None
    ) -> None:
        self.uri = uri
        self.camera = camera
        self._ground_truth = ground_truth
        self.skipped_frames = 0
        self.skip_reasons: Counter[str] = Counter()
        self.skipped: list[SkippedFrame] = []

    @property
    def ground_truth(self) -> Trajectory | None:
        """Left (rectified) camera poses ``T_w_c`` or ``None`` when the source has none."""
        return self._ground_truth

    def __len__(self) -> int:
        raise NotImplementedError

    def _frames(self) -> Iterator[StereoFrame]:
        raise NotImplementedError

    def __iter__(self) -> Iterator[StereoFrame]:
        """Yield frames lazily in time order; warn once with counts if any were dropped."""
        before, reasons_before = self.skipped_frames, self.skip_reasons.copy()
        yield from self._frames()
        dropped = self.skipped_frames - before
        if dropped:
            reasons = self.skip_reasons - reasons_before  # this pass's drops only
            detail = ", ".join(f"{n} {why}" for why, n in sorted(reasons.items()))
            log.warning("%s: skipped %d frame(s) (%s)", self.uri, dropped, detail)

    def timestamps(self) -> NDArray[np.float64]:
        """Frame stamps (s). Default: iterate the frames; file readers override this cheaply."""
        return np.array([f.timestamp for f in self], dtype=np.float64)

    def _skip(self, reason: str, detail: str = "", *, index: int | None = None,
              file: str | Path = "", warn: bool = False) -> None:
        """Count and record one dropped frame under ``reason``.

        ``warn=True`` (frames dropped while iterating) logs a warning at that frame, so the
        user learns of it when it happens; open-time drops are summarised by the reader once.
        """
        self.skipped_frames += 1
        self.skip_reasons[reason] += 1
        rec = SkippedFrame(index, f"{reason}: {detail}" if detail else reason, str(file))
        self.skipped.append(rec)
        if warn:
            log.warning("%s: frame skipped: %s", self.uri, rec.describe())
        elif detail:
            log.debug("%s: skipping frame: %s (%s)", self.uri, reason, detail)

    def close(self) -> None:
        """Release file handles (nothing by default)."""

    def __enter__(self) -> BaseSequence:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.uri!r}, frames={len(self)})"
