"""Terrain models: per-side longitudinal slip and lateral-drift gain as a function of the
robot's position. Asphalt (minimal slip) and soft soil (a seeded smooth spatial slip field of
varying intensity with differential slip between sides); users may pass any ``Terrain``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from vslam.errors import ControlError

__all__ = [
    "Asphalt",
    "IdealTerrain",
    "SmoothField",
    "SoftSoil",
    "Terrain",
    "TerrainName",
    "ground",
    "make_terrain",
    "rolling_factor",
]

TerrainName = Literal["asphalt", "soft-soil", "ideal"]


@runtime_checkable
class Terrain(Protocol):
    """What the robot asks the ground at a position ``xy`` (m): ``(slip_R, slip_L,
    lateral_drift_gain)``. Slip s is the longitudinal slip ratio (effective wheel speed is
    θ̇·(1 − s)); the drift gain k (s) gives a lateral body velocity v_y = −k·v·ω (outward)."""

    def slip(self, xy: NDArray[np.float64]) -> tuple[float, float, float]:
        """Return ``(slip_R, slip_L, lateral_drift_gain)`` at ``xy`` (2,)."""
        ...


def rolling_factor(terrain: Terrain, xy: NDArray[np.float64]) -> float:
    """Rolling resistance at ``xy`` relative to asphalt (multiplies
    ``RobotParams.rolling_load``), from the terrain's optional ``rolling_factor(xy)``
    method; 1.0 for terrains that do not define one (users' slip-only models)."""
    fn = getattr(terrain, "rolling_factor", None)
    return 1.0 if fn is None else float(fn(xy))


def ground(terrain: Terrain, xy: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """``(slip_R, slip_L, lateral_drift_gain, rolling_factor)`` at ``xy``: one fused
    evaluation when the terrain offers ``ground(xy)`` (the field terrains), else
    :meth:`Terrain.slip` plus :func:`rolling_factor`."""
    fn = getattr(terrain, "ground", None)
    if fn is not None:
        return fn(xy)
    s_r, s_l, k = terrain.slip(xy)
    return s_r, s_l, k, rolling_factor(terrain, xy)


class SmoothField:
    """A seeded smooth 2-D random field in [0, 1]: a sum of ``n_modes`` random plane cosines
    with wavelengths in ``wavelength_m`` squashed by tanh (a cheap stand-in for a Gaussian
    random field; smooth, deterministic per seed, evaluable anywhere)."""

    def __init__(
        self,
        rng: np.random.Generator,
        n_modes: int = 8,
        wavelength_m: tuple[float, float] = (4.0, 16.0),
    ) -> None:
        lam = rng.uniform(wavelength_m[0], wavelength_m[1], n_modes)
        ang = rng.uniform(0.0, 2.0 * np.pi, n_modes)
        self._k = (2.0 * np.pi / lam)[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        self._phase = rng.uniform(0.0, 2.0 * np.pi, n_modes)
        self._amp = rng.uniform(0.5, 1.0, n_modes)
        self._norm = float(np.sqrt(0.5 * np.sum(self._amp**2)))  # std of the raw sum

    def __call__(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Field value(s) in [0, 1] at ``xy`` (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        raw = np.cos(xy @ self._k.T + self._phase) @ self._amp / self._norm
        return 0.5 * (1.0 + np.tanh(raw))


@dataclass(frozen=True)
class IdealTerrain:
    """No slip and no drift: the kinematic model exactly (for tests and ablations)."""

    def slip(self, xy: NDArray[np.float64]) -> tuple[float, float, float]:
        """Always ``(0, 0, 0)``."""
        return 0.0, 0.0, 0.0

    def rolling_factor(self, xy: NDArray[np.float64]) -> float:
        """Asphalt-like rolling resistance (1.0)."""
        return 1.0


class _FieldTerrain:
    """Slip from a smooth field: base slip in ``slip_range``, relative side difference up to
    ±``differential``, drift gain in ``drift_range`` (s)."""

    def __init__(
        self,
        seed: int,
        slip_range: tuple[float, float],
        differential: float,
        drift_range: tuple[float, float],
        wavelength_m: tuple[float, float],
        rolling_range: tuple[float, float] = (1.0, 1.0),
    ) -> None:
        lo, hi = slip_range
        if not (0.0 < rolling_range[0] <= rolling_range[1]):
            raise ControlError(f"rolling_range: expected 0 < low <= high, got {rolling_range}")
        self.rolling_range = (float(rolling_range[0]), float(rolling_range[1]))
        if not (0.0 <= lo <= hi < 1.0):
            raise ControlError(f"slip_range: expected 0 <= low <= high < 1, got {slip_range}")
        if not (0.0 <= differential < 1.0):
            raise ControlError(f"differential: expected in [0, 1), got {differential}")
        if not (0.0 <= drift_range[0] <= drift_range[1]):
            raise ControlError(f"drift_range: expected 0 <= low <= high, got {drift_range}")
        rng = np.random.default_rng(seed)
        self.seed = seed
        self.slip_range = (float(lo), float(hi))
        self.differential = float(differential)
        self.drift_range = (float(drift_range[0]), float(drift_range[1]))
        self._base = SmoothField(rng, wavelength_m=wavelength_m)
        self._diff = SmoothField(rng, wavelength_m=wavelength_m)
        self._drift = SmoothField(rng, wavelength_m=wavelength_m)
        fields = (self._base, self._diff, self._drift)
        self._k_all = np.vstack([f._k for f in fields])
        self._ph_all = np.concatenate([f._phase for f in fields])
        n = self._base._amp.size
        self._w_all = np.zeros((3 * n, 3))
        for i, f in enumerate(fields):
            self._w_all[i * n : (i + 1) * n, i] = f._amp / f._norm

    def slip_field(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Vectorised slip: (..., 3) array of (slip_R, slip_L, drift_gain) at ``xy`` (..., 2)."""
        lo, hi = self.slip_range
        base = lo + (hi - lo) * self._base(xy)
        d = self.differential * (2.0 * self._diff(xy) - 1.0)
        dlo, dhi = self.drift_range
        drift = dlo + (dhi - dlo) * self._drift(xy)
        return np.stack([base * (1.0 + d), base * (1.0 - d), drift], axis=-1)

    def ground(self, xy: NDArray[np.float64]) -> tuple[float, float, float, float]:
        """``(slip_R, slip_L, lateral_drift_gain, rolling_factor)`` at ``xy`` (2,): one fused
        evaluation of the three fields (equal to :meth:`slip_field`); the rolling factor maps
        ``rolling_range`` by the base-slip field (deep, loose patches both slip and resist
        more)."""
        raw = np.cos(self._k_all @ np.asarray(xy, dtype=np.float64)[:2] + self._ph_all)
        fb, fd, fk = (0.5 * (1.0 + np.tanh(raw @ self._w_all))).tolist()
        lo, hi = self.slip_range
        base = lo + (hi - lo) * fb
        d = self.differential * (2.0 * fd - 1.0)
        dlo, dhi = self.drift_range
        rlo, rhi = self.rolling_range
        return base * (1.0 + d), base * (1.0 - d), dlo + (dhi - dlo) * fk, rlo + (rhi - rlo) * fb

    def slip(self, xy: NDArray[np.float64]) -> tuple[float, float, float]:
        """Return ``(slip_R, slip_L, lateral_drift_gain)`` at ``xy`` (2,)."""
        s_r, s_l, k, _ = self.ground(xy)
        return s_r, s_l, k

    def rolling_factor(self, xy: NDArray[np.float64]) -> float:
        """Rolling resistance relative to asphalt at ``xy`` (see :meth:`ground`)."""
        return self.ground(xy)[3]


class Asphalt(_FieldTerrain):
    """Asphalt: minimal, nearly uniform slip. Default base slip 0.1–0.3 % (±10 % between
    sides) and drift gain 0.0005–0.002 s. Why below the often-quoted 1–3 %: the lemniscate's
    low steady speeds need traction of about the rolling resistance (~1.5 % of the weight on
    asphalt), and large pneumatic tyres' slip stiffness (~10–15 per unit slip) makes that
    ~0.1–0.15 % slip, more in turns. Measured (wheels exactly at the path's inverse
    kinematics, no feedback, one lap): 0.3–0.8 % slip already gives max E 0.48 m > O, 0.1–0.3 %
    gives 0.17 m, and 1–3 % would give well over 1 m, contradicting the paper's asphalt run
    without NMPC."""

    def __init__(
        self,
        seed: int = 0,
        slip_range: tuple[float, float] = (0.001, 0.003),
        differential: float = 0.1,
        drift_range: tuple[float, float] = (0.0005, 0.002),
    ) -> None:
        super().__init__(seed, slip_range, differential, drift_range, (8.0, 30.0))


class SoftSoil(_FieldTerrain):
    """Soft soil: slip of varying intensity along the path, base 5–25 % from a seeded smooth
    field with 4–16 m wavelengths, up to ±25 % relative difference between sides (heading
    drift), lateral drift gain 0.05–0.15 s, and rolling resistance 2.5–4.5× asphalt's,
    highest where the slip is (sinkage: rolling-resistance coefficients of ~0.04–0.07 on
    soft or loose soil against ~0.015 on asphalt). With ``RobotParams.rolling_load`` = 0.12
    that is a straight-line drive load of 0.30–0.54, beyond the SDNN's training loads
    (0–0.33), so the pure SDNN policy undershoots there: the out-of-distribution condition
    the adaptive law is meant for."""

    def __init__(
        self,
        seed: int = 0,
        slip_range: tuple[float, float] = (0.05, 0.25),
        differential: float = 0.25,
        drift_range: tuple[float, float] = (0.05, 0.15),
        rolling_range: tuple[float, float] = (2.5, 4.5),
    ) -> None:
        super().__init__(
            seed, slip_range, differential, drift_range, (4.0, 16.0), rolling_range
        )


def make_terrain(name: str, seed: int = 0) -> Terrain:
    """Build a terrain by name: ``"asphalt"``, ``"soft-soil"`` (or ``"ideal"``: no slip)."""
    if name == "asphalt":
        return Asphalt(seed)
    if name == "soft-soil":
        return SoftSoil(seed)
    if name == "ideal":
        return IdealTerrain()
    raise ControlError(f"terrain: expected 'asphalt', 'soft-soil' or 'ideal', got {name!r}")
