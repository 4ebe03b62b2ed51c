"""The control loop's statistical thresholds, each derived in one place from its χ²
quantile (``scipy.stats.chi2.ppf``) rather than typed as a rounded number: the pose gate's
d² bound and the supervisor's noise margin on the barrier."""

from __future__ import annotations

import math

from scipy.stats import chi2

__all__ = ["CHI2_3DOF_1E4", "MARGIN_SIGMAS", "chi2_quantile"]


def chi2_quantile(probability: float, dof: int) -> float:
    """The χ² quantile with ``dof`` degrees of freedom below which ``probability`` lies."""
    return float(chi2.ppf(probability, dof))


#: Pose-gate bound: χ²₃ at 1 − 10⁻⁴ (21.1075); a correct 3-DoF residual exceeds it with
#: probability 10⁻⁴.
CHI2_3DOF_1E4 = chi2_quantile(1.0 - 1e-4, 3)

#: The automatic barrier margin in σ_xy of the pose source: the radius a 2-D Gaussian error
#: exceeds with probability 5 %, √χ²₂(0.95) = √(−2 ln 0.05) = 2.4477, rounded to the 2.45
#: every published closed-loop figure was run with.
MARGIN_SIGMAS = round(math.sqrt(chi2_quantile(0.95, 2)), 2)
