"""Baseline low-level controllers the paper compares against (Table III), with RSDNN's
interface ``command(θ̇_ref, θ̇_msr, E, dt) -> rpm (2,)``:

* :class:`ModelFreeRAC` — model-free robust adaptive control: no drive model at all; a
  robust gain (or bound) adapted from the error with σ-modification, no integral action.
* :class:`ModelBasedRAC` — model-based robust adaptive control augmented with a neural
  network: a nominal *linear* drive model from the datasheet (displacements, gear ratio) as
  feedforward, an RBF network adapted online for what the linear model misses, and robust
  feedback.

Both ignore E (they have no safety barrier); e = θ̇_msr − θ̇_ref in rad/s, u in rpm.

Structure choices (for a fair Table III): each keeps what its cited design has and nothing
more. The model-based RAC's RBF weights, adapted by φ(θ̇_ref)·e with slow σ-leakage, act as
an integrator at a fixed operating point — that is inherent to NN adaptive control and is
kept, so it drives the true steady-state error to ≈ 0 (only the sensor noise floor remains
in the reading). The model-free RAC adapts a bound (or gain) with leakage and has no
integral action (an input estimate û is opt-in); its steady-state error is set by the
leakage balance δ_ρ·u_needed/γ_ρ, since the drive's lightly damped hydraulic mode forbids
the high gains that would shrink it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control_loop.actuator import RPM_TO_RAD_S, DriveParams
from control_loop.plant import FloatArray
from control_loop.rsdnn import LowLevelController
from vslam.errors import ControlError

__all__ = ["ModelBasedRAC", "ModelBasedRacGains", "ModelFreeRAC", "ModelFreeRacGains"]


def _exp_update(x: FloatArray, drive: FloatArray, leak: float, dt: float) -> FloatArray:
    """Exact step of ẋ = −leak·x + drive over dt (drive held constant)."""
    if leak <= 0.0:
        return x + drive * dt
    d = np.exp(-leak * dt)
    return x * d + drive * (1.0 - d) / leak


@dataclass(frozen=True)
class ModelFreeRacGains:
    """Model-free RAC, after the cited design [shahna2025model] (the same authors' subsystem
    robust adaptive law that RSDNN augments with its SDNN): no model, no feedforward,

    * ``robust="bound"`` (default): u = −k e − ρ̂ tanh(e/φ), ρ̂̇ = γ_ρ|e| − δ_ρ ρ̂ — an
      adapted bound on the unknown input, applied through a smoothed sign (boundary layer
      φ rad/s), with σ-modification leakage δ_ρ;
    * ``robust="gain"``: u = −(k + ρ̂)e, ρ̂̇ = γ_ρ e² − δ_ρ ρ̂ — an adaptive proportional
      gain (the form of RSDNN's χ̂ law without the SDNN or the barrier).

    ρ̂ ≥ 0 (k in rpm per rad/s; ρ̂ in rpm for "bound", rpm per rad/s for "gain"). Neither
    form has integral action: the cited design adapts a bound/gain with leakage, which is
    why the paper finds it needs "stronger adaptation to compensate for unknown dynamics".
    Its steady-state error follows from the leakage: ρ̂ must settle at the ≈ 900 rpm the
    step needs, so mean|e| ≈ δ_ρ·900/γ_ρ (≈ 0.022 rad/s with the defaults); raising γ_ρ/δ_ρ
    lowers it until the switching term excites the drive's 2.9 Hz hydraulic mode (measured:
    γ_ρ = 2000 with δ_ρ = 0.02, or 5000 with 0.05, already limit-cycles at ±0.3 rad/s).
    The "gain" form cannot track this drive at all (tuned IAE 0.28 rad/s on a 0.6 rad/s
    step): a proportional gain above ≈ 1,000 rpm per rad/s (loop gain ≈ 0.7) destabilises
    the hydraulic mode, so the feedback can never supply 900 rpm at a small error — which
    contradicts the paper's observation that all four controllers tracked; hence not the
    default. ``gamma_u`` > 0 opts into an extra σ-modified input estimate
    û̇ = −γ_u e − σ_u û added to u — with σ_u ≈ 0 that is integral action (a PI
    controller), which the cited design does not have (the previous default used
    γ_u = 8000, σ_u = 0.01 and reached ≈ 0 steady-state error; kept only as an option).

    Defaults: best of :data:`control_loop.actuation.TUNING_GRIDS` ["model-free-rac"] (with
    ``robust="bound"``) by :func:`control_loop.actuation.tune_gains` on the nominal
    condition (15 s runs, default sensor model: IAE/T 0.050 rad/s), the same procedure as
    every other controller in Table III; the optimum is interior (γ_ρ, δ_ρ either way
    oscillate or lag)."""

    k: float = 700.0
    gamma_rho: float = 2000.0
    delta_rho: float = 0.05
    robust: str = "bound"
    phi: float = 0.002
    gamma_u: float = 0.0
    sigma_u: float = 0.01
    u_max: float = 3000.0

    def __post_init__(self) -> None:
        for name in ("k", "gamma_u", "sigma_u", "gamma_rho", "delta_rho", "u_max"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val >= 0):
                raise ControlError(f"ModelFreeRacGains.{name}: expected finite >= 0, got {val}")
        if self.robust not in ("gain", "bound"):
            raise ControlError(
                f"ModelFreeRacGains.robust: expected 'gain' or 'bound', got {self.robust!r}"
            )
        if not (np.isfinite(self.phi) and self.phi > 0):
            raise ControlError(f"ModelFreeRacGains.phi: expected finite > 0, got {self.phi}")


class ModelFreeRAC(LowLevelController):
    """Model-free robust adaptive controller (no knowledge of the drive)."""

    def __init__(self, gains: ModelFreeRacGains | None = None) -> None:
        self.gains = gains if gains is not None else ModelFreeRacGains()
        self.u_hat = np.zeros(2)
        self.rho_hat = np.zeros(2)

    def reset(self) -> None:
        """Zero the adaptive states."""
        self.u_hat[:] = 0.0
        self.rho_hat[:] = 0.0

    def control_law(self, ref: FloatArray, meas: FloatArray, E: float, dt: float) -> FloatArray:
        """One control step (E is ignored: no barrier)."""
        g = self.gains
        e = meas - ref
        if g.robust == "gain":
            u = self.u_hat - (g.k + self.rho_hat) * e
            drive = g.gamma_rho * e * e
        else:
            u = self.u_hat - g.k * e - self.rho_hat * np.tanh(e / g.phi)
            drive = g.gamma_rho * np.abs(e)
        if g.gamma_u > 0.0:
            self.u_hat = np.clip(
                _exp_update(self.u_hat, -g.gamma_u * e, g.sigma_u, dt), -g.u_max, g.u_max
            )
        self.rho_hat = np.maximum(_exp_update(self.rho_hat, drive, g.delta_rho, dt), 0.0)
        return np.clip(u, -g.u_max, g.u_max)


@dataclass(frozen=True)
class ModelBasedRacGains:
    """Model-based RAC + RBF NN: u = θ̇_ref/K_nom − k e + Ŵᵀφ(θ̇_ref),
    Ŵ̇ = −Γ φ(θ̇_ref) e − σ Ŵ; Gaussian RBFs with ``n_centres`` centres over
    ``centre_range`` (rad/s) and width ``width`` (rad/s). Defaults: best of the grid
    k ∈ {0, 100, 250, 500, 750, 900}, Γ ∈ {300, 1000, 2000, 3000, 5000, 10000} on the
    nominal step (15 s, then 40 s runs) by ``tune_gains``; σ = 0.01."""

    k: float = 100.0
    Gamma: float = 3000.0
    sigma: float = 0.01
    n_centres: int = 13
    centre_range: tuple[float, float] = (-2.0, 2.0)
    width: float = 0.3
    u_max: float = 3000.0

    def __post_init__(self) -> None:
        for name in ("k", "Gamma", "sigma", "width", "u_max"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val >= 0):
                raise ControlError(f"ModelBasedRacGains.{name}: expected finite >= 0, got {val}")
        if self.n_centres < 2 or not self.centre_range[0] < self.centre_range[1]:
            raise ControlError("ModelBasedRacGains: expected n_centres >= 2 and a valid range")


class ModelBasedRAC(LowLevelController):
    """Model-based robust adaptive controller with an RBF neural network. The nominal model
    is the drive's datasheet ratio θ̇ = K_nom·rpm, K_nom = D_p/(motors·D_m·gear)·2π/60 —
    no leakage, deadband, droop or load: those are left to the RBF term and feedback."""

    def __init__(
        self, drive_params: DriveParams | None = None, gains: ModelBasedRacGains | None = None
    ) -> None:
        dp = drive_params if drive_params is not None else DriveParams()
        self.gains = gains if gains is not None else ModelBasedRacGains()
        self.k_nom = dp.ideal_ratio * RPM_TO_RAD_S  # rad/s of wheel per rpm
        g = self.gains
        self.centres = np.linspace(g.centre_range[0], g.centre_range[1], g.n_centres)
        self.W = np.zeros((2, g.n_centres))

    def reset(self) -> None:
        """Zero the RBF weights."""
        self.W[:] = 0.0

    def _phi(self, x: FloatArray) -> FloatArray:
        return np.exp(-0.5 * ((x[:, None] - self.centres[None, :]) / self.gains.width) ** 2)

    def control_law(self, ref: FloatArray, meas: FloatArray, E: float, dt: float) -> FloatArray:
        """One control step (E is ignored: no barrier)."""
        g = self.gains
        e = meas - ref
        phi = self._phi(ref)
        u = ref / self.k_nom - g.k * e + np.sum(self.W * phi, axis=1)
        self.W = _exp_update(self.W, -g.Gamma * phi * e[:, None], g.sigma, dt)
        return np.clip(u, -g.u_max, g.u_max)
