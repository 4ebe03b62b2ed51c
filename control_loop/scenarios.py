"""The paper's closed-loop scenarios on the 19 m × 10 m lemniscate, asphalt or soft soil:
(1) "no-nmpc" — wheel references from the path's analytic inverse kinematics into RSDNN;
(2) "sdnn" — NMPC + the trained SDNN without the adaptive law; (3) "full" — NMPC + RSDNN.
Each run returns a frozen :class:`ScenarioResult` (summary + time series for plots)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from scipy.spatial import cKDTree

from control_loop.actuator import DrivePair, DriveParams
from control_loop.nmpc import NmpcParams, make_solver
from control_loop.plant import FloatArray
from control_loop.pose_monitor import PoseGateParams, source_noise
from control_loop.pose_source import PoseSource, make_pose_source
from control_loop.reference import LemniscateParams, ReferencePath, lemniscate_path
from control_loop.robot import RobotParams, SkidSteerRobot
from control_loop.rsdnn import RSDNN, RsdnnGains, estimate_d_star
from control_loop.safety import SafetyParams, SafetySupervisor
from control_loop.scheduler import LoopLog, SchedulerParams, run_closed_loop
from control_loop.sdnn import default_sdnn
from control_loop.terrain import Terrain, make_terrain
from control_loop.thresholds import MARGIN_SIGMAS
from vslam.errors import ControlError

__all__ = [
    "CLOSED_LOOP_GAINS",
    "CONFIGS",
    "JSON_KEYS",
    "TERRAINS",
    "ScenarioResult",
    "run_scenario",
]

ConfigName = Literal["no-nmpc", "sdnn", "full"]
CONFIGS: tuple[str, ...] = ("no-nmpc", "sdnn", "full")
TERRAINS: tuple[str, ...] = ("asphalt", "soft-soil")
#: RSDNN gains for the closed loop: the actuation comparison's (``RsdnnGains()``, ε = 1500)
#: plus integral action k_I = 1000 rpm per rad, which is NOT in the paper (``ki=0`` is the
#: paper's law; ``vslam closed-loop --rsdnn-ki 0``). Why: without pose feedback, config
#: "no-nmpc" needs < 1 % dead-reckoning error, and the paper's proportional law (gain capped
#: near 1,000 rpm per rad/s by the drive's 3 Hz hydraulic mode) leaves 5–10 % wheel-speed
#: error under the skid-steer turning load. Measured, one full lap, truth poses
#: (``run_scenario(terrain, config, gains=replace(CLOSED_LOOP_GAINS, ki=k))``), max E in m:
#: k_I = 0: asphalt no-nmpc stopped at the barrier, sdnn 0.027, full 0.017; soft soil
#: no-nmpc stopped, sdnn 0.119, full 0.099. k_I = 1000: asphalt no-nmpc completes (0.203,
#: wheel RMSE 0.0037 rad/s), full 0.011; soft soil full 0.085 (sdnn, no integrator: same).
#: k_I = 3000 oscillates in the step test (Table III overshoot 0.14 m/s), so 1000.
CLOSED_LOOP_GAINS = RsdnnGains(ki=1000.0)
JSON_KEYS: tuple[str, ...] = (
    "terrain",
    "config",
    "completed",
    "stopped_by",
    "max_E",
    "rms_E",
    "min_margin",
    "time_capped_s",
    "wheel_rmse",
    "nmpc_ms_p50",
    "nmpc_ms_p99",
    "max_E_true",
    "fault",
    "detected_at_s",
    "poses_rejected",
)


@dataclass(frozen=True)
class ScenarioResult:
    """One scenario run. ``max_E``/``rms_E`` are over E = ‖x_msr − xʳ‖ (position, the pose
    the supervisor sees) on every 1 ms step; ``min_margin`` = O − max_E; ``wheel_rmse``
    (rad/s) is the low level's tracking of the supervisor's wheel command while not
    stopped. Time series are decimated (100 Hz). ``lyapunov_worst_margin`` is the minimum of
    −μV̄ + ℓ − V̄̇ along the run (RSDNN configurations; None otherwise). ``max_E_true`` is
    the true pose's error (what the barrier must hold); ``fault`` the injected fault (if
    any), ``detected_at_s`` when the pose monitor first rejected a pose or the supervisor
    began braking, whichever came first (None: never), ``gate_max_d2`` the largest d² of an
    accepted pose (how near the gate came to a false alarm). ``max_path_dev_true`` is the
    true pose's largest distance to the reference *path* (nearest point) over the whole run,
    braking included: once braking starts the time-indexed reference runs away from a robot
    that is stopping, so only the distance to the path says whether it left its corridor.
    ``barrier`` is O and ``barrier_margin`` the supervisor's measurement margin (it brakes
    at E ≥ O − margin; 0 with exact poses)."""

    terrain: str
    config: str
    completed: bool
    stopped_by: str | None
    max_E: float  # noqa: N815 - the paper's symbol, also the JSON key
    rms_E: float  # noqa: N815
    min_margin: float
    time_capped_s: float
    wheel_rmse: float
    nmpc_ms_p50: float | None
    nmpc_ms_p99: float | None
    pose_source: str = "truth"
    solver: str | None = None
    tracking_cost: float = math.nan
    max_E_true: float = math.nan  # noqa: N815
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    lyapunov_worst_margin: float | None = None
    lyapunov_violation_fraction: float | None = None
    lyapunov_mu: float | None = None
    lyapunov_ell: float | None = None
    fault: str | None = None
    detected_at_s: float | None = None
    poses_rejected: int = 0
    gate_max_d2: float = 0.0
    brake_s: float | None = None
    max_path_dev_true: float = math.nan
    barrier_margin: float = 0.0
    barrier: float = 0.4
    transitions: tuple[tuple[float, str, str, str], ...] = ()
    t: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    pose: FloatArray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    ref: FloatArray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    E: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    state: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    wheel_ref: FloatArray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    wheel_meas: FloatArray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    nmpc_ms: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)

    def to_json(self) -> dict[str, Any]:
        """The run's summary with exactly the keys of ``JSON_KEYS`` (JSON-safe values)."""
        out: dict[str, Any] = {}
        for key in JSON_KEYS:
            val = getattr(self, key)
            if isinstance(val, float) and not math.isfinite(val):
                val = None
            out[key] = val
        return out

    @property
    def pose_stop(self) -> bool:
        """Stopped for a reason other than the barrier (a pose fault, a stale pose, a
        dropout): with honest poses, a false alarm."""
        return not self.completed and not (self.stopped_by or "").startswith("barrier crossed")

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf


