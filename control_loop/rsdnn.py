"""RSDNN: the paper's low-level law (Section II-B) — SDNN feedforward plus a robust term and
an adaptive term scaled by the logarithmic safety barrier log²(O/(O−E)):

    u_i = u_SDNN(θ̇_i) − ½ ε_i e_i − γ_i e_i log²(O/(O−E)) χ̂_i
    χ̂̇_i = −δ_i χ̂_i + γ_i e_i² log²(O/(O−E)),      e_i = θ̇_msr,i − θ̇_i

Units: e_i in wheel rad/s, u_i in PMSM rpm, so ε_i is rpm per rad/s and γ_i·χ̂_i too
(χ̂ is dimensionless-by-choice, γ carries the units). With the default drive 1 rad/s of wheel
speed ≈ 1,500 rpm, so ε = 1,500 is a proportional loop gain of ½·ε·K ≈ 0.5. The SDNN itself
takes v = r·θ̇ (m/s), handled inside :class:`~control_loop.sdnn.SDNN`. E is clipped to
[0, O − e_clip] inside the log so the law stays finite; the supervisor handles E ≥ O."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from control_loop.actuator import DrivePair, DriveParams
from control_loop.plant import FloatArray, as_finite_vector, check_dt
from control_loop.sdnn import SDNN
from vslam.errors import ControlError

__all__ = [
    "RSDNN",
    "LowLevelController",
    "RsdnnGains",
    "StabilityConstants",
    "barrier_log2",
    "estimate_d_star",
]

log = logging.getLogger(__name__)


def barrier_log2(E: float, barrier: float, e_clip: float) -> float:
    """log²(O/(O−E)) for O = ``barrier``, with E clipped to [0, O − e_clip] (a NaN E counts
    as the clip value)."""
    if not math.isfinite(E) or barrier - e_clip < E:
        E = barrier - e_clip
    E = max(E, 0.0)
    lg = math.log(barrier / (barrier - E))
    return lg * lg


@dataclass(frozen=True)
class RsdnnGains:
    """Gains of the RSDNN law, per side (R, L); a scalar is accepted for both sides.

    ``epsilon`` (rpm per rad/s) robust term; ``gamma`` adaptive gain; ``delta`` (1/s) leakage
    of χ̂ (σ-modification; sets μ); ``chi0`` > 0 initial χ̂; ``barrier_O`` (m) the barrier;
    ``e_clip`` (m) how far below O the barrier's E is clipped; ``u_max`` rpm output limit
    (the drive's rated rpm). ``A`` (rpm per rad/s², the unknown drive 'gain' of Eq. (35),
    ≈ τ_eff/K with K ≈ 6.7e-4 rad/s per rpm and τ_eff ≈ 0.1 s) and ``kappa`` (< ε) are used
    only for the Lyapunov constants μ and ℓ, never by the law. ``ki`` (rpm per rad; default
    0 = the paper's law) adds an integral term −k_I∫e dt with conditional-integration
    anti-windup: not in the paper, an opt-in (see :class:`RSDNN` for why); the Lyapunov
    constants do not account for it.

    Defaults: the best of a grid (ε ∈ {500, 1000, 1500}, γ ∈ {100, 200, 400, 800},
    δ ∈ {0.1, 0.5, 2}) on the nominal 0.3 m/s step held for 40 s (long enough to expose the
    slow χ̂-driven gain drift that 15 s runs miss) by
    :func:`control_loop.actuation.tune_gains` (mean |e|, E = 0.2 m). The drive's
    hydraulic mode (≈ 2.9 Hz, ζ ≈ 0.14) limits the total proportional gain: ½ε + γL²χ̂
    above ≈ 1,000 rpm per rad/s oscillates (ε = 2,000 alone does)."""

    epsilon: tuple[float, float] = (1500.0, 1500.0)
    gamma: tuple[float, float] = (400.0, 400.0)
    delta: tuple[float, float] = (0.1, 0.1)
    chi0: tuple[float, float] = (0.1, 0.1)
    barrier_O: float = 0.4  # noqa: N815 - the paper's symbol O
    e_clip: float = 1e-3
    u_max: float = 3000.0
    A: tuple[float, float] = (150.0, 150.0)
    kappa: tuple[float, float] = (750.0, 750.0)
    ki: float = 0.0

    def __post_init__(self) -> None:
        for name in ("epsilon", "gamma", "delta", "chi0", "A", "kappa"):
            val = getattr(self, name)
            if isinstance(val, int | float):  # a scalar applies to both sides
                val = (float(val), float(val))
                object.__setattr__(self, name, val)
            else:
                val = tuple(float(x) for x in val)
                object.__setattr__(self, name, val)
            if len(val) != 2 or not all(math.isfinite(x) and x > 0 for x in val):
                raise ControlError(f"RsdnnGains.{name}: expected two finite values > 0, got {val}")
        if not all(k < e for k, e in zip(self.kappa, self.epsilon, strict=True)):
            raise ControlError("RsdnnGains.kappa: expected kappa_i < epsilon_i (Section V)")
        if not (self.barrier_O > 0 and 0 < self.e_clip < self.barrier_O):
            raise ControlError("RsdnnGains.barrier_O/e_clip: expected O > 0 and 0 < e_clip < O")
        if not self.u_max > 0:
            raise ControlError(f"RsdnnGains.u_max: expected > 0, got {self.u_max}")
        if not (math.isfinite(self.ki) and self.ki >= 0):
            raise ControlError(f"RsdnnGains.ki: expected a finite value >= 0, got {self.ki}")


@dataclass(frozen=True)
class StabilityConstants:
    """μ and ℓ of V̄̇ ≤ −μV̄ + ℓ (Section V) for the given gains and disturbance bound d*."""

    mu: float
    ell: float
    d_star: tuple[float, float]


class LowLevelController:
    """Interface shared by RSDNN and the baselines: wheel-speed reference and measurement
    (rad/s, (θ̇_R, θ̇_L)), pose error E (m) and dt (s) in, PMSM rpm (2,) out."""

    def command(
        self, theta_dot_ref: ArrayLike, theta_dot_meas: ArrayLike, E: float, dt: float
    ) -> FloatArray:
        """Return the PMSM rpm command (2,): the inputs checked once here (ControlError for a
        wrong shape, a NaN/Inf or dt ≤ 0), then :meth:`control_law` on them."""
        ref = as_finite_vector(theta_dot_ref, 2, "theta_dot_ref")
        meas = as_finite_vector(theta_dot_meas, 2, "theta_dot_meas")
        return self.control_law(ref, meas, E, check_dt(dt))

    def control_law(self, ref: FloatArray, meas: FloatArray, E: float, dt: float) -> FloatArray:
        """The controller's law on checked inputs: rpm (2,) for wheel speeds ``ref``/``meas``."""
        raise NotImplementedError

    def reset(self) -> None:
        """Reset internal (adaptive) state."""


class RSDNN(LowLevelController):
    """The robust SDNN policy. ``adaptive=False`` is config (2) "NMPC + SDNN without the
    adaptive law": the pure SDNN feedforward u = u_SDNN(θ̇). Why pure: the paper introduces
    the ε and χ̂ terms together as the augmentation of the trained policy (Eq. (39)) and
    calls the ablation "the trained SDNN control policy"; ``robust_only=True`` with
    ``adaptive=False`` keeps the ε term for those who want that ablation instead.

    Why ``gains.ki`` exists (measured, asphalt, config "no-nmpc", one lap, truth poses): the
    proportional law leaves 5–10 % wheel-speed error under the skid-steer turning load
    (its gain is capped near 1,000 rpm per rad/s by the drive's 3 Hz hydraulic mode), and
    without pose feedback that integrates to E ≥ O after 60 s; with k_I = 1,000 the lap
    completes (max E 0.20 m, wheel RMSE 0.004 rad/s). The closed-loop scenarios therefore use
    k_I = 1,000 by default (:data:`control_loop.scenarios.CLOSED_LOOP_GAINS`); the class
    default stays the paper's law."""

    def __init__(
        self,
        sdnn: SDNN,
        gains: RsdnnGains | None = None,
        adaptive: bool = True,
        robust_only: bool = False,
    ) -> None:
        self.sdnn = sdnn
        self.gains = gains if gains is not None else RsdnnGains()
        self.adaptive = adaptive
        self.robust_only = robust_only
        g = self.gains
        self._eps = np.asarray(g.epsilon)
        self._gam = np.asarray(g.gamma)
        self._del = np.asarray(g.delta)
        self.chi_hat: FloatArray = np.asarray(g.chi0, dtype=np.float64).copy()
        self.last_feedforward: FloatArray = np.zeros(2)
        self._dt_cached = -1.0
        self._decay = np.ones(2)
        self._gain = np.zeros(2)
        self.integral: FloatArray = np.zeros(2)
        self._L2_held = 0.0

    def reset(self) -> None:
        """χ̂ back to χ̂₀ (and the optional integral to 0)."""
        self.chi_hat = np.asarray(self.gains.chi0, dtype=np.float64).copy()
        self.integral = np.zeros(2)
        self._L2_held = 0.0

    def control_law(self, ref: FloatArray, meas: FloatArray, E: float, dt: float) -> FloatArray:
        """One control step; updates χ̂ (exact exponential integration over ``dt``, so χ̂
        stays positive) after computing u with the current χ̂. An E that is not finite or
        is at/over the barrier (the supervisor is braking) is not trusted: the barrier term
        keeps its last value and neither χ̂ nor the integral integrate (otherwise log² at
        the clip would multiply the gain by ~40 and drive the wheels hard while braking)."""
        u_ff = self.sdnn.rpm_for_wheel_speed(ref)
        self.last_feedforward = u_ff
        u_max = self.gains.u_max
        if not self.adaptive and not self.robust_only:
            return np.minimum(np.maximum(u_ff, -u_max), u_max)
        e = meas - ref
        u = u_ff - 0.5 * self._eps * e
        e_pose = float(E)
        trusted = math.isfinite(e_pose) and e_pose < self.gains.barrier_O
        if self.adaptive:
            if trusted:
                L2 = barrier_log2(e_pose, self.gains.barrier_O, self.gains.e_clip)
                self._L2_held = L2
            else:
                L2 = self._L2_held
            u = u - self._gam * e * L2 * self.chi_hat
            if trusted:
                if dt != self._dt_cached:
                    self._decay = np.exp(-self._del * dt)
                    self._gain = (1.0 - self._decay) / self._del
                    self._dt_cached = dt
                self.chi_hat = (self.chi_hat * self._decay
                                + (self._gam * L2) * (e * e) * self._gain)
        ki = self.gains.ki
        if ki > 0.0 and not trusted:
            u = u - ki * self.integral
        elif ki > 0.0:
            u = u - ki * self.integral
            # conditional integration: hold the integral while the output is saturated
            # in the direction the error would push it further
            sat = ((u >= u_max) & (e < 0.0)) | ((u <= -u_max) & (e > 0.0))
            self.integral = np.where(sat, self.integral, self.integral + e * dt)
        return np.minimum(np.maximum(u, -u_max), u_max)

    def lyapunov_value(self, e: ArrayLike, chi_hat: ArrayLike | None = None) -> float:
        """V̄ = A_R/2 e_R² + A_L/2 e_L² + ½χ̂_R² + ½χ̂_L² (Section V)."""
        e = np.asarray(e, dtype=np.float64)
        chi = self.chi_hat if chi_hat is None else np.asarray(chi_hat, dtype=np.float64)
        A = np.asarray(self.gains.A)
        return float(0.5 * np.sum(A * e * e) + 0.5 * np.sum(chi * chi))

    def stability_constants(self, d_star: ArrayLike) -> StabilityConstants:
        """μ = min[A_R⁻¹(ε_R−κ_R), A_L⁻¹(ε_L−κ_L), δ_R, δ_L], ℓ = Σ d*_i²/(2κ_i) for the
        disturbance bound ``d_star`` (rpm, (2,); see :func:`estimate_d_star`)."""
        d = as_finite_vector(d_star, 2, "d_star")
        g = self.gains
        A, k = np.asarray(g.A), np.asarray(g.kappa)
        mu = float(min(*((self._eps - k) / A), *self._del))
        ell = float(np.sum(d * d / (2.0 * k)))
        return StabilityConstants(mu, ell, (float(d[0]), float(d[1])))


def estimate_d_star(
    sdnn: SDNN,
    drive_params: DriveParams | None = None,
    loads: tuple[float, float] = (0.0, 1.0),
    speed_range: tuple[float, float] = (0.05, 1.6),
    viscosity_factors: tuple[float, ...] = (1.0,),
) -> FloatArray:
    """A static bound d*_i (rpm) on the SDNN's modelling error: the largest |rpm the drive
    needs − u_SDNN| over wheel speeds in ``speed_range`` (rad/s), loads in ``loads`` and the
    given viscosity factors, from the drive's steady-state map (transient terms excluded)."""
    dp = drive_params if drive_params is not None else DriveParams()
    speeds = np.linspace(speed_range[0], speed_range[1], 80)
    rpm_grid = np.linspace(0.0, dp.rated_rpm, 6001)
    worst = np.zeros(2)
    for vf in viscosity_factors:
        drive = DrivePair(dp.with_conditions(viscosity_factor=vf))
        for load in np.linspace(loads[0], loads[1], 6):
            w = drive.steady_state_wheel_speed(rpm_grid[:, None], load)  # (G, 2) monotone
            for side in range(2):
                needed = np.interp(speeds, w[:, side], rpm_grid)
                ok = speeds < w[-1, side]
                err = np.abs(needed - sdnn.rpm_for_wheel_speed(speeds))[ok]
                if err.size:
                    worst[side] = max(worst[side], float(err.max()))
    return worst
