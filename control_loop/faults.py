"""Pose-source fault injection: a wrapper that makes any :class:`PoseSource` lie, freeze,
stall or go late from a given time on, so the safety supervisor can be tried as a hostile
tester would (``vslam closed-loop --fault KIND@T``).

Kinds (``FAULT_KINDS``): ``nan``, ``inf``, ``-inf`` (every pose from T on), ``spike`` (one
pose 2 m off), ``jump`` (every pose from T on 2 m off), ``frozen`` (the pose at T repeated
with fresh stamps: a stuck SLAM that keeps publishing), ``frozen-future`` (the same, stamped
1e9 s), ``stop`` (deliveries stop), ``delay`` (0.3 s more delay), ``drift`` (an error growing
at 5 cm/s), ``noise`` (a 2 s burst of 0.3 m / 0.1 rad white noise)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from control_loop.plant import FloatArray
from control_loop.pose_source import PoseSource
from vslam.errors import ControlError

__all__ = [
    "DETECTABLE",
    "FAULT_KINDS",
    "FaultCase",
    "FaultSpec",
    "FaultyPoseSource",
    "expected_detection",
    "parse_fault",
    "run_fault_case",
]

FAULT_KINDS: tuple[str, ...] = (
    "nan", "inf", "-inf", "spike", "jump", "frozen", "frozen-future", "stop", "delay",
    "drift", "noise",
)
#: Magnitudes of the injected faults (the issue's list): offsets in m, rates in m/s.
SPIKE_M = 2.0
JUMP_M = 2.0
EXTRA_DELAY_S = 0.3
DRIFT_MPS = 0.05
NOISE_S = 2.0
NOISE_SIGMA = (0.3, 0.3, 0.1)
FUTURE_STAMP_S = 1e9


@dataclass(frozen=True)
class FaultSpec:
    """One fault: ``kind`` (one of :data:`FAULT_KINDS`) starting at ``t`` seconds."""

    kind: str
    t: float

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ControlError(
                f"fault kind: expected one of {', '.join(FAULT_KINDS)}, got {self.kind!r}"
            )
        if not (math.isfinite(self.t) and self.t >= 0.0):
            raise ControlError(f"fault time: expected a number >= 0 s, got {self.t}")

    def __str__(self) -> str:
        return f"{self.kind}@{self.t:g}"


def parse_fault(text: str) -> FaultSpec:
    """``KIND@T`` (e.g. ``frozen@20``) → :class:`FaultSpec`; one-line error otherwise."""
    kind, sep, when = text.partition("@")
    if not sep:
        raise ControlError(f"--fault: expected KIND@T (e.g. frozen@20), got {text!r}")
    try:
        t = float(when)
    except ValueError:
        raise ControlError(f"--fault: expected a time in s after '@', got {when!r}") from None
    return FaultSpec(kind.strip(), t)


class FaultyPoseSource:
    """Wraps ``base`` (any pose source) and applies ``fault`` to what it delivers. It keeps
    the base's ``rate_hz``, ``delay_s``, ``name`` and noise description, so the supervisor
    is told what an honest source of that kind would do."""

    def __init__(self, base: PoseSource, fault: FaultSpec, seed: int = 0) -> None:
        self.base = base
        self.fault = fault
        self.rate_hz = float(base.rate_hz)
        self.delay_s = float(base.delay_s)
        self.name = f"{getattr(base, 'name', type(base).__name__)}+{fault}"
        self.noise_sigma = getattr(base, "noise_sigma", None)
        self.noise_tau = getattr(base, "noise_tau", 0.0)
        self._rng = np.random.default_rng(seed + 7919)
        self._frozen: FloatArray | None = None
        self._spiked = False
        self._late: deque[tuple[float, FloatArray, float]] = deque()

    def __getattr__(self, name: str) -> object:
        """Everything else (e.g. a SLAM source's ``close`` and metrics) is the base's."""
        if name == "base":  # not yet set (during unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.base, name)

    def measure(self, t: float, true_pose: FloatArray) -> tuple[FloatArray, float] | None:
        """The base's delivery, altered by the fault once ``t`` ≥ the fault time."""
        m = self.base.measure(t, true_pose)
        f = self.fault
        if f.kind == "delay":
            if m is not None:
                late = m[1] >= f.t
                self._late.append((t + (EXTRA_DELAY_S if late else 0.0), m[0], m[1]))
            out = None
            while self._late and self._late[0][0] <= t + 1e-9:
                _, pose, stamp = self._late.popleft()
                out = (pose, stamp)
            return out
        if m is None:
            return None
        pose, stamp = np.array(m[0], dtype=np.float64), float(m[1])
        if stamp < f.t:
            return pose, stamp
        kind = f.kind
        if kind in ("nan", "inf", "-inf"):
            return np.full(3, float(kind)), stamp
        if kind == "spike":
            if self._spiked:
                return pose, stamp
            self._spiked = True
            return pose + np.array([SPIKE_M, 0.0, 0.0]), stamp
        if kind == "jump":
            return pose + np.array([JUMP_M, 0.0, 0.0]), stamp
        if kind in ("frozen", "frozen-future"):
            if self._frozen is None:
                self._frozen = pose.copy()
            return self._frozen.copy(), (FUTURE_STAMP_S if kind == "frozen-future" else stamp)
        if kind == "stop":
            return None
        if kind == "drift":
            return pose + np.array([DRIFT_MPS * (stamp - f.t), 0.0, 0.0]), stamp
        if kind == "noise":
            if stamp < f.t + NOISE_S:
                return pose + self._rng.normal(0.0, 1.0, 3) * np.array(NOISE_SIGMA), stamp
            return pose, stamp
        raise ControlError(f"fault kind {kind!r} not handled")  # pragma: no cover


#: Faults the supervisor must catch from the pose stream alone (the others are honest or
#: slow enough to pass as slip: see :func:`expected_detection`).
DETECTABLE: frozenset[str] = frozenset(
    {"nan", "inf", "-inf", "spike", "jump", "frozen", "frozen-future", "stop", "noise"}
)


def expected_detection(kind: str) -> str:
    """What the monitor is meant to do with a fault kind: ``"stop"`` (latch a safe stop),
    ``"reject"`` (reject the bad pose and drive on: the run ends as it would without the
    fault), or ``"none"`` (not a lie the pose stream shows: a late but honestly stamped pose
    is the stale-pose timeout's business, and a drift slower than the slip allowance passes
    as slip; the barrier on the true error is all that is asked)."""
    if kind == "spike":
        return "reject"
    if kind in DETECTABLE:
        return "stop"
    return "none"


@dataclass(frozen=True)
class FaultCase:
    """One fault-injection run's verdict (see :func:`run_fault_case`). ``max_E_true`` is
    the worse of the true error before braking and the true distance to the path after."""

    terrain: str
    config: str
    fault: str
    base: str
    completed: bool
    stopped_by: str | None
    max_E_true: float  # noqa: N815 - the paper's symbol
    detected_at_s: float | None
    detection_delay_s: float | None
    latched: bool
    nonfinite_commands: int
    poses_rejected: int
    gate_max_d2: float
    expected: str
    passed: bool
    why: str


def run_fault_case(
    terrain: str,
    config: str,
    fault: FaultSpec | None,
    base: str = "truth",
    laps: float = 0.12,
    seed: int = 0,
    **scenario_kwargs: object,
) -> FaultCase:
    """Run one scenario with ``fault`` injected into the ``base`` pose source and judge it:
    the true error stays below O, no non-finite command reaches a drive (the logged wheel
    commands are finite), and the run ends as :func:`expected_detection` says."""
    from control_loop.pose_source import make_pose_source
    from control_loop.scenarios import run_scenario

    source: object = make_pose_source(base, seed)
    if fault is not None:
        source = FaultyPoseSource(source, fault, seed)  # type: ignore[arg-type]
    res = run_scenario(terrain, config, pose_source=source, laps=laps, seed=seed,
                       **scenario_kwargs)  # type: ignore[arg-type]
    barrier = res.barrier
    nonfinite = int(np.count_nonzero(~np.isfinite(res.wheel_ref)))
    latched = not res.completed
    kind = fault.kind if fault is not None else "none"
    expected = expected_detection(kind) if fault is not None else "none"
    delay = None
    if res.detected_at_s is not None and fault is not None:
        delay = res.detected_at_s - fault.t
    problems = []
    worst = max(res.max_E_true, res.max_path_dev_true)
    if not (worst < barrier):
        problems.append(f"true error {worst:.3f} m reached O")
    if nonfinite:
        problems.append(f"{nonfinite} non-finite wheel commands")
    pose_stop = res.pose_stop
    if expected == "stop" and not latched:
        problems.append("no safe stop")
    if expected == "reject" and res.detected_at_s is None:
        problems.append("not rejected")
    if expected == "reject" and pose_stop:
        problems.append(f"stopped by the pose check ({res.stopped_by})")
    if fault is None and pose_stop:  # a barrier stop on honest poses is a real one
        problems.append(f"false stop ({res.stopped_by})")
    return FaultCase(
        terrain=terrain, config=config, fault="none" if fault is None else str(fault),
        base=base, completed=res.completed, stopped_by=res.stopped_by,
        max_E_true=float(worst) if math.isfinite(worst) else math.inf,
        detected_at_s=res.detected_at_s, detection_delay_s=delay, latched=latched,
        nonfinite_commands=nonfinite, poses_rejected=res.poses_rejected,
        gate_max_d2=res.gate_max_d2, expected=expected, passed=not problems,
        why="; ".join(problems) or "ok",
    )