def _pct(a: FloatArray, q: float) -> float | None:
    return float(np.percentile(a, q)) if a.size else None


def run_scenario(
    terrain: str | Terrain,
    config: str,
    pose_source: str | PoseSource = "truth",
    laps: float = 1.0,
    seed: int = 0,
    nmpc_params: NmpcParams | None = None,
    solver: Literal["rti", "ipopt"] = "rti",
    scheduler_params: SchedulerParams | None = None,
    robot_params: RobotParams | None = None,
    drive_params: DriveParams | None = None,
    gains: RsdnnGains | None = None,
    safety_params: SafetyParams | None = None,
    path_params: LemniscateParams | None = None,
    check_lyapunov: bool = True,
    progress: Callable[[float, float], None] | None = None,
    pose_gate: PoseGateParams | None = None,
) -> ScenarioResult:
    """Run one configuration on one terrain (see module docstring) and summarise it. Every
    pose passes the pose monitor (``pose_gate``; default: the terrain's slip allowances,
    :meth:`PoseGateParams.for_terrain`, the conservative ones for a user's terrain)."""
    if config not in CONFIGS:
        raise ControlError(f"scenario config: expected one of {', '.join(CONFIGS)}, got {config!r}")
    if not (math.isfinite(laps) and laps > 0):
        raise ControlError(f"scenario laps: expected a number > 0, got {laps}")
    rp = robot_params if robot_params is not None else RobotParams()
    dp = drive_params if drive_params is not None else DriveParams()
    terrain_name, terrain_obj = _named_terrain(terrain, seed)
    ps_name, ps = _named_pose_source(pose_source, seed)
    lp = (
        path_params
        if path_params is not None
        else LemniscateParams(laps=laps, wheel_radius=rp.wheel_radius, half_track=rp.half_track)
    )
    ref = lemniscate_path(lp)
    robot = SkidSteerRobot(rp, terrain_obj, seed, pose=ref.start_pose)
    drives = DrivePair(dp, seed)
    sdnn = default_sdnn(dp, rp)
    low = RSDNN(sdnn, gains if gains is not None else CLOSED_LOOP_GAINS, adaptive=config != "sdnn")
    np_ = nmpc_params if nmpc_params is not None else NmpcParams.for_robot(rp)
    nmpc = None if config == "no-nmpc" else make_solver(solver, np_)
    sp = _safety_params(safety_params, low, np_, ps)
    sup = SafetySupervisor(sp)
    consts = (
        low.stability_constants(estimate_d_star(sdnn, dp))
        if check_lyapunov and low.adaptive
        else None
    )
    log = run_closed_loop(
        robot,
        drives,
        low,
        ref,
        sup,
        ps,
        nmpc,
        params=scheduler_params if scheduler_params is not None else SchedulerParams(seed=seed),
        lyapunov=None if consts is None else _lyapunov_of(low),
        lyapunov_bound=None if consts is None else (consts.mu, consts.ell),
        cost_weights=(np_.q_x, np_.r),
        progress=progress,
        pose_gate=pose_gate if pose_gate is not None else PoseGateParams.for_terrain(
            terrain_name if isinstance(terrain, str) else "unknown"),
    )
    run = _RunFacts(terrain_name, config, ps_name, None if nmpc is None else solver,
                    getattr(ps, "fault", None), consts)
    return _summarise(run, log, ref, sp, sup)


