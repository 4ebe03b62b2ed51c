"""Pluggable pose measurements for the closed loop: ground truth, an INS-like source (RTK
noise of the paper's Trimble BD992: 0.05 m horizontal, 0.09° heading, 20 Hz, with delay), and
a slot for SLAM (any callable that returns a pose for a capture time).

Protocol: ``measure(t, true_pose)`` is called every simulation step with the true pose; it
returns ``(pose (3,), stamp)`` when a measurement is *delivered* at time ``t`` (captured at
``stamp`` = t − delay, on the source's ``rate_hz`` grid) and None otherwise."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

from control_loop.plant import FloatArray
from vslam.errors import ControlError
from vslam.io.synthetic.ins import InsNoise

__all__ = [
    "INS_TAU_S",
    "CallbackPoseSource",
    "InsNoise",
    "PoseSource",
    "SampledPoseSource",
    "make_pose_source",
]


@runtime_checkable
class PoseSource(Protocol):
    """A pose sensor at ``rate_hz`` whose measurements arrive ``delay_s`` after capture."""

    rate_hz: float
    delay_s: float

    def measure(self, t: float, true_pose: FloatArray) -> tuple[FloatArray, float] | None:
        """Deliver ``(pose, stamp)`` at time ``t`` if one is due, else None."""
        ...


#: RTK errors wander slowly: the closed loop's INS errors are Gauss–Markov with τ = 2 s.
INS_TAU_S = 2.0


class SampledPoseSource:
    """Captures the true pose on a ``rate_hz`` grid, adds (optional) INS noise (the synthetic
    world's :class:`~vslam.io.synthetic.ins.InsNoise`, x/y/heading channels, stepped online),
    and delivers each capture ``delay_s`` later. ``dropout_after_s`` stops deliveries (sensor
    loss). ``noise_sigma`` ((σ_xy, σ_yaw)) and ``noise_tau`` declare that noise to the pose
    monitor (zero for exact truth)."""

    def __init__(
        self,
        rate_hz: float = 20.0,
        delay_s: float = 0.0,
        noise: InsNoise | None = None,
        seed: int = 0,
        dropout_after_s: float | None = None,
        name: str = "truth",
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ControlError(f"pose source rate_hz: expected > 0, got {rate_hz}")
        if not (math.isfinite(delay_s) and delay_s >= 0.0):
            raise ControlError(f"pose source delay_s: expected >= 0, got {delay_s}")
        self.rate_hz = float(rate_hz)
        self.delay_s = float(delay_s)
        self.noise = noise
        self.name = name
        self.dropout_after_s = dropout_after_s
        self._period = 1.0 / self.rate_hz
        self._k = 0
        self._queue: deque[tuple[float, FloatArray]] = deque()
        self._rng = np.random.default_rng(seed)
        self._err = np.zeros(3)
        self.noise_sigma: tuple[float, float] = (0.0, 0.0)
        self.noise_tau = 0.0
        if noise is not None:
            self._sig = noise.sigmas()[[0, 1, 5]]  # x, y, heading
            self.noise_sigma = (float(self._sig[0]), float(self._sig[2]))
            self.noise_tau = float(noise.tau)
            tau = noise.tau
            self._phi = math.exp(-self._period / tau) if tau > 0.0 else 0.0
            self._err = self._rng.normal(0.0, 1.0, 3) * self._sig

    def _capture(self, stamp: float, true_pose: FloatArray) -> FloatArray:
        pose = np.array(true_pose, dtype=np.float64, copy=True)
        if self.noise is not None:
            phi = self._phi
            self._err = phi * self._err + math.sqrt(1.0 - phi * phi) * self._sig * (
                self._rng.normal(0.0, 1.0, 3)
            )
            pose += self._err
        return pose

    def measure(self, t: float, true_pose: FloatArray) -> tuple[FloatArray, float] | None:
        """See :class:`PoseSource`."""
        cap = self._k * self._period
        if t + 1e-9 >= cap:
            self._k += 1
            if self.dropout_after_s is None or cap < self.dropout_after_s:
                self._queue.append((cap, self._capture(cap, true_pose)))
        q = self._queue
        if q and t + 1e-9 >= q[0][0] + self.delay_s:
            out: tuple[float, FloatArray] | None = None
            while q and t + 1e-9 >= q[0][0] + self.delay_s:
                out = q.popleft()
            if out is not None:
                return out[1], out[0]
        return None


class CallbackPoseSource(SampledPoseSource):
    """The SLAM slot: ``fn(stamp, true_pose) -> pose (3,) | None`` is asked at each capture
    time (e.g. render stereo at the true pose and track it); a None means the tracker lost
    the pose and nothing is delivered for that capture. ``noise_sigma`` (σ_xy m, σ_yaw rad,
    white) is what the pose monitor expects of ``fn``; the default is conservative."""

    def __init__(
        self,
        fn: Callable[[float, FloatArray], FloatArray | None],
        rate_hz: float = 20.0,
        delay_s: float = 0.05,
        name: str = "slam",
        noise_sigma: tuple[float, float] = (0.05, 0.02),
    ) -> None:
        super().__init__(rate_hz=rate_hz, delay_s=delay_s, name=name)
        self._fn = fn
        self.noise_sigma = noise_sigma

    def measure(self, t: float, true_pose: FloatArray) -> tuple[FloatArray, float] | None:
        """See :class:`PoseSource`."""
        cap = self._k * self._period
        if t + 1e-9 >= cap:
            self._k += 1
            pose = self._fn(cap, np.array(true_pose, dtype=np.float64))
            if pose is not None:
                arr = np.asarray(pose, dtype=np.float64).reshape(-1)
                if arr.shape != (3,):
                    raise ControlError(
                        f"{self.name} pose: expected (x, y, alpha), got shape {arr.shape}"
                    )
                self._queue.append((cap, arr.copy()))
        q = self._queue
        out: tuple[float, FloatArray] | None = None
        while q and t + 1e-9 >= q[0][0] + self.delay_s:
            out = q.popleft()
        return None if out is None else (out[1], out[0])


def make_pose_source(name: str, seed: int = 0) -> SampledPoseSource:
    """``"truth"`` (20 Hz, no delay, exact) or ``"ins"`` (20 Hz, 20 ms delay, RTK noise)."""
    if name == "truth":
        return SampledPoseSource(rate_hz=20.0, delay_s=0.0, name="truth")
    if name == "ins":
        return SampledPoseSource(
            rate_hz=20.0, delay_s=0.02, noise=InsNoise(tau=INS_TAU_S), seed=seed, name="ins"
        )
    raise ControlError(f"pose source: expected 'truth' or 'ins', got {name!r}")
