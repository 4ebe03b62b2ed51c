"""Safety supervisor: an explicit state machine over the pose error E(t) = ‖x_msr − xʳ‖ and
the barrier O (0.4 m) that sits between every controller and the actuators.

RUN → CAP (wheel-speed limit scaled down as E nears O, or ramped down within the θ̈ bound
while the pose monitor suspects the pose) → BRAKE (a deterministic speed envelope falling
linearly to zero within the θ̈ bound, when E ≥ O, the pose is stale, stamped in the future
or non-finite, the pose monitor confirms a fault, a sensor drops out, or the command is
non-finite; inside the envelope each wheel follows the controller's command, rate-limited
by θ̈, so the robot stops on its path — or, when the command is not finite, keeps the ratio
of the last safe command) → SAFE_STOP (zero command, latched until
:meth:`SafetySupervisor.reset`). An E-stop goes straight to SAFE_STOP. The output is always
finite; every transition is kept as a :class:`Transition` (time, reason).

The clock ``t`` is the caller's, not a measurement: a non-finite one raises ControlError
(as a malformed command does) before any state changes, and one earlier than the previous
call is held at that call's time, so the envelopes never rise again."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from control_loop.plant import FloatArray
from control_loop.thresholds import MARGIN_SIGMAS  # re-exported: its home before thresholds
from vslam.errors import ControlError

__all__ = ["MARGIN_SIGMAS", "SafetyParams", "SafetySupervisor", "SupervisorState", "Transition"]

_LOG = logging.getLogger(__name__)


class SupervisorState(IntEnum):
    """Supervisor states (integer codes are what scenario logs store)."""

    RUN = 0
    CAP = 1
    BRAKE = 2
    SAFE_STOP = 3


@dataclass(frozen=True)
class SafetyParams:
    """Supervisor thresholds. CAP starts at ``cap_start``·O and leaves below
    (``cap_start`` − ``cap_hysteresis``)·O; in CAP the faster wheel is limited to
    θ̇_max·(1 − (1 − ``cap_min_scale``)·(E − E_cap)/(O − E_cap)), scaling both wheels alike.
    A pose older than ``pose_timeout_s`` (5 pose periods at 20 Hz) counts as stale, one
    stamped more than ``clock_tolerance_s`` after the loop's clock as invalid (a negative
    age must not pass as fresh). Braking decelerates at ``theta_ddot_max`` (the NMPC's |θ̈|
    bound, rad/s²). ``measurement_margin`` (m) tightens the barrier for a noisy pose: the
    supervisor brakes at E ≥ O − margin, so that the *true* error stays below O when the
    measured one is off by up to the margin (0 = the paper's barrier on the measured E;
    None, the default, = :func:`control_loop.scenarios.run_scenario` derives it from the pose
    source's declared noise, :data:`control_loop.thresholds.MARGIN_SIGMAS` × σ_xy; a bare
    supervisor reads None as 0)."""

    barrier: float = 0.4
    cap_start: float = 0.8
    cap_hysteresis: float = 0.05
    cap_min_scale: float = 0.3
    theta_dot_max: float = 0.8
    theta_ddot_max: float = 0.2
    pose_timeout_s: float = 0.25
    clock_tolerance_s: float = 0.02
    measurement_margin: float | None = None

    def __post_init__(self) -> None:
        for name in ("barrier", "theta_dot_max", "theta_ddot_max", "pose_timeout_s",
                     "clock_tolerance_s"):
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val > 0.0):
                raise ControlError(f"SafetyParams.{name}: expected a finite value > 0, got {val}")
        if not (0.0 < self.cap_start < 1.0):
            raise ControlError(f"SafetyParams.cap_start: expected in (0, 1), got {self.cap_start}")
        if not (0.0 <= self.cap_hysteresis < self.cap_start):
            raise ControlError(
                f"SafetyParams.cap_hysteresis: expected in [0, cap_start), got "
                f"{self.cap_hysteresis}"
            )
        m = self.measurement_margin
        if m is not None and not (math.isfinite(m) and 0.0 <= m < 0.5 * self.barrier):
            raise ControlError(
                f"SafetyParams.measurement_margin: expected in [0, O/2), got {m}"
            )
        if not (0.0 <= self.cap_min_scale <= 1.0):
            raise ControlError(
                f"SafetyParams.cap_min_scale: expected in [0, 1], got {self.cap_min_scale}"
            )


@dataclass(frozen=True)
class Transition:
    """One state change: when, from where to where, and why."""

    t: float
    source: SupervisorState
    target: SupervisorState
    reason: str


class SafetySupervisor:
    """The state machine (see module docstring). ``filter`` is called every control step
    with the controller's wheel command; it returns the command that may reach the drives."""

    def __init__(self, params: SafetyParams | None = None) -> None:
        self.params = params if params is not None else SafetyParams()
        self.state = SupervisorState.RUN
        self.transitions: list[Transition] = []
        self.stop_reason: str | None = None
        self._last = (0.0, 0.0)
        self._brake_from = (0.0, 0.0)
        self._brake_t0 = 0.0
        self._brake_T = 0.0
        self._brake_top = 0.0
        self._t_last: float | None = None
        self._env = self.params.theta_dot_max  # speed envelope while the pose is suspect
        self._suspect = False
        p = self.params
        self._o = p.barrier - (p.measurement_margin or 0.0)  # the barrier E is held to
        self._e_cap = p.cap_start * self._o
        self._e_uncap = (p.cap_start - p.cap_hysteresis) * self._o

    # ------------------------------------------------------------------ transitions
    def _go(self, t: float, target: SupervisorState, reason: str) -> None:
        tr = Transition(float(t), self.state, target, reason)
        self.transitions.append(tr)
        _LOG.info("supervisor t=%.3f s: %s -> %s (%s)", t, tr.source.name, target.name, reason)
        self.state = target

    def _start_brake(self, t: float, reason: str) -> None:
        right, left = self._last
        right = right if math.isfinite(right) else 0.0
        left = left if math.isfinite(left) else 0.0
        self._brake_from = (right, left)
        self._brake_t0 = t
        self._brake_top = max(abs(right), abs(left))
        self._brake_T = self._brake_top / self.params.theta_ddot_max
        self.stop_reason = reason
        self._go(t, SupervisorState.BRAKE, reason)

    def estop(self, t: float, reason: str = "e-stop") -> None:
        """Emergency stop: straight to the latched SAFE_STOP (zero command)."""
        self.stop_reason = reason
        if self.state != SupervisorState.SAFE_STOP:
            self._go(t, SupervisorState.SAFE_STOP, reason)
        self._last = (0.0, 0.0)

    def reset(self, t: float, reason: str = "operator reset") -> None:
        """Explicit reset: leave SAFE_STOP (or any state) for RUN."""
        if self.state != SupervisorState.RUN:
            self._go(t, SupervisorState.RUN, reason)
        self.stop_reason = None
        self._last = (0.0, 0.0)
        self._env = self.params.theta_dot_max
        self._suspect = False

    @property
    def latched(self) -> bool:
        """True once in SAFE_STOP (until reset)."""
        return self.state == SupervisorState.SAFE_STOP

    # ------------------------------------------------------------------ per step
    def filter(
        self,
        cmd: FloatArray,
        E: float,
        pose_age_s: float,
        t: float,
        sensors_ok: bool = True,
        pose_fault: str | None = None,
        pose_suspect: str | None = None,
    ) -> FloatArray:
        """Safe wheel command (2,) for controller command ``cmd`` (2,), pose error ``E`` (m),
        age of the pose behind E (s), time ``t`` (s); never NaN/Inf. ``pose_fault`` /
        ``pose_suspect``: the pose monitor's confirmed fault / current suspicion (reasons)."""
        c = np.asarray(cmd, dtype=np.float64).reshape(-1)
        if c.shape[0] != 2:
            raise ControlError(f"supervisor cmd: expected 2 wheel speeds, got {c.shape[0]}")
        right, left = self.filter_floats(float(c[0]), float(c[1]), E, pose_age_s, t, sensors_ok,
                                         pose_fault, pose_suspect)
        return np.array([right, left])

    def filter_floats(
        self,
        right: float,
        left: float,
        E: float,
        pose_age_s: float,
        t: float,
        sensors_ok: bool = True,
        pose_fault: str | None = None,
        pose_suspect: str | None = None,
    ) -> tuple[float, float]:
        """``filter`` on plain floats (the 1 kHz loop's path). A non-finite ``t`` raises
        ControlError; a ``t`` before the previous call's counts as that time (see module)."""
        if not math.isfinite(t):
            raise ControlError(f"supervisor clock: expected a finite time, got {t}")
        err = E
        st = self.state
        t_last = self._t_last
        if t_last is None:
            dt = 0.0
        elif t < t_last:  # the clock went back: hold it, braking and slowdown stay monotone
            t, dt = t_last, 0.0
        else:
            dt = t - t_last
        self._t_last = t
        if st == SupervisorState.SAFE_STOP:
            self._last = (0.0, 0.0)
            return 0.0, 0.0
        if st != SupervisorState.BRAKE:
            reason = self._brake_reason(right, left, err, pose_age_s, sensors_ok, pose_fault,
                                        pose_suspect)
            if reason is not None:
                self._start_brake(t, reason)
                st = self.state
            else:
                st = self._update_cap(t, err, pose_suspect, dt)
        if st == SupervisorState.BRAKE:
            return self._brake_output(t, right, left, dt)
        return self._run_output(right, left, err, st)

    def _brake_reason(self, right: float, left: float, err: float, age: float,
                      sensors_ok: bool, pose_fault: str | None,
                      pose_suspect: str | None = None) -> str | None:
        """Why braking must start now, or None (a stale pose says why the newer ones were
        rejected, when they were)."""
        p = self.params
        if not sensors_ok:
            return "sensor dropout"
        if pose_fault is not None:
            return f"pose fault: {pose_fault}"
        if not math.isfinite(err):
            return "non-finite pose error"
        if not (age <= p.pose_timeout_s):  # also catches NaN ages
            why = f"stale pose ({age:.3f} s > {p.pose_timeout_s:.3f} s)"
            return why if pose_suspect is None else f"{why}; newer poses rejected: {pose_suspect}"
        if age < -p.clock_tolerance_s:
            return f"pose stamped in the future ({-age:.3g} s ahead of the clock)"
        if err >= self._o:
            if self._o < p.barrier:
                return (f"barrier crossed (E = {err:.3f} m >= O - margin = {self._o:.3f} m, "
                        f"O = {p.barrier:.3f} m)")
            return f"barrier crossed (E = {err:.3f} m >= O = {p.barrier:.3f} m)"
        if not (math.isfinite(right) and math.isfinite(left)):
            return "non-finite command"
        return None

    def _update_cap(self, t: float, err: float, suspect: str | None, dt: float
                    ) -> SupervisorState:
        """RUN ↔ CAP on E (with hysteresis) and on the pose monitor's suspicion; the
        suspicion envelope falls within the θ̈ bound from the speed at its start."""
        p = self.params
        st = self.state
        if suspect is not None:
            if not self._suspect:
                self._suspect = True
                self._env = max(self._last)
            else:
                self._env = max(self._env - p.theta_ddot_max * dt, 0.0)
            if st == SupervisorState.RUN:
                self._go(t, SupervisorState.CAP, f"pose suspect: {suspect}")
            return self.state
        if self._suspect:
            self._suspect = False
        if self._env < p.theta_dot_max:
            self._env = min(self._env + p.theta_ddot_max * dt, p.theta_dot_max)
        if st == SupervisorState.RUN and err >= self._e_cap:
            self._go(t, SupervisorState.CAP, f"E = {err:.3f} m near barrier")
        elif st == SupervisorState.CAP and err < self._e_uncap:
            self._go(t, SupervisorState.RUN, f"E = {err:.3f} m back below cap")
        return self.state

    def _brake_output(self, t: float, right: float, left: float, dt: float
                      ) -> tuple[float, float]:
        """Inside the falling envelope: the command (each wheel rate-limited by θ̈), or the
        last safe command's ratio when the command is not finite; SAFE_STOP at zero."""
        p = self.params
        frac = 0.0 if self._brake_T <= 0.0 else 1.0 - (t - self._brake_t0) / self._brake_T
        frac = 1.0 if frac > 1.0 else frac  # never above the speed braking began at
        if frac <= 0.0:
            self._go(t, SupervisorState.SAFE_STOP, f"stopped after braking ({self.stop_reason})")
            self._last = (0.0, 0.0)
            return 0.0, 0.0
        if not (math.isfinite(right) and math.isfinite(left)):
            out = (self._brake_from[0] * frac, self._brake_from[1] * frac)
            self._last = out
            return out
        env = self._brake_top * frac
        r = right if right > 0.0 else 0.0
        lft = left if left > 0.0 else 0.0
        top = r if r > lft else lft
        if top > env:
            r *= env / top
            lft *= env / top
        step = p.theta_ddot_max * dt
        lr, ll = self._last
        r = min(max(r, lr - step), lr + step, env)
        lft = min(max(lft, ll - step), ll + step, env)
        r = r if r > 0.0 else 0.0
        lft = lft if lft > 0.0 else 0.0
        self._last = (r, lft)
        return r, lft

    def _run_output(self, right: float, left: float, err: float, st: SupervisorState
                    ) -> tuple[float, float]:
        """RUN/CAP: clip to [0, limit] keeping the ratio; the limit falls as E nears O and
        is at most the suspicion envelope."""
        p = self.params
        lo_r = 0.0 if right < 0.0 else right
        lo_l = 0.0 if left < 0.0 else left
        limit = p.theta_dot_max
        if st == SupervisorState.CAP:
            span = self._o - self._e_cap
            x = (err - self._e_cap) / span if span > 0.0 else 1.0
            x = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
            limit = p.theta_dot_max * (1.0 - (1.0 - p.cap_min_scale) * x)
        if self._env < limit:
            limit = self._env
        top = lo_r if lo_r > lo_l else lo_l
        if top > limit:
            s = limit / top
            lo_r *= s
            lo_l *= s
        self._last = (lo_r, lo_l)
        return lo_r, lo_l