def _named_terrain(terrain: str | Terrain, seed: int) -> tuple[str, Terrain]:
    """(name, terrain): a name is built with ``seed``; a user's terrain is named by its type."""
    if isinstance(terrain, str):
        return terrain, make_terrain(terrain, seed)
    return type(terrain).__name__, terrain


def _named_pose_source(pose_source: str | PoseSource, seed: int) -> tuple[str, PoseSource]:
    """(name, source): a name is built with ``seed``; a user's source keeps its own name."""
    if isinstance(pose_source, str):
        return pose_source, make_pose_source(pose_source, seed)
    return getattr(pose_source, "name", type(pose_source).__name__), pose_source


def _safety_params(
    given: SafetyParams | None, low: RSDNN, nmpc: NmpcParams, source: PoseSource
) -> SafetyParams:
    """The supervisor's settings: ``given``, or the barrier O of the RSDNN gains and the
    NMPC's speed bounds; a margin left None comes from the source's declared noise."""
    sp = (
        given
        if given is not None
        else SafetyParams(
            barrier=low.gains.barrier_O,
            theta_dot_max=nmpc.theta_dot_max,
            theta_ddot_max=nmpc.theta_ddot_max,
            measurement_margin=None,
        )
    )
    if sp.measurement_margin is None:
        sp = replace(sp, measurement_margin=MARGIN_SIGMAS * source_noise(source).sigma_xy)
    return sp


def _lyapunov_of(low: RSDNN) -> Callable[[float, float], float]:
    """V̄(e_R, e_L) of the RSDNN's current adaptive state."""

    def lyap(er: float, el: float) -> float:
        return low.lyapunov_value((er, el))

    return lyap


@dataclass(frozen=True)
class _RunFacts:
    """What a scenario run was, besides its log: names, solver, injected fault, and the
    stability constants the Lyapunov check used (None: not checked)."""

    terrain: str
    config: str
    pose_source: str
    solver: str | None
    fault: Any
    consts: Any


def _detected_at(log: LoopLog, fault: Any) -> float | None:
    """First pose rejection or start of braking, whichever came first (at or after the
    fault's onset when a fault was injected); None if neither happened."""
    marks = [x for x in (log.first_rejection_s, log.brake_s) if x is not None]
    if fault is not None:
        marks = [x for x in marks if x >= fault.t - 1e-9]
    return min(marks) if marks else None


def _summarise(
    run: _RunFacts, log: LoopLog, ref: ReferencePath, sp: SafetyParams, sup: SafetySupervisor
) -> ScenarioResult:
    """The :class:`ScenarioResult` of a finished loop."""
    dev = cKDTree(ref.table[:, :2]).query(log.pose[:, :2])[0] if log.pose.size else np.zeros(0)
    consts = run.consts
    return ScenarioResult(
        terrain=run.terrain,
        config=run.config,
        completed=log.completed,
        stopped_by=log.stopped_by,
        max_E=log.max_e,
        rms_E=log.rms_e,
        min_margin=sp.barrier - log.max_e,
        time_capped_s=log.time_capped_s,
        wheel_rmse=log.wheel_rmse,
        nmpc_ms_p50=_pct(log.nmpc_ms, 50),
        nmpc_ms_p99=_pct(log.nmpc_ms, 99),
        pose_source=run.pose_source,
        solver=run.solver,
        tracking_cost=log.tracking_cost,
        max_E_true=log.max_e_true,
        sim_time_s=log.sim_time_s,
        wall_time_s=log.wall_time_s,
        lyapunov_worst_margin=log.lyapunov_worst_margin,
        lyapunov_violation_fraction=log.lyapunov_violation_fraction,
        lyapunov_mu=None if consts is None else consts.mu,
        lyapunov_ell=None if consts is None else consts.ell,
        fault=None if run.fault is None else str(run.fault),
        detected_at_s=_detected_at(log, run.fault),
        poses_rejected=log.poses_rejected,
        gate_max_d2=log.gate_max_d2,
        brake_s=log.brake_s,
        max_path_dev_true=float(dev.max()) if dev.size else 0.0,
        barrier_margin=float(sp.measurement_margin or 0.0),
        barrier=sp.barrier,
        transitions=tuple(
            (tr.t, tr.source.name, tr.target.name, tr.reason) for tr in sup.transitions
        ),
        t=log.t,
        pose=log.pose,
        ref=log.ref,
        E=log.E,
        state=log.state,
        wheel_ref=log.wheel_ref,
        wheel_meas=log.wheel_meas,
        nmpc_ms=log.nmpc_ms,
    )
