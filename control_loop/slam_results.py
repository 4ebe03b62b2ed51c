"""What a SLAM-in-the-loop run gives afterwards: the accuracy of the poses the controller
received (:func:`received_pose_metrics`) and, when it stopped on a stale pose, why and how to
rerun without the stop (:func:`explain_stale_stop`). Both read a
:class:`control_loop.slam_source.SlamPoseSource` (re-exported there)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from vslam.errors import AssociationError
from vslam.metrics import ape, rpe

if TYPE_CHECKING:
    from control_loop.slam_source import CaptureRecord, SlamPoseSource, SlamSourceParams

__all__ = ["explain_stale_stop", "received_pose_metrics"]

_EPS = 1e-9


def _rmse(result: Any) -> float:
    return float(result.stats.rmse)


def received_pose_metrics(source: SlamPoseSource) -> dict[str, Any]:
    """Accuracy of the poses the controller received, plus the SLAM's own figures and stats.

    ``pose_ape_rmse``: unaligned translation APE (m) of the received base poses in the world
    frame (the controller uses them as they are); ``pose_ape_se3_rmse``: the same after SE(3)
    alignment; ``pose_rpe_rmse``: translation RPE over 1 m; ``pose_yaw_rmse_deg``: heading
    error; ``slam_ape_se3_rmse``: the SLAM run's own figure (its online camera trajectory in
    its own frame against the true camera trajectory, SE(3)-aligned, as ``vslam run`` scores
    it); ``slam_cam_ape_rmse``: the anchored camera trajectory, unaligned. None when undefined.
    """
    out: dict[str, Any] = {
        "pose_ape_rmse": None,
        "pose_ape_se3_rmse": None,
        "pose_rpe_rmse": None,
        "pose_yaw_rmse_deg": None,
        "slam_ape_se3_rmse": None,
        "slam_cam_ape_rmse": None,
    }
    truth = source.true_trajectory()
    rec = source.received_trajectory()
    if len(rec) >= 1:
        out["pose_ape_rmse"] = _rmse(ape(truth, rec))
        out["pose_yaw_rmse_deg"] = _rmse(ape(truth, rec, relation="rot-deg"))
    if len(rec) >= 3:
        out["pose_ape_se3_rmse"] = _rmse(ape(truth, rec, align="se3"))
        try:
            out["pose_rpe_rmse"] = _rmse(rpe(truth, rec, delta=1.0, unit="m"))
        except AssociationError:
            out["pose_rpe_rmse"] = None  # shorter than 1 m
    cam_truth = source.true_camera_trajectory()
    cam = source.slam_camera_trajectory()
    if len(cam) >= 1:
        out["slam_cam_ape_rmse"] = _rmse(ape(cam_truth, cam))
    online = source.slam.online_trajectory()
    if len(online) >= 3:
        out["slam_ape_se3_rmse"] = _rmse(ape(cam_truth, online, align="se3"))
    out.update(source.stats().to_json())
    return out


def _round_down(x: float) -> float:
    """``x`` rounded down to two significant figures (a flag value a user can type)."""
    if not (math.isfinite(x) and x > 0.0):
        return 0.0
    mag = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.floor(x / mag + 1e-9) * mag


def explain_stale_stop(
    source: Any, stopped_by: str | None, brake_s: float | None, pose_timeout_s: float
) -> str | None:
    """Why a SLAM-fed run stopped on a stale pose, as one sentence for the user: the
    processing time (× ``time_scale``) of the frame that kept the next pose from arriving,
    the run's p99, and the ``--slam-time-scale`` / ``--pose-timeout-s`` that would rerun it
    without the stop. None when the stop was not a stale pose. ``source`` is a
    :class:`SlamPoseSource` (or anything with its ``records`` and ``params``)."""
    if not stopped_by or not stopped_by.startswith("stale pose"):
        return None
    recs: tuple[CaptureRecord, ...] = tuple(source.records)
    params: SlamSourceParams = source.params
    scale = float(params.time_scale)
    t_stop = float(brake_s) if brake_s is not None else (recs[-1].stamp if recs else 0.0)
    done = [r for r in recs if r.status == "delivered" and r.delivered_at <= t_stop + _EPS]
    last = done[-1].stamp if done else None
    after = [r for r in recs if (last is None or r.stamp > last + _EPS)
             and r.stamp <= t_stop + _EPS]
    worked = [r for r in after if math.isfinite(r.proc_ms)]
    all_proc = [r.proc_ms for r in recs if math.isfinite(r.proc_ms)]
    p99 = (float(np.percentile(all_proc, 99)) * 1e-3 * scale) if all_proc else math.nan
    since = "the start" if last is None else f"t={last:.2f} s"
    head = (f"stale pose: no pose captured after {since} had arrived by t={t_stop:.2f} s "
            f"(--pose-timeout-s {pose_timeout_s:g})")
    if not worked:
        return (f"{head}; the SLAM processed none of the {len(after)} frames captured since "
                f"(busy with an earlier frame); rerun with a smaller --slam-time-scale or a "
                f"larger --pose-timeout-s")
    worst = max(worked, key=lambda r: r.proc_ms)
    took = worst.proc_ms * 1e-3 * scale
    lost = sum(r.status in ("lost", "unanchored") for r in after)
    text = (f"stale pose: the SLAM took {took:.2f} s (p99 track {p99:.2f} s) for the frame "
            f"captured at t={worst.stamp:.2f} s")
    if scale != 1.0:
        text += f" ({worst.proc_ms:.0f} ms measured here × --slam-time-scale {scale:g})"
    text += (f", and no pose captured after {since} had arrived by t={t_stop:.2f} s "
             f"(--pose-timeout-s {pose_timeout_s:g})")
    if lost:
        text += f"; {lost} of the {len(after)} frames since were lost by the tracker"
    # A pose must arrive within the timeout of the last one: with one SLAM thread a frame can
    # wait up to one processing time before its own, so aim for twice the worst within it.
    ready = [r.ready for r in worked if r.pose is not None and math.isfinite(r.ready)]
    gap = (min(ready) - (last if last is not None else 0.0)) if ready else math.nan
    new_scale = _round_down(scale * 0.5 * pose_timeout_s / took) if took > 0.0 else 0.0
    hints = []
    if 0.0 < new_scale < scale:
        hints.append(f"--slam-time-scale {new_scale:g} to emulate a computer "
                     f"{1.0 / new_scale:.3g}× as fast as this one")
    if math.isfinite(gap) and gap > pose_timeout_s:
        hints.append(f"--pose-timeout-s {math.ceil(gap * 1.2 * 20.0) / 20.0:g} "
                     f"(a longer wait before braking on a real pose loss)")
    if hints:
        text += "; rerun with " + ", or ".join(hints)
    return text
