"""The SLAM pose source: the real stereo SLAM in the closed loop.

At each 20 Hz capture time the synthetic world renders the stereo pair at the robot's TRUE
camera pose (base SE(2) pose → ``T_w_cleft`` through the :class:`CameraMount`), ``Slam.track``
processes it, and the SLAM camera pose is mapped back to the robot base frame:

* SLAM's world is its first camera frame. The robot starts at a surveyed pose (the scenario's
  reference start pose, or the true pose at the first capture when none is given), so the
  camera pose there, ``T_W_cam0``, is known and ``T_W_cam(t) = T_W_cam0 · T_slam_cam(t)``.
* ``T_W_base = T_W_cam · T_base_cleft⁻¹`` → (x, y, yaw) (z, roll, pitch are dropped).

A pose is delivered ``processing time × time_scale + latency_s`` after its capture, where the
processing time is the measured wall time of ``Slam.track`` (the render is excluded: it stands
in for the camera, not the computer) minus, with ``mapping_in_thread`` (default), the keyframe
insertion + local BA that our SLAM runs inline but ORB-SLAM3 runs in its local-mapping thread
after the pose is published. One tracking thread processes frames
in order; with ``queue="latest"`` (default, a ROS-style queue of one) a frame captured while
the SLAM is still busy waits and is replaced by a newer one, so a slow SLAM sees fewer frames
and its poses arrive late, as on the robot. Lost tracking delivers nothing for that capture
(the supervisor handles stale poses); a pose from a map other than the anchored first map
(after a reset) is unusable in the world frame and is not delivered either.

Render + track run inline, on a thread or in a worker process (``SlamSourceParams.worker``):
the loop simulates on while the SLAM works and waits only where the frame in flight could be
due, so the delays (and the experiment) are those of the inline run.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import deque
from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

import numpy as np

from control_loop.reference import LemniscateParams, lemniscate_path
from control_loop.slam_process import SlamProcess, SlamSpec
from control_loop.slam_results import explain_stale_stop, received_pose_metrics
from control_loop.slam_worker import FrameOutcome, SlamWorker, track_frame
from vslam.arrays import F64
from vslam.camera import StereoCamera
from vslam.errors import ControlError
from vslam.io.synthetic import CameraMount, SyntheticWorld, WorldParams, camera_pose_from_robot
from vslam.io.synthetic.paths import site_xy
from vslam.io.synthetic.rig import robot_poses
from vslam.slam.settings import Settings
from vslam.slam.system import Slam
from vslam.trajectory import Trajectory

__all__ = [
    "CaptureRecord",
    "SlamPoseSource",
    "SlamSourceParams",
    "SlamSourceStats",
    "base_poses_from_camera",
    "control_site_xy",
    "control_world",
    "explain_stale_stop",
    "make_slam_pose_source",
    "received_pose_metrics",
]

log = logging.getLogger(__name__)

QueuePolicy = Literal["latest", "all", "independent"]
WorkerKind = Literal["auto", "process", "thread", "inline"]
_QUEUES = ("latest", "all", "independent")
_WORKERS = ("auto", "process", "thread", "inline")
_EPS = 1e-9


@dataclass(frozen=True)
class SlamSourceParams:
    """How the SLAM source samples and delays.

    ``rate_hz``: capture rate (the paper's 20 Hz). ``latency_s``: fixed transport latency added
    to every delivery. ``time_scale``: multiplies the measured track time (1 = this machine;
    < 1 emulates a faster onboard computer). ``queue``: ``"latest"`` (one SLAM thread, a frame
    captured while busy waits and is replaced by a newer one), ``"all"`` (one thread, every
    frame processed in order; delays can pile up) or ``"independent"`` (each frame delayed by
    its own processing time only, as if the SLAM were always free). ``mapping_in_thread``:
    keyframe insertion and local BA (timed by the tracker as ``map_ms``) neither delay the
    pose nor keep the tracker busy, as with ORB-SLAM3's separate local-mapping thread (False:
    the whole ``track`` call counts). ``delay_hint_s`` is
    exposed as ``delay_s`` (the scheduler keeps that much wheel history, plus 0.5 s, for
    replaying odometry from a pose's stamp), so set it near the worst delay you expect.
    ``worker``: where render + track run while the loop simulates on (it waits only where a
    pose could be due or the next capture needs the SLAM's state): ``"process"`` a worker
    process with its own world and SLAM (only through :func:`make_slam_pose_source` without a
    ``world``), ``"thread"`` a background thread, ``"inline"`` inside ``measure`` (the loop
    stands still meanwhile); ``"auto"``: process where possible, else inline (measured: a
    thread shares the GIL with the loop and made the loop slower than inline). Same delays.
    """

    rate_hz: float = 20.0
    latency_s: float = 0.0
    time_scale: float = 1.0
    queue: QueuePolicy = "latest"
    delay_hint_s: float = 0.5
    mapping_in_thread: bool = True
    worker: WorkerKind = "auto"

    def __post_init__(self) -> None:
        checks = (
            ("rate_hz", self.rate_hz, lambda v: v > 0.0),
            ("latency_s", self.latency_s, lambda v: v >= 0.0),
            ("time_scale", self.time_scale, lambda v: v > 0.0),
            ("delay_hint_s", self.delay_hint_s, lambda v: v >= 0.0),
        )
        for name, val, ok in checks:
            v = float(val)
            if not (math.isfinite(v) and ok(v)):
                raise ControlError(f"SlamSourceParams.{name}: out of range, got {val}")
        for name, val, allowed in (("queue", self.queue, _QUEUES),
                                   ("worker", self.worker, _WORKERS)):
            if val not in allowed:
                raise ControlError(f"SlamSourceParams.{name}: expected one of "
                                   f"{', '.join(allowed)}, got {val!r}")


@dataclass(frozen=True, slots=True)
class CaptureRecord:
    """One capture: stamp, true base pose, what happened, timings, and the pose if tracked.

    ``track_ms`` is the whole ``Slam.track`` call, ``map_ms`` its keyframe/local-BA part,
    ``proc_ms`` what counts towards the delay (unscaled). ``status``: ``"delivered"``,
    ``"lost"`` (tracker returned no pose), ``"busy"`` (dropped unprocessed: the SLAM was
    busy), ``"unanchored"`` (pose from a map other than the anchored one), ``"superseded"``
    (a newer pose was ready first) or ``"pending"`` (ready after the last ``measure`` call).
    ``ready`` is the simulation time the result is available (stamp + queueing + proc time ×
    scale + latency); ``delivered_at`` the ``measure`` time that returned it; ``late_ms`` how
    long after ``ready`` the loop learnt the result when it had already stepped past ``ready``
    without it (0 otherwise; only a background worker's keyframe frame can be late: its
    insertion time is not known until the frame is done, see :class:`SlamSourceStats`).
    """

    index: int
    stamp: float
    true_pose: F64
    status: str
    render_ms: float = math.nan
    track_ms: float = math.nan
    map_ms: float = 0.0
    proc_ms: float = math.nan
    ready: float = math.nan
    delivered_at: float = math.nan
    late_ms: float = 0.0
    pose: F64 | None = None
    T_w_cam: F64 | None = None


@dataclass(frozen=True)
class SlamSourceStats:
    """Counters and timing percentiles of one SLAM-in-the-loop run (ms; None when empty).

    ``captures``: 20 Hz capture times reached; ``frames``: frames fed to the SLAM (captures
    minus ``dropped_busy``); ``tracked``: frames with a pose; ``track_ms``: the whole
    ``Slam.track`` call; ``proc_ms``: its part that delays the pose; ``delay_ms``: delivery
    time − capture stamp of delivered poses (queueing + proc × scale + latency); ``late``:
    delivered poses the loop learnt of more than one step after their ready time (a keyframe
    frame on the background worker: its insertion time is not known until the frame is done),
    ``late_ms_max`` the most such a pose came late by (0 when none)."""

    captures: int
    frames: int
    dropped_busy: int
    tracked: int
    lost: int
    unanchored: int
    delivered: int
    relocalizations: int
    keyframes: int
    maps: int
    track_ms_p50: float | None
    track_ms_p95: float | None
    proc_ms_p50: float | None
    proc_ms_p95: float | None
    render_ms_p50: float | None
    render_ms_p95: float | None
    delay_ms_p50: float | None
    delay_ms_p95: float | None
    delay_ms_max: float | None
    late: int = 0
    late_ms_max: float = 0.0

    def to_json(self) -> dict[str, Any]:
        """All fields as a JSON-safe dict."""
        return asdict(self)


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def base_poses_from_camera(T_w_cam: F64, mount: CameraMount) -> F64:
    """(N,3) robot base (x, y, yaw) from (N,4,4) left-camera poses: ``T_w_cam · T_base_cleft⁻¹``
    projected onto the ground plane (z, roll and pitch dropped)."""
    T = np.asarray(T_w_cam, dtype=np.float64).reshape(-1, 4, 4)
    T_wb = T @ np.linalg.inv(mount.T_base_cleft())
    return np.column_stack(
        [T_wb[:, 0, 3], T_wb[:, 1, 3], np.arctan2(T_wb[:, 1, 0], T_wb[:, 0, 0])]
    )


def control_site_xy(path_params: LemniscateParams | None = None, n: int = 800) -> F64:
    """(n,2) points along one lap of the closed loop's lemniscate, evenly spaced in arc length:
    the path the SLAM source's world is laid out around (:meth:`LemniscateParams.curve`, the
    same curve and arc-length table the reference is timed from)."""
    p = path_params if path_params is not None else LemniscateParams()
    return site_xy(p.curve(), n)


def control_world(
    path_params: LemniscateParams | None = None,
    world_params: WorldParams | None = None,
    camera: StereoCamera | None = None,
    mount: CameraMount | None = None,
    cache: bool = True,
) -> SyntheticWorld:
    """The synthetic world with its objects placed around the path the closed loop drives."""
    return SyntheticWorld(
        params=world_params,
        camera=camera,
        mount=mount,
        path_xy=control_site_xy(path_params),
        cache=cache,
    )


def _make_worker(slam: Any, world: Any, kind: str) -> SlamProcess | SlamWorker | None:
    """The engine for ``SlamSourceParams.worker``: a :class:`SlamProcess` passed as the SLAM is
    its own; a SLAM object runs on a thread (``thread``) or inline (``auto``/``inline``)."""
    if isinstance(slam, SlamProcess):
        return slam
    if kind == "process":
        raise ControlError("SlamSourceParams.worker: 'process' needs the SLAM built in the "
                           "worker (make_slam_pose_source without a world); got a SLAM object")
    return SlamWorker(world, slam) if kind == "thread" else None


class SlamPoseSource:
    """A :class:`control_loop.pose_source.PoseSource` backed by the real SLAM on rendered stereo.

    ``measure(t, true_pose)`` is called every simulation step; at each capture time it renders
    and tracks (see the module docstring) and it returns ``(pose, stamp)`` when a result is
    ready, else None. ``start_pose`` is the robot's surveyed start pose (x, y, yaw); None takes
    the true pose at the first capture (an exact survey). Own ``slam`` and ``world``: call
    :meth:`close` (or use as a context manager) to stop their threads.

    ``noise_sigma`` / ``noise_tau`` are what the pose monitor is told to expect: 3 cm and
    0.01 rad, white (stereo SLAM's error between poses a few seconds apart here is ~1 cm;
    white noise is the conservative reading of a slowly drifting error).
    """

    noise_sigma: tuple[float, float] = (0.03, 0.01)
    noise_tau: float = 0.0

    def __init__(
        self,
        slam: Slam,
        world: SyntheticWorld,
        start_pose: F64 | None = None,
        params: SlamSourceParams | None = None,
        name: str = "slam",
    ) -> None:
        self.slam = slam
        self.world = world
        self.params = params if params is not None else SlamSourceParams()
        self.name = name
        self.rate_hz = float(self.params.rate_hz)
        self.delay_s = float(self.params.delay_hint_s + self.params.latency_s)
        self._period = 1.0 / self.rate_hz
        self._mount = world.mount
        self._T_cb = np.linalg.inv(world.mount.T_base_cleft())
        self._start = None if start_pose is None else self._check_pose(start_pose, "start_pose")
        self._T_W_cam0: F64 | None = None
        self._anchor_maps: int | None = None
        self._k = 0
        self._busy_until = -math.inf
        self._pending: deque[tuple[float, int]] = deque()  # (ready, record index)
        self._records: list[CaptureRecord] = []
        self._last_stamp = -math.inf
        self._last_yaw: float | None = None
        self._worker = _make_worker(slam, world, self.params.worker)
        self._in_flight: tuple[int, float] | None = None  # (record index, processing start)
        self._t_prev = -math.inf  # the previous measure() time

    # ------------------------------------------------------------------ protocol
    def measure(self, t: float, true_pose: F64) -> tuple[F64, float] | None:
        """Deliver ``(pose (3,), stamp)`` at time ``t`` if a SLAM result is ready, else None."""
        cap = self._k * self._period
        if t + _EPS >= cap:
            self._collect(t, None)  # the queue decision needs the previous frame's result
            self._k += 1
            self._capture(cap, self._check_pose(true_pose, "true_pose"), t)
        self._await_due(t)
        self._t_prev = float(t)
        q = self._pending
        out: int | None = None
        while q and t + _EPS >= q[0][0]:
            _, i = q.popleft()
            rec = self._records[i]
            # older than one already delivered or than this step's newest ready result
            newest = self._last_stamp if out is None else self._records[out].stamp
            if rec.stamp <= newest:
                self._set(i, status="superseded")
                continue
            if out is not None:
                self._set(out, status="superseded")
            out = i
        if out is None:
            return None
        rec = self._records[out]
        assert rec.pose is not None
        self._set(out, status="delivered", delivered_at=float(t))
        self._last_stamp = rec.stamp
        return rec.pose.copy(), rec.stamp

    # ------------------------------------------------------------------ capture
    @staticmethod
    def _check_pose(pose: F64, what: str) -> F64:
        arr = np.asarray(pose, dtype=np.float64).reshape(-1)
        if arr.shape != (3,) or not np.isfinite(arr).all():
            raise ControlError(f"SLAM pose source {what}: expected finite (x, y, yaw), got {pose}")
        return arr.copy()

    def _capture(self, stamp: float, true_pose: F64, t: float) -> None:
        """Queue decision for the frame captured at ``stamp``, then render + track it."""
        k = len(self._records)
        if self._start is None:
            self._start = true_pose.copy()
        p = self.params
        if p.queue == "latest" and self._busy_until > stamp + _EPS:
            # Busy: this frame is processed only if it is still the newest when the SLAM frees.
            if stamp + self._period <= self._busy_until + _EPS:
                self._records.append(CaptureRecord(k, stamp, true_pose, "busy"))
                return
            start = self._busy_until
        elif p.queue == "all":
            start = max(stamp, self._busy_until)
        else:
            start = stamp
        T_w_c = camera_pose_from_robot(*true_pose, self._mount)
        self._records.append(CaptureRecord(k, stamp, true_pose, "processing"))
        self._in_flight = (k, start)
        if self._worker is not None:
            self._worker.submit(T_w_c, stamp, k)
        else:
            self._finish(track_frame(self.world, self.slam, T_w_c, stamp, k), t)

    def _await_due(self, t: float) -> None:
        """Wait for the frame in flight while its pose could be due at ``t``: tracking for E s
        so far means at least E × time_scale of processing (all of it counts unless it turns
        out to be a keyframe's insertion), so the loop may run on to start + that + latency."""
        if self._in_flight is None or self._worker is None:
            return
        _, start = self._in_flight
        p = self.params
        while self._in_flight is not None:
            tracked_s = self._worker.tracking_for_s()  # read before asking whether it is done:
            self._collect(t, 0.0)  # still running then means track time > tracked_s
            if self._in_flight is None:
                return
            ahead = (t + _EPS - start - p.latency_s) / p.time_scale - tracked_s
            if ahead < 0.0:
                return
            self._collect(t, max(ahead, 1e-4))

    def _collect(self, t: float, timeout: float | None) -> None:
        """Take the in-flight frame's outcome (waiting up to ``timeout`` s; None: until done)."""
        if self._in_flight is None:
            return
        if self._worker is not None:
            out = self._worker.wait(timeout)
            if out is None:
                return
            self._finish(out, t)

    def _finish(self, out: FrameOutcome, t: float) -> None:
        """Timings → processing finish and ready time; the pose mapped; queued for delivery."""
        assert self._in_flight is not None
        k, start = self._in_flight
        self._in_flight = None
        p = self.params
        proc_ms = max(0.0, out.track_ms - out.map_ms) if p.mapping_in_thread else out.track_ms
        finish = start + proc_ms * 1e-3 * p.time_scale
        self._busy_until = finish
        ready = finish + p.latency_s
        rec = replace(
            self._records[k], status="lost", render_ms=out.render_ms, track_ms=out.track_ms,
            map_ms=out.map_ms, proc_ms=proc_ms, ready=ready,
            late_ms=(t - ready) * 1e3 if self._t_prev + _EPS >= ready else 0.0,
        )
        if out.T_slam_cam is not None:
            rec = self._map_pose(rec, out.T_slam_cam)
        self._records[k] = rec
        if rec.status == "pending":
            if p.queue == "independent":
                keys = [r for r, _ in self._pending]
                self._pending.insert(bisect.bisect_right(keys, ready), (ready, k))
            else:
                self._pending.append((ready, k))

    def _map_pose(self, rec: CaptureRecord, T_slam_cam: F64) -> CaptureRecord:
        """SLAM camera pose → world camera pose → robot base (x, y, yaw) (continuous yaw). A
        newer map's poses are unanchored until it is merged into the anchored one (``n_maps``
        back to the anchored count: map merging), then in its frame and usable again."""
        slam = self.slam
        if self._T_W_cam0 is None:
            if rec.index != 0:
                log.warning(
                    "SLAM started its map at capture %d, not at the surveyed start: its poses "
                    "cannot be placed in the world; nothing will be delivered",
                    rec.index,
                )
                self._anchor_maps = -1
            else:
                assert self._start is not None
                self._T_W_cam0 = camera_pose_from_robot(*self._start, self._mount)
                self._anchor_maps = slam.n_maps
        if self._T_W_cam0 is None or slam.n_maps != self._anchor_maps:
            return replace(rec, status="unanchored")
        T_w_c = self._T_W_cam0 @ np.asarray(T_slam_cam, dtype=np.float64)
        T_wb = T_w_c @ self._T_cb
        yaw = math.atan2(T_wb[1, 0], T_wb[0, 0])
        ref_yaw = self._last_yaw if self._last_yaw is not None else float(self._start[2])
        yaw = ref_yaw + math.remainder(yaw - ref_yaw, 2.0 * math.pi)
        self._last_yaw = yaw
        pose = np.array([T_wb[0, 3], T_wb[1, 3], yaw])
        return replace(rec, status="pending", pose=pose, T_w_cam=T_w_c)

    def _set(self, i: int, **changes: Any) -> None:
        self._records[i] = replace(self._records[i], **changes)

    def _settle(self) -> None:
        """Finish the frame in flight (its pose stays pending, as inline after the last call)."""
        if self._in_flight is not None:
            self._collect(self._t_prev, None)

    # ------------------------------------------------------------------ results
    @property
    def records(self) -> tuple[CaptureRecord, ...]:
        """Every capture so far, in capture order."""
        self._settle()
        return tuple(self._records)

    def delivered(self) -> list[tuple[float, F64, F64]]:
        """``(stamp, pose, true_pose)`` of every pose the controller received, in order."""
        self._settle()
        return [
            (r.stamp, r.pose.copy(), r.true_pose.copy())
            for r in self._records
            if r.status == "delivered" and r.pose is not None
        ]

    def delays(self) -> F64:
        """(N,) delay (s) of each delivered pose: delivery time − capture stamp."""
        self._settle()
        return np.array(
            [r.delivered_at - r.stamp for r in self._records if r.status == "delivered"]
        )

    def received_trajectory(self, name: str = "slam_received") -> Trajectory:
        """Delivered robot base poses at their capture stamps (3-D, z = 0)."""
        self._settle()
        d = [r for r in self._records if r.status == "delivered" and r.pose is not None]
        if not d:
            return Trajectory.empty(name)
        arr = np.stack([r.pose for r in d if r.pose is not None])
        return Trajectory.from_matrices(
            np.array([r.stamp for r in d]), robot_poses(arr[:, 0], arr[:, 1], arr[:, 2]), name
        )

    def true_trajectory(self, name: str = "truth") -> Trajectory:
        """True robot base poses at every capture (3-D, z = 0)."""
        self._settle()
        if not self._records:
            return Trajectory.empty(name)
        arr = np.stack([r.true_pose for r in self._records])
        return Trajectory.from_matrices(
            np.array([r.stamp for r in self._records]),
            robot_poses(arr[:, 0], arr[:, 1], arr[:, 2]),
            name,
        )

    def slam_camera_trajectory(self, name: str = "slam_camera") -> Trajectory:
        """The SLAM's left-camera poses in the world frame (``T_W_cam0 · T_slam_cam``), every
        anchored tracked capture (delivered or not)."""
        self._settle()
        d = [r for r in self._records if r.T_w_cam is not None]
        if not d:
            return Trajectory.empty(name)
        return Trajectory.from_matrices(
            np.array([r.stamp for r in d]),
            np.stack([r.T_w_cam for r in d if r.T_w_cam is not None]),
            name,
        )

    def true_camera_trajectory(self, name: str = "camera_truth") -> Trajectory:
        """True left-camera poses ``T_w_cleft`` at every capture."""
        self._settle()
        if not self._records:
            return Trajectory.empty(name)
        arr = np.stack([r.true_pose for r in self._records])
        mats = robot_poses(arr[:, 0], arr[:, 1], arr[:, 2]) @ self._mount.T_base_cleft()
        return Trajectory.from_matrices(np.array([r.stamp for r in self._records]), mats, name)

    def world_map_points(self) -> F64:
        """The SLAM's current map points in the world frame (``T_W_cam0 · p``), (P,3)."""
        anchor = getattr(self, "_T_W_cam0", None)
        mp = self.slam.map
        ids = mp.point_ids()
        if anchor is None or len(ids) == 0:
            return np.zeros((0, 3))
        pts = np.asarray(mp.pos[ids], dtype=np.float64)
        return pts @ anchor[:3, :3].T + anchor[:3, 3]

    def stats(self) -> SlamSourceStats:
        """Counters and timing percentiles so far."""
        self._settle()
        recs = self._records
        processed = [r for r in recs if r.status != "busy"]
        track = [r.track_ms for r in processed]
        proc = [r.proc_ms for r in processed]
        render = [r.render_ms for r in processed]
        delays = [1e3 * (r.delivered_at - r.stamp) for r in recs if r.status == "delivered"]
        late = [r.late_ms for r in recs if r.status == "delivered" and r.late_ms > 0.0]
        slam = self.slam
        return SlamSourceStats(
            captures=len(recs),
            frames=len(processed),
            dropped_busy=len(recs) - len(processed),
            tracked=sum(r.pose is not None or r.status == "unanchored" for r in recs),
            lost=sum(r.status == "lost" for r in recs),
            unanchored=sum(r.status == "unanchored" for r in recs),
            delivered=len(delays),
            relocalizations=int(slam.relocalizations),
            keyframes=int(slam.n_keyframes),
            maps=int(slam.n_maps),
            track_ms_p50=_pct(track, 50),
            track_ms_p95=_pct(track, 95),
            proc_ms_p50=_pct(proc, 50),
            proc_ms_p95=_pct(proc, 95),
            render_ms_p50=_pct(render, 50),
            render_ms_p95=_pct(render, 95),
            delay_ms_p50=_pct(delays, 50),
            delay_ms_p95=_pct(delays, 95),
            delay_ms_max=max(delays) if delays else None,
            late=len(late),
            late_ms_max=max(late, default=0.0),
        )

    def close(self) -> None:
        """Stop the worker, the SLAM's and the world's helper threads."""
        self._settle()
        if self._worker is not None:
            self._worker.close()
        if self._worker is not self.slam:
            self.slam.close()
        self.world.close()

    def __enter__(self) -> SlamPoseSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_slam_pose_source(
    settings: Settings | None = None,
    *,
    path_params: LemniscateParams | None = None,
    world: SyntheticWorld | None = None,
    world_params: WorldParams | None = None,
    start_pose: F64 | None = None,
    params: SlamSourceParams | None = None,
    local_ba: bool = True,
) -> SlamPoseSource:
    """A SLAM source for the closed-loop lemniscate: the world built around the control path
    (:func:`control_world`), ``Slam(settings, world.camera)``, and the surveyed start pose =
    the reference's start pose (what ``run_scenario`` places the robot at). With
    ``params.worker`` ``"auto"`` (default) and no ``world`` given, the SLAM and a world of its
    own run in a worker process (:class:`~control_loop.slam_process.SlamProcess`)."""
    p = params if params is not None else SlamSourceParams()
    s = settings if settings is not None else Settings()
    if p.worker == "process" and world is not None:
        raise ControlError("make_slam_pose_source: worker 'process' builds its own world; "
                           "expected world=None (or worker 'thread'/'inline')")
    slam: Slam | SlamProcess | None = None
    if world is None and p.worker in ("auto", "process"):  # starts building while we do
        slam = SlamProcess(SlamSpec(s, path_params, world_params, local_ba))
    w = world if world is not None else control_world(path_params, world_params)
    if slam is None:
        slam = Slam(s, w.camera, local_ba=local_ba)
    start = start_pose if start_pose is not None else lemniscate_path(path_params).start_pose
    return SlamPoseSource(slam, w, start, p)  # type: ignore[arg-type]
