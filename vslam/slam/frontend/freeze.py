"""The tracker's frozen-camera bookkeeping: how long the images have repeated, and the motion
before the freeze.

A frozen camera (a stereo pair repeating the previous one, ``Frame.frozen``) is held: no pose
is published for it and it feeds neither the motion model nor the keyframes. The first fresh
pair after it is re-tracked without a prediction; as a hypothesis to verify (never a
prediction to trust) the pre-freeze velocity may be extrapolated over the held time.

A blank pair while tracking (too few features: darkness, a lens cap, a wall in front of the
cameras) is held the same way: the vehicle kept moving, so the first pair with features again
is re-tracked like the first fresh pair after a freeze.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from vslam.arrays import F64
from vslam.slam.geometry import orthonormalize, se3_exp, se3_log

__all__ = ["FreezeState"]

log = logging.getLogger(__name__)


@dataclass
class FreezeState:
    """Frames held in a row, whether the next fresh frame is re-tracked, the velocity when the
    freeze began (``velocity``, spanning ``velocity_dt`` s) and the frames held in all."""

    held_in_row: int = 0
    retrack_pending: bool = False
    velocity: F64 | None = field(default=None, repr=False)
    frozen_frames: int = 0
    #: Whether the frames held in a row are blank (too few features), not repeated.
    blank: bool = False

    def hold(
        self, frame_index: int, tracking: bool, velocity: F64 | None, blank: bool = False
    ) -> None:
        """Count a frozen (or, with ``blank``, a featureless) frame; while ``tracking``, keep
        the first pre-hold ``velocity``. Only repeated frames count as ``frozen_frames``."""
        if self.held_in_row == 0:
            self.blank = blank
            log.warning(
                "frame %d: %s: holding",
                frame_index,
                "stereo pair without features (blank)" if blank
                else "stereo pair repeats the previous one (frozen camera)",
            )
        self.held_in_row += 1
        if not blank:
            self.frozen_frames += 1
        if tracking:
            if not self.retrack_pending:
                self.velocity = velocity
            self.retrack_pending = True

    def live(self, frame_index: int) -> None:
        """A fresh frame arrived: the freeze (if any) is over."""
        if self.held_in_row:
            log.info(
                "frame %d: camera live again after %d %s frames",
                frame_index,
                self.held_in_row,
                "blank" if self.blank else "frozen",
            )
            self.held_in_row = 0

    def take_retrack(self) -> bool:
        """Whether this fresh frame must be re-tracked (asked once per freeze)."""
        pending, self.retrack_pending = self.retrack_pending, False
        return pending

    def cancel(self) -> None:
        """Forget a pending re-track (a new map starts: there is nothing to re-track on)."""
        self.retrack_pending = False
        self.velocity = None

    def extrapolated(self, velocity_dt: float, elapsed: float) -> tuple[F64, float] | None:
        """The pre-freeze velocity scaled to ``elapsed`` s and the frames it spans (None: no
        velocity, or no valid time step)."""
        if self.velocity is None or velocity_dt <= 0:
            return None
        steps = elapsed / velocity_dt
        if not np.isfinite(steps) or steps <= 0:
            return None
        return orthonormalize(se3_exp(steps * se3_log(self.velocity))), steps
