"""control_loop: the 6,000 kg skid-steer robot, terrain and electro-hydrostatic drive models,
SDNN/RSDNN, baseline controllers, the multiple-shooting NMPC, the safety supervisor and the
paper's scenarios. Depends on ``vslam`` only (for pose sources); never on ``tuning``/``reports``.

Public names are imported lazily from their modules so ``import control_loop`` stays cheap
(CasADi loads only when the NMPC is used).
"""

from __future__ import annotations

from vslam.exports import lazy_getattr

_EXPORTS: dict[str, str] = {
    "Plant": "plant",
    "RobotParams": "robot", "SkidSteerRobot": "robot", "wheel_jacobian": "robot",
    "body_twist": "robot", "se2_rate": "robot", "SkidSteerKinematics": "kinematics",
    "Terrain": "terrain", "Asphalt": "terrain", "SoftSoil": "terrain",
    "IdealTerrain": "terrain", "make_terrain": "terrain",
    "DriveParams": "actuator", "DrivePair": "actuator",
    "SDNN": "sdnn", "MLP": "sdnn", "train_lm": "sdnn", "train_scg": "sdnn",
    "default_sdnn": "sdnn", "collect_ramp_data": "sdnn",
    "RSDNN": "rsdnn", "RsdnnGains": "rsdnn",
    "ModelFreeRAC": "baselines", "ModelBasedRAC": "baselines",
    "stepinfo": "stepinfo", "StepInfo": "stepinfo", "run_actuation": "actuation",
    "NmpcParams": "nmpc", "RtiNmpc": "nmpc", "IpoptNmpc": "nmpc", "make_solver": "nmpc",
    "SafetyParams": "safety", "SafetySupervisor": "safety", "SupervisorState": "safety",
    "LemniscateParams": "reference", "lemniscate_path": "reference",
    "PoseSource": "pose_source", "make_pose_source": "pose_source",
    "SlamPoseSource": "slam_source", "make_slam_pose_source": "slam_source",
    "received_pose_metrics": "slam_source",
    "ScenarioResult": "scenarios", "run_scenario": "scenarios",
    "ClosedLoopReport": "report", "ClosedLoopParams": "batch", "run_closed_loop_set": "batch",
}

__all__ = sorted(_EXPORTS)

__getattr__ = lazy_getattr(__name__, _EXPORTS)
