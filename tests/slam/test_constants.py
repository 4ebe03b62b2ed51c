"""The named χ² gates are scipy's χ² quantiles at the rounding ORB-SLAM writes them with."""

from __future__ import annotations

import pytest
from scipy.stats import chi2

from vslam.slam import constants as c


@pytest.mark.parametrize(
    ("value", "p", "dof", "decimals"),
    [
        (c.CHI2_1DOF_95, 0.95, 1, 2),
        (c.CHI2_MONO_95, 0.95, 2, 3),
        (c.CHI2_STEREO_95, 0.95, 3, 3),
        (c.CHI2_MONO_99, 0.99, 2, 2),
        (c.CHI2_MONO_95_FUSE, 0.95, 2, 2),
        (c.CHI2_STEREO_95_FUSE, 0.95, 3, 1),
    ],
)
def test_chi2_gate_is_scipy_quantile(value: float, p: float, dof: int, decimals: int) -> None:
    """Each gate equals chi2.ppf(p, dof) rounded as ORB-SLAM rounds it (3.84, 5.991, …)."""
    assert value == round(float(chi2.ppf(p, dof)), decimals)


def test_pose_and_ba_gates_are_the_named_ones() -> None:
    """Pose optimisation and the matcher use the named values, not copies of their own."""
    from vslam.slam.frontend import matching, pose_opt

    assert (pose_opt.CHI2_MONO, pose_opt.CHI2_STEREO) == (c.CHI2_MONO_95, c.CHI2_STEREO_95)
    # ORB-SLAM's ORBmatcher: TH_HIGH = 100, TH_LOW = 50, HISTO_LENGTH = 30
    assert (c.TH_HIGH, c.TH_LOW, c.HISTO_LENGTH) == (100, 50, 30)
    assert (matching.TH_HIGH, matching.TH_LOW, matching.HISTO_LENGTH) == (100, 50, 30)
