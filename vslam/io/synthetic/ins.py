"""GNSS/INS emulation: the paper's Trimble BD992-INS reference with its quoted accuracy.

Errors are applied to the robot base pose (the INS frame) and carried to the left camera
through the rigid mount, so the camera's INS trajectory is what the tuner scores against.
Each error channel is a stationary first-order Gauss–Markov process (``tau`` = 0: white) with
the quoted accuracy: 0.05 m horizontal (RMS of the 2-D error, as GNSS datasheets quote it, so
0.035 m per axis), 0.03 m vertical, 0.10° roll and pitch, 0.09° heading (1σ). This one model
serves both the synthetic sequences and the closed loop's INS pose source.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from vslam.arrays import F64
from vslam.errors import SequenceError
from vslam.trajectory import Trajectory

__all__ = ["InsNoise", "gauss_markov", "ins_base_errors", "ins_camera_trajectory"]


@dataclass(frozen=True)
class InsNoise:
    """Accuracy of the emulated INS and the correlation time ``tau`` of its errors (s):
    ``sigma_horizontal`` is the horizontal RMS (2-D), the others are 1σ per axis."""

    sigma_horizontal: float = 0.05
    sigma_vertical: float = 0.03
    sigma_roll_pitch_deg: float = 0.10
    sigma_heading_deg: float = 0.09
    tau: float = 0.0

    def __post_init__(self) -> None:
        vals = (self.sigma_horizontal, self.sigma_vertical, self.sigma_roll_pitch_deg,
                self.sigma_heading_deg, self.tau)
        if not all(math.isfinite(v) and v >= 0 for v in vals):
            raise SequenceError(f"INS noise parameters must be finite and >= 0, got {self}")

    def sigmas(self) -> F64:
        """(6,) 1σ of (x, y, z [m], roll, pitch, heading [rad])."""
        rp = math.radians(self.sigma_roll_pitch_deg)
        h = self.sigma_horizontal / math.sqrt(2.0)
        return np.array([h, h, self.sigma_vertical, rp, rp, math.radians(self.sigma_heading_deg)])


def gauss_markov(rng: np.random.Generator, n: int, dims: int, dt: float, tau: float) -> F64:
    """(n, dims) unit-variance stationary first-order Gauss–Markov samples (white if tau = 0)."""
    w = rng.standard_normal((n, dims))
    if tau <= 0 or n == 0:
        return w
    phi = math.exp(-dt / tau)
    q = math.sqrt(1.0 - phi * phi)
    out = np.empty_like(w)
    out[0] = w[0]
    # A first-order recursive filter: scipy.signal.lfilter runs it in C per column.
    from scipy.signal import lfilter

    zi = (phi * w[0])[None, :]
    out[1:] = lfilter([q], [1.0, -phi], w[1:], axis=0, zi=zi)[0]
    return out


def ins_base_errors(n: int, rate: float, noise: InsNoise, seed: int) -> F64:
    """(n, 6) error samples (dx, dy, dz, droll, dpitch, dheading) at ``rate`` Hz, seeded."""
    if rate <= 0:
        raise SequenceError(f"INS rate must be > 0 Hz, got {rate}")
    rng = np.random.default_rng([int(seed), 5150])
    return gauss_markov(rng, n, 6, 1.0 / rate, noise.tau) * noise.sigmas()[None, :]


def ins_camera_trajectory(
    base_mats: F64, timestamps: F64, T_base_cam: F64, noise: InsNoise, seed: int,
    rate: float,
) -> Trajectory:
    """Left-camera trajectory as the INS reports it: noisy base pose · rigid mount.

    Position errors are added in the world frame; attitude errors perturb the base attitude as
    ``R_z(dψ) · R_wb · R_x(dφ) R_y(dθ)`` (heading about world up, roll/pitch about body axes).
    """
    n = base_mats.shape[0]
    err = ins_base_errors(n, rate, noise, seed)
    noisy = np.array(base_mats, dtype=np.float64, copy=True)
    noisy[:, :3, 3] += err[:, :3]
    r_head = Rotation.from_euler("z", err[:, 5:6])
    r_rp = Rotation.from_euler("xy", err[:, 3:5])
    r_wb = Rotation.from_matrix(np.array(base_mats[:, :3, :3]))
    noisy[:, :3, :3] = (r_head * r_wb * r_rp).as_matrix()
    return Trajectory.from_matrices(timestamps, noisy @ T_base_cam, name="ins")
