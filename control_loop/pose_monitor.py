"""Pose monitor: checks every delivered pose against time and against the wheels before the
NMPC and the safety supervisor may use it, and dead-reckons from the measured wheel speeds in
between (the skid-steer model, ẋ = Ad_G·J·θ̇).

A delivered pose is **rejected** when its stamp is not finite, lies in the future (beyond
``clock_tolerance_s``) or does not increase; when the pose is not finite; or when its motion
since an earlier accepted pose (anchors ``windows_s`` back) is not one the wheels allow.
The wheels allow, over a window with odometry path length D and turned angle A, a forward
motion in [(1 − s_max)·Δo, Δo] (slip only ever shortens it), a heading change within
s_max·A + Δs_max·D/(2c) of odometry's (differential slip), and a sideways motion within
k_lat·v_max·A + ½·D·(that heading allowance). The distance of the pose's motion to that set,
over the pose source's stated noise (white or Gauss–Markov), gives d²; d² > ``gate_chi2``
(χ²₃ at 1 − 10⁻⁴ = 21.1) rejects. Since the allowance set is a hard physical bound and the
distance to it never exceeds the plain residual, a correct source is rejected with
probability ≤ 10⁻⁴ per test (≤ 7·10⁻⁴ per pose over the seven windows). Short windows catch
jumps and spikes at once; the doubling ones catch a frozen pose within a few tenths of a
second of truth-grade poses, within about a second of RTK-grade ones.

The first delivered pose is gated too, against the start pose the monitor is given: that
anchor is exact, so its comparison has the variance of the pose's own noise, σ² + floor²
(not the 2σ²(1 − ρ) of two noisy samples); a source lying from the start is caught.

A rejection makes the monitor *suspect* (the supervisor slows down; the NMPC gets the dead-
reckoned pose from the last accepted one); rejections lasting ``confirm_s`` make it a
*fault* (the supervisor brakes and latches)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from control_loop.kinematics import SkidSteerKinematics
from control_loop.plant import FloatArray
from control_loop.thresholds import CHI2_3DOF_1E4
from vslam.errors import ControlError

__all__ = ["CHI2_3DOF_1E4", "PoseGateParams", "PoseMonitor", "PoseNoise", "source_noise"]


@dataclass(frozen=True)
class PoseNoise:
    """What a pose source promises about its errors: 1σ per horizontal axis (m) and of the
    heading (rad), and their correlation time (s; 0 = white). The gate's false-alarm bound
    holds only while the source keeps this promise."""

    sigma_xy: float = 0.05
    sigma_yaw: float = 0.02
    tau: float = 0.0

    def __post_init__(self) -> None:
        for name in ("sigma_xy", "sigma_yaw", "tau"):
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val >= 0.0):
                raise ControlError(f"PoseNoise.{name}: expected a finite value >= 0, got {val}")


def source_noise(source: object) -> PoseNoise:
    """The noise a pose source declares (``noise_sigma`` = (σ_xy, σ_yaw), ``noise_tau``), or
    a conservative default (5 cm, 0.02 rad, white) for sources that declare none."""
    sig = getattr(source, "noise_sigma", None)
    if sig is None:
        return PoseNoise()
    return PoseNoise(float(sig[0]), float(sig[1]), float(getattr(source, "noise_tau", 0.0)))


@dataclass(frozen=True)
class PoseGateParams:
    """Thresholds of the monitor (see module docstring). ``slip_max`` and
    ``differential_slip_max`` bound the terrain (:meth:`for_terrain`); ``sigma_floor_xy`` /
    ``sigma_floor_yaw`` cover odometry integration and wheel-speed quantisation; ``v_max``
    (m/s) bounds the speed for the lateral-drift allowance (``lateral_gain_max``, s)."""

    clock_tolerance_s: float = 0.02
    gate_chi2: float = CHI2_3DOF_1E4
    windows_s: tuple[float, ...] = (0.0, 0.1, 0.2, 0.4, 0.8, 1.6, 2.4)
    slip_max: float = 0.35
    differential_slip_max: float = 0.15
    lateral_gain_max: float = 0.2
    v_max: float = 0.5
    sigma_floor_xy: float = 0.005
    sigma_floor_yaw: float = 0.002
    confirm_s: float = 0.2
    history_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("clock_tolerance_s", "gate_chi2", "confirm_s", "sigma_floor_xy",
                     "sigma_floor_yaw", "v_max", "history_s"):
            val = float(getattr(self, name))
            if not (math.isfinite(val) and val > 0.0):
                raise ControlError(f"PoseGateParams.{name}: expected a finite value > 0, "
                                   f"got {val}")
        for name in ("slip_max", "differential_slip_max"):
            val = float(getattr(self, name))
            if not (0.0 <= val < 1.0):
                raise ControlError(f"PoseGateParams.{name}: expected in [0, 1), got {val}")
        if not self.windows_s or any(w < 0.0 or w >= self.history_s for w in self.windows_s):
            raise ControlError(f"PoseGateParams.windows_s: expected values in [0, history_s), "
                               f"got {self.windows_s}")

    @classmethod
    def for_terrain(cls, name: str) -> PoseGateParams:
        """Allowances for a known terrain: asphalt slips ≤ 0.3 % (allowance 3 %), soft soil
        ≤ 31 % with ≤ 12.5 % between sides (allowance 35 % / 15 %); anything else gets the
        soft-soil allowance (the conservative side: fewer false alarms, later detection)."""
        if name == "asphalt":
            return cls(slip_max=0.03, differential_slip_max=0.01, lateral_gain_max=0.01)
        return cls()


class PoseMonitor:
    """Per-run state: odometry (integrated every physics step), the accepted poses of the
    last ``history_s``, the estimate handed to the controllers, and the verdict.

    ``estimate`` is the last accepted pose held (the paper) or, with ``predict``, propagated
    by odometry from its capture stamp; after a rejection it is always dead-reckoned from the
    last accepted pose until a pose is accepted again."""

    def __init__(
        self,
        params: PoseGateParams,
        noise: PoseNoise,
        pose0: FloatArray,
        dt: float,
        n_steps: int,
        kinematics: SkidSteerKinematics,
        predict: bool = False,
    ) -> None:
        self.params = params
        self.noise = noise
        self.dt = float(dt)
        self.predict = predict
        self._kin = kinematics
        self._c = kinematics.half_track
        n = n_steps + 2
        self._odo = np.zeros((n, 3))  # odometry pose per step (frame: the start pose)
        self._dist = np.zeros(n)  # odometry path length
        self._turn = np.zeros(n)  # odometry turned angle ∫|ω|
        self._k = 0
        p0 = np.asarray(pose0, dtype=np.float64)
        self._odo[0] = p0
        self._ox, self._oy, self._oa = float(p0[0]), float(p0[1]), float(p0[2])
        self._d = 0.0
        self._a = 0.0
        self.ex, self.ey, self.ea = float(p0[0]), float(p0[1]), float(p0[2])
        self.stamp = 0.0  # stamp of the last accepted pose (the start pose counts, at 0)
        # the start pose: an exact anchor (no source noise), told apart by identity in _d2
        self._start = (0.0, 0, self.ex, self.ey, self.ea)
        self._acc: deque[tuple[float, int, float, float, float]] = deque()
        self._acc.append(self._start)
        self.suspect: str | None = None
        self.fault: str | None = None
        self._reject_since: float | None = None
        self.n_accepted = 0
        self.n_rejected = 0
        self.first_rejection_t: float | None = None
        self.fault_t: float | None = None
        self.max_d2 = 0.0  # largest d² of an accepted pose: how close to a false alarm

    # ------------------------------------------------------------------ odometry
    def step(self, k: int, wr: float, wl: float) -> None:
        """Integrate the wheel speeds measured at step ``k`` over one ``dt`` and propagate
        the estimate (when predicting, or while dead-reckoning after a rejection). Non-finite
        speeds raise ControlError: they would poison odometry for good, and the loop's
        :class:`~control_loop.loop_stages.WheelSensors` already reads a dropout as 0."""
        if not (math.isfinite(wr) and math.isfinite(wl)):
            raise ControlError(f"pose monitor wheel speeds: expected finite values, got "
                               f"({wr}, {wl}) at step {k}")
        dt = self.dt
        kin = self._kin
        v, _, w = kin.twist_floats(wr, wl)
        self._ox, self._oy, self._oa = kin.euler_floats(self._ox, self._oy, self._oa, v, w, dt)
        self._d += dt * abs(v)
        self._a += dt * abs(w)
        if k >= self._odo.shape[0]:  # a run longer than announced: grow, never clip
            grow = self._odo.shape[0]
            self._odo = np.vstack([self._odo, np.zeros((grow, 3))])
            self._dist = np.concatenate([self._dist, np.zeros(grow)])
            self._turn = np.concatenate([self._turn, np.zeros(grow)])
        kk = k
        self._odo[kk, 0] = self._ox
        self._odo[kk, 1] = self._oy
        self._odo[kk, 2] = self._oa
        self._dist[kk] = self._d
        self._turn[kk] = self._a
        self._k = kk
        if self.predict or self.suspect is not None or self.fault is not None:
            self.ex, self.ey, self.ea = kin.euler_floats(self.ex, self.ey, self.ea, v, w, dt)

    def _index(self, stamp: float) -> int:
        return max(0, min(round(stamp / self.dt), self._k))

    def _propagate(self, x: float, y: float, a: float, k_from: int) -> tuple[float, float,
                                                                              float]:
        """Pose (x, y, a) at step ``k_from`` moved by odometry's relative motion to now."""
        o0 = self._odo[k_from]
        dx, dy = self._ox - o0[0], self._oy - o0[1]
        c0, s0 = math.cos(o0[2]), math.sin(o0[2])
        fx, fy = c0 * dx + s0 * dy, -s0 * dx + c0 * dy
        c, s = math.cos(a), math.sin(a)
        return x + c * fx - s * fy, y + s * fx + c * fy, a + (self._oa - o0[2])

    # ------------------------------------------------------------------ the gate
    def _d2(self, anchor: tuple[float, int, float, float, float], stamp: float, kj: int,
            z: tuple[float, float, float]) -> float:
        """d² of the pose ``z`` (stamp, step ``kj``) against ``anchor``'s allowed set; the
        exact start anchor adds no noise of its own, an accepted pose its (correlated) own."""
        p = self.params
        si, ki, xi, yi, ai = anchor
        ci, sn = math.cos(ai), math.sin(ai)
        dzx, dzy = z[0] - xi, z[1] - yi
        za, zc = ci * dzx + sn * dzy, -sn * dzx + ci * dzy
        zh = math.remainder(z[2] - ai, 2.0 * math.pi)
        o0, o1 = self._odo[ki], self._odo[kj]
        c0, s0 = math.cos(o0[2]), math.sin(o0[2])
        dox, doy = o1[0] - o0[0], o1[1] - o0[1]
        oa_, oc = c0 * dox + s0 * doy, -s0 * dox + c0 * doy
        oh = float(o1[2] - o0[2])
        D = float(self._dist[kj] - self._dist[ki])
        A = float(self._turn[kj] - self._turn[ki])
        h_allow = p.slip_max * A + p.differential_slip_max * D / (2.0 * self._c)
        c_allow = p.lateral_gain_max * p.v_max * A + 0.5 * D * h_allow + p.slip_max * abs(oc)
        lo, hi = sorted(((1.0 - p.slip_max) * oa_, oa_))
        r_a = lo - za if za < lo else (za - hi if za > hi else 0.0)
        r_c = max(abs(zc - oc) - c_allow, 0.0)
        r_h = max(abs(math.remainder(zh - oh, 2.0 * math.pi)) - h_allow, 0.0)
        n = self.noise
        if anchor is self._start:  # exact anchor: the residual is the pose's own error, σ²
            var_xy = n.sigma_xy**2 + p.sigma_floor_xy**2
            var_h = n.sigma_yaw**2 + p.sigma_floor_yaw**2
        else:  # two samples of the source: the error difference, 2σ²(1 − ρ)
            rho = math.exp(-(stamp - si) / n.tau) if n.tau > 0.0 else 0.0
            var_xy = 2.0 * n.sigma_xy**2 * (1.0 - rho) + p.sigma_floor_xy**2
            var_h = 2.0 * n.sigma_yaw**2 * (1.0 - rho) + p.sigma_floor_yaw**2
        var_c = var_xy + (D * n.sigma_yaw) ** 2
        return r_a * r_a / var_xy + r_c * r_c / var_c + r_h * r_h / var_h

    def _verdict(self, t: float, pose: FloatArray, stamp: float) -> tuple[str | None, float]:
        """Why the delivered pose is rejected (None when it is accepted), and its d²."""
        p = self.params
        if not math.isfinite(stamp):
            return "non-finite pose stamp", 0.0
        if stamp > t + p.clock_tolerance_s:
            return f"pose stamped {stamp - t:.3g} s in the future", 0.0
        if stamp <= self._acc[-1][0] and self.n_accepted:
            return (f"pose stamp not increasing ({stamp:.3f} s after "
                    f"{self._acc[-1][0]:.3f} s)"), 0.0
        if stamp < 0.0:  # before the start pose: no anchor to gate it against
            return f"pose stamped {-stamp:.3g} s before the start pose", 0.0
        if not all(math.isfinite(float(v)) for v in pose):
            return "non-finite pose", 0.0
        kj = self._index(stamp)
        z = (float(pose[0]), float(pose[1]), float(pose[2]))
        worst = 0.0
        seen: set[int] = set()
        for w in p.windows_s:
            # the newest accepted pose at least w before this one (history is time-ordered)
            anchor = next((e for e in reversed(self._acc) if e[0] <= stamp - w), None)
            if anchor is None or anchor[1] in seen:
                continue
            seen.add(anchor[1])
            d2 = self._d2(anchor, stamp, kj, z)
            if d2 > worst or d2 != d2:  # a NaN d² (odometry overflowed) sticks and rejects
                worst = d2
        if not worst <= p.gate_chi2:
            return (f"pose inconsistent with the wheels (d² = {worst:.1f} > "
                    f"{p.gate_chi2:.1f})"), worst
        return None, worst

    def deliver(self, t: float, pose: FloatArray, stamp: float) -> bool:
        """Judge a delivered pose at loop time ``t``; returns True when it is accepted (the
        estimate then takes it), False when rejected (the estimate keeps dead-reckoning)."""
        why, d2 = self._verdict(t, pose, float(stamp))
        if why is None:
            self.max_d2 = max(self.max_d2, d2)
            self.n_accepted += 1
            kj = self._index(stamp)
            x, y, a = float(pose[0]), float(pose[1]), float(pose[2])
            self._acc.append((float(stamp), kj, x, y, a))
            while self._acc[0][0] < stamp - self.params.history_s and len(self._acc) > 1:
                self._acc.popleft()
            self.stamp = float(stamp)
            if self.fault is None:
                self.suspect = None
                self._reject_since = None
                if self.predict:
                    self.ex, self.ey, self.ea = self._propagate(x, y, a, kj)
                else:
                    self.ex, self.ey, self.ea = x, y, a
            return True
        self.n_rejected += 1
        if self.first_rejection_t is None:
            self.first_rejection_t = t
        if self.suspect is None and self.fault is None:  # dead-reckon from the last accepted
            _s0, k0, x0, y0, a0 = self._acc[-1]
            self.ex, self.ey, self.ea = self._propagate(x0, y0, a0, k0)
        self.suspect = why
        if self._reject_since is None:
            self._reject_since = t
        if self.fault is None and t - self._reject_since >= self.params.confirm_s - 1e-9:
            self.fault = f"{why} for {t - self._reject_since:.2f} s"
            self.fault_t = t
        return False

    def check_silence(self, t: float) -> None:
        """Confirm a fault when rejections began ``confirm_s`` ago and nothing was accepted
        since (a source that delivers only rarely must not postpone the verdict)."""
        rs = self._reject_since
        if self.fault is None and rs is not None and t - rs >= self.params.confirm_s:
            self.fault = f"{self.suspect} for {t - rs:.2f} s"
            self.fault_t = t
