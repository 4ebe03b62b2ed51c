"""INS emulation: error statistics match the paper's BD992-INS σ's; seeded; carried to camera."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.io.synthetic.ins import InsNoise, ins_base_errors, ins_camera_trajectory
from vslam.io.synthetic.paths import lemniscate
from vslam.io.synthetic.rig import CameraMount

H = 0.05 / math.sqrt(2)  # 0.05 m horizontal RMS -> per axis
SIGMAS = [H, H, 0.03, math.radians(0.10), math.radians(0.10), math.radians(0.09)]


def _recover(noise: InsNoise, seed: int = 4) -> np.ndarray:
    """Errors seen in the camera INS trajectory, mapped back to the base (independent path)."""
    p = lemniscate(laps=2.0)
    m = CameraMount()
    base = p.base_matrices()
    ins = ins_camera_trajectory(base, p.timestamps, m.T_base_cleft(), noise, seed, 20.0)
    base_ins = ins.matrices() @ np.linalg.inv(m.T_base_cleft())
    dpos = base_ins[:, :3, 3] - base[:, :3, 3]
    # Attitude error: R_noisy = Rz(dψ) R_wb Rx(dφ) Ry(dθ)  ⇒ solve for the three angles.
    r_err = Rotation.from_matrix(base_ins[:, :3, :3]) * Rotation.from_matrix(base[:, :3, :3]).inv()
    dpsi = r_err.as_euler("zyx")[:, 0]
    r_body = Rotation.from_euler("z", -dpsi[:, None]) * Rotation.from_matrix(base_ins[:, :3, :3])
    r_body = Rotation.from_matrix(base[:, :3, :3]).inv() * r_body
    rp = r_body.as_euler("xyz")[:, :2]
    return np.column_stack([dpos, rp, dpsi])


def test_white_noise_matches_sigmas() -> None:
    err = _recover(InsNoise())
    assert err.shape[0] == 7925
    std = err.std(axis=0)
    # 7925 samples: the std estimate has ~0.8 % relative error (1σ); allow 5 %.
    np.testing.assert_allclose(std, SIGMAS, rtol=0.05)
    assert (np.abs(err.mean(axis=0)) < 4 * np.array(SIGMAS) / np.sqrt(7925)).all()
    # White: neighbouring samples uncorrelated.
    rho = np.corrcoef(err[:-1, 0], err[1:, 0])[0, 1]
    assert abs(rho) < 0.05


def test_gauss_markov_correlation_time() -> None:
    tau, rate = 2.0, 20.0
    e = ins_base_errors(200_000, rate, InsNoise(tau=tau), seed=1)
    np.testing.assert_allclose(e.std(axis=0), SIGMAS, rtol=0.05)
    rho = np.corrcoef(e[:-1, 2], e[1:, 2])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0 / (tau * rate)), abs=0.005)


def test_seeded() -> None:
    a = ins_base_errors(100, 20.0, InsNoise(), seed=3)
    b = ins_base_errors(100, 20.0, InsNoise(), seed=3)
    c = ins_base_errors(100, 20.0, InsNoise(), seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
