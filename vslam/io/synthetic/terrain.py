"""Rough ground under the robot: a seeded height field and the 6-DoF body pose it gives.

The height field is a sum of plane waves (wavelengths log-uniform in [wl_min, wl_max],
amplitude ∝ wavelength, i.e. a road-like PSD ∝ n⁻², scaled to the RMS asked for) plus round
stones (cosine bumps) and two ruts along x. The rigid body stands on its four wheel contacts
(wheelbase × track, the closed loop's RobotParams defaults 1.8 m × 1.8 m, copied as numbers so
``vslam`` does not import ``control_loop``): heave is the mean contact height, pitch comes from
the front/rear and roll from the left/right mean heights. Rig vibration (drive and engine,
10–30 Hz) is added on top as small sinusoids in heave, roll and pitch.

The renderer keeps the ground a plane (every draw is one planar warp); the height field moves
the cameras, not the scene. That keeps images and ground truth exactly consistent (the camera
pose is the truth) at the cost of wheels that "sink" into the drawn plane by a few cm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from vslam.arrays import F64
from vslam.errors import SequenceError

__all__ = ["HeightField", "TerrainParams", "VibrationParams", "body_poses", "contact_points",
           "vibration"]


#: Wheel geometry of the paper's robot (control_loop.robot.RobotParams defaults), metres.
WHEELBASE = 1.8
TRACK = 1.8


@dataclass(frozen=True)
class TerrainParams:
    """Ground roughness: ``rms`` (m) of the wave part over ``wl_min``–``wl_max`` (m); ``stones``
    per m² of height ``stone_height`` (m) and radius ``stone_radius`` (m); ``rut_depth`` (m) of
    two ruts 1.8 m apart along world x (0 = none); ``seed``."""

    rms: float = 0.0
    wl_min: float = 0.5
    wl_max: float = 5.0
    stones: float = 0.0
    stone_height: float = 0.04
    stone_radius: float = 0.15
    rut_depth: float = 0.0
    seed: int = 0
    waves: int = 48

    def __post_init__(self) -> None:
        vals = (self.rms, self.wl_min, self.wl_max, self.stones, self.stone_height,
                self.stone_radius, self.rut_depth)
        if not all(math.isfinite(v) and v >= 0 for v in vals):
            raise SequenceError(f"terrain parameters must be finite and >= 0, got {self}")
        if not 0 < self.wl_min <= self.wl_max:
            raise SequenceError(f"terrain wavelengths need 0 < wl_min <= wl_max, got {self}")
        if self.rms > 0.5 or self.stone_height > 0.5 or self.rut_depth > 0.5:
            raise SequenceError(f"terrain heights must be <= 0.5 m (cm-scale roughness): {self}")

    @property
    def active(self) -> bool:
        """True when the ground is not flat."""
        return self.rms > 0 or (self.stones > 0 and self.stone_height > 0) or self.rut_depth > 0


class HeightField:
    """z(x, y) of the ground (m), vectorised; deterministic per ``params.seed``.

    Stones are laid out on a 2 m cell lattice (one candidate stone per cell, kept with
    probability ``stones`` · 4 m²), evaluated from the query's own and neighbouring cells, so
    the field is defined everywhere without a site extent.
    """

    CELL = 2.0

    def __init__(self, params: TerrainParams) -> None:
        self.params = params
        p = params
        rng = np.random.default_rng([p.seed, 7707])
        n = p.waves
        lam = np.exp(rng.uniform(math.log(p.wl_min), math.log(p.wl_max), n))
        if p.wl_min == p.wl_max:
            lam = np.full(n, p.wl_min)
        ang = rng.uniform(0.0, math.pi, n)
        amp = lam / math.sqrt(float(np.sum(lam ** 2)) / 2.0) * p.rms  # Σ a²/2 = rms²
        self.k = np.column_stack([np.cos(ang), np.sin(ang)]) * (2 * math.pi / lam)[:, None]
        self.amp = amp
        self.phase = rng.uniform(0.0, 2 * math.pi, n)
        self.wavelengths = lam

    def __call__(self, x: ArrayLike, y: ArrayLike) -> F64:
        """Heights at points (x, y) (any matching shapes)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        p = self.params
        z = np.zeros(np.broadcast(x, y).shape)
        if p.rms > 0:
            xf, yf = np.broadcast_to(x, z.shape).ravel(), np.broadcast_to(y, z.shape).ravel()
            # Chunk so the (points × waves) phase matrix stays small.
            out = np.empty(xf.shape[0])
            for a in range(0, xf.shape[0], 65536):
                ph = np.outer(xf[a:a + 65536], self.k[:, 0]) + np.outer(yf[a:a + 65536],
                                                                       self.k[:, 1])
                out[a:a + 65536] = np.sin(ph + self.phase) @ self.amp
            z += out.reshape(z.shape)
        if p.stones > 0 and p.stone_height > 0:
            z += self._stones(x, y)
        if p.rut_depth > 0:
            # Two ruts 1.8 m apart, 0.35 m wide (cosine profile), along world x.
            d = np.minimum(np.abs(y - 0.5 * TRACK), np.abs(y + 0.5 * TRACK))
            z -= p.rut_depth * np.where(d < 0.35, 0.5 * (1 + np.cos(math.pi * d / 0.35)), 0.0)
        return z

    def _stones(self, x: F64, y: F64) -> F64:
        """Cosine bumps of the stones in the query's own and eight neighbouring cells."""
        p = self.params
        c = self.CELL
        shape = np.broadcast(x, y).shape
        # Axis 0 runs over the nine neighbour offsets, so each hash is one vectorised call.
        off = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int64)
        pad = (slice(None),) + (None,) * len(shape)
        ix = np.floor(x / c).astype(np.int64)[None] + off[:, 0][pad]
        iy = np.floor(y / c).astype(np.int64)[None] + off[:, 1][pad]
        u = [_hash01(ix, iy, p.seed, k) for k in range(4)]
        keep_p = min(1.0, p.stones * c * c)
        h = p.stone_height * (0.5 + u[2]) * (u[3] < keep_p)
        d = np.hypot(x - (ix + u[0]) * c, y - (iy + u[1]) * c)
        r = p.stone_radius
        bumps = h * np.where(d < r, 0.5 * (1 + np.cos(math.pi * d / r)), 0.0)
        z = np.zeros(shape)
        for b in bumps:  # summed in the neighbour order of the per-cell definition
            z += b
        return z


