"""The tracker's frozen-camera bookkeeping (vslam.slam.frontend.freeze.FreezeState): counters
and the one-shot re-track on a hand-played sequence of held and live frames, and the pre-freeze
velocity extrapolated over the held time against matrix powers (``np.linalg.matrix_power``,
``scipy.linalg.fractional_matrix_power``) of the same rigid motion."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from scipy.linalg import fractional_matrix_power

from vslam.slam.frontend.freeze import FreezeState


def _screw(theta: float, t: tuple[float, float, float]) -> np.ndarray:
    """A rigid motion: rotation by ``theta`` about the axis (1, 2, 2)/3, then translation t."""
    k = np.array([1.0, 2.0, 2.0]) / 3.0
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx  # Rodrigues
    T[:3, 3] = t
    return T


V = _screw(0.03, (0.02, -0.01, 0.4))  # one frame of motion: 1.7°, 0.4 m forward


def test_hold_counts_and_keeps_the_first_pre_freeze_velocity() -> None:
    """Three held frames while tracking: only the first hold's velocity is kept, one re-track
    is pending (asked once), and live() ends the run but keeps the total."""
    st = FreezeState()
    v2 = _screw(0.5, (1.0, 0.0, 0.0))
    st.hold(10, tracking=True, velocity=V)
    st.hold(11, tracking=True, velocity=v2)  # velocity during a freeze is not the motion
    st.hold(12, tracking=True, velocity=None)
    assert (st.held_in_row, st.frozen_frames, st.blank) == (3, 3, False)
    assert st.velocity is V
    st.live(13)
    assert st.held_in_row == 0 and st.frozen_frames == 3
    assert st.take_retrack() is True
    assert st.take_retrack() is False  # once per freeze
    # a second freeze: its own first velocity, totals accumulate
    st.hold(20, tracking=True, velocity=v2)
    assert st.velocity is v2 and st.frozen_frames == 4 and st.retrack_pending


def test_blank_frames_are_held_but_not_counted_as_frozen() -> None:
    """Blank (featureless) holds count in the run, not in ``frozen_frames``; the run's kind is
    set by its first hold."""
    st = FreezeState()
    st.hold(1, tracking=True, velocity=V, blank=True)
    st.hold(2, tracking=True, velocity=V, blank=True)
    assert (st.held_in_row, st.frozen_frames, st.blank) == (2, 0, True)
    st.live(3)
    st.hold(4, tracking=True, velocity=V, blank=False)
    assert (st.held_in_row, st.frozen_frames, st.blank) == (1, 1, False)


def test_holding_while_not_tracking_asks_for_no_retrack() -> None:
    """Lost (not tracking): frames are counted but there is nothing to re-track or extrapolate."""
    st = FreezeState()
    st.hold(5, tracking=False, velocity=V)
    assert st.held_in_row == 1 and not st.retrack_pending and st.velocity is None
    assert st.take_retrack() is False
    assert st.extrapolated(0.05, 0.2) is None


def test_cancel_forgets_the_retrack_and_the_velocity() -> None:
    """A new map: the pending re-track and the velocity are dropped."""
    st = FreezeState()
    st.hold(1, tracking=True, velocity=V)
    st.cancel()
    assert not st.take_retrack() and st.velocity is None
    assert st.extrapolated(0.05, 0.1) is None


def test_one_warning_per_held_run(caplog: pytest.LogCaptureFixture) -> None:
    """The start of a run is logged once (its kind named), its end once."""
    st = FreezeState()
    with caplog.at_level(logging.INFO, logger="vslam.slam.frontend.freeze"):
        for i in range(4):
            st.hold(i, tracking=True, velocity=V)
        st.live(4)
        st.live(5)  # no run to end
        st.hold(6, tracking=True, velocity=V, blank=True)
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 3
    assert "frozen camera" in msgs[0] and "after 4 frozen frames" in msgs[1]
    assert "blank" in msgs[2]


@pytest.mark.parametrize("k", [1, 2, 5])
def test_integer_extrapolation_is_the_matrix_power(k: int) -> None:
    """k frame intervals held: the velocity applied k times, V^k, and k steps reported."""
    st = FreezeState(velocity=V)
    T, steps = st.extrapolated(0.05, k * 0.05)  # type: ignore[misc]
    assert steps == pytest.approx(k)
    np.testing.assert_allclose(T, np.linalg.matrix_power(V, k), atol=1e-12)


@pytest.mark.parametrize("steps", [0.5, 2.5, 7.25])
def test_fractional_extrapolation_is_the_fractional_power(steps: float) -> None:
    """A non-integer number of intervals is the constant-velocity screw motion V^s (the
    principal fractional matrix power), still a rigid transform."""
    st = FreezeState(velocity=V)
    T, got_steps = st.extrapolated(0.04, steps * 0.04)  # type: ignore[misc]
    assert got_steps == pytest.approx(steps)
    ref = np.real(fractional_matrix_power(V, steps))
    np.testing.assert_allclose(T, ref, atol=1e-9)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])


@pytest.mark.parametrize(
    ("dt", "elapsed"), [(0.0, 0.1), (-0.05, 0.1), (0.05, 0.0), (0.05, -0.1), (0.05, np.inf),
                        (0.05, np.nan)]
)
def test_no_extrapolation_without_a_valid_time_step(dt: float, elapsed: float) -> None:
    """A zero/negative interval or a zero, negative or non-finite held time: no hypothesis."""
    assert FreezeState(velocity=V).extrapolated(dt, elapsed) is None