def _hash01(ix: NDArray[np.int64], iy: NDArray[np.int64], seed: int, k: int) -> F64:
    """Deterministic uniform [0, 1) per integer cell (a SplitMix64-style integer hash)."""
    with np.errstate(over="ignore"):
        h = (ix.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
             ^ iy.astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
             ^ np.uint64((seed * 1000003 + k * 7919 + 1) & 0xFFFFFFFFFFFF))
        h ^= h >> np.uint64(31)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(29)
        h *= np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(32)
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def contact_points(x: ArrayLike, y: ArrayLike, yaw: ArrayLike, wheelbase: float = WHEELBASE,
                   track: float = TRACK) -> tuple[F64, F64]:
    """(N,4) world x and y of the wheel contacts: front-left, front-right, rear-left,
    rear-right, for base poses (x, y, yaw) with the base at the wheels' centre."""
    x, y, yaw = (np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (x, y, yaw))
    fx = np.array([1, 1, -1, -1]) * 0.5 * wheelbase
    fy = np.array([1, -1, 1, -1]) * 0.5 * track
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return x[:, None] + c * fx - s * fy, y[:, None] + s * fx + c * fy


def body_poses(x: ArrayLike, y: ArrayLike, yaw: ArrayLike, field: HeightField | None,
               wheelbase: float = WHEELBASE, track: float = TRACK,
               vib: F64 | None = None) -> F64:
    """(N,4,4) base poses on the height field: heave = mean contact height, pitch from the
    front/rear means (front up = nose up = negative pitch about base y), roll from the
    left/right means (left up = positive roll about base x); ``vib`` (N,3) adds
    (heave m, roll rad, pitch rad). R = R_z(yaw) R_y(pitch) R_x(roll)."""
    x, y, yaw = (np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (x, y, yaw))
    n = x.shape[0]
    if field is not None:
        cx, cy = contact_points(x, y, yaw, wheelbase, track)
        h = field(cx, cy)
        heave = h.mean(axis=1)
        pitch = np.arctan2(0.5 * (h[:, 2] + h[:, 3]) - 0.5 * (h[:, 0] + h[:, 1]), wheelbase)
        roll = np.arctan2(0.5 * (h[:, 0] + h[:, 2]) - 0.5 * (h[:, 1] + h[:, 3]), track)
    else:
        heave, pitch, roll = np.zeros(n), np.zeros(n), np.zeros(n)
    if vib is not None:
        heave, roll, pitch = heave + vib[:, 0], roll + vib[:, 1], pitch + vib[:, 2]
    out = np.zeros((n, 4, 4))
    out[:, :3, :3] = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])).as_matrix()
    out[:, 0, 3], out[:, 1, 3], out[:, 2, 3] = x, y, heave
    out[:, 3, 3] = 1.0
    return out


@dataclass(frozen=True)
class VibrationParams:
    """Rig vibration: ``amp_deg`` (roll/pitch amplitude, deg) and ``amp_m`` (heave, m) split
    over three sinusoids at ``freqs_hz`` with seeded phases (0 = no vibration)."""

    amp_deg: float = 0.0
    amp_m: float = 0.0
    freqs_hz: tuple[float, ...] = (11.0, 17.5, 26.0)
    seed: int = 0

    def __post_init__(self) -> None:
        if not (0 <= self.amp_deg <= 2.0 and 0 <= self.amp_m <= 0.05):
            raise SequenceError(f"vibration amplitude must be in [0, 2] deg and [0, 0.05] m, "
                                f"got {self.amp_deg} deg, {self.amp_m} m")

    @property
    def active(self) -> bool:
        """True when the rig vibrates."""
        return self.amp_deg > 0 or self.amp_m > 0


def vibration(t: ArrayLike, params: VibrationParams) -> F64:
    """(N,3) vibration (heave m, roll rad, pitch rad) at times ``t`` (s), smooth in t."""
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    rng = np.random.default_rng([params.seed, 3131])
    f = np.asarray(params.freqs_hz, dtype=np.float64)
    ph = rng.uniform(0, 2 * math.pi, (3, f.size))
    w = rng.uniform(0.5, 1.0, (3, f.size))
    w /= np.sqrt((w ** 2).sum(axis=1, keepdims=True))  # per channel: amplitude = RMS·√2
    amp = np.array([params.amp_m, math.radians(params.amp_deg), math.radians(params.amp_deg)])
    s = np.sin(2 * math.pi * t[:, None, None] * f[None, None, :] + ph[None])
    return (s * w[None]).sum(axis=2) * amp[None, :]
