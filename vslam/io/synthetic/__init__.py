"""Procedural stereo world: rectified stereo pairs at any pose, named sequences, INS channel.

Public API: :class:`SyntheticWorld` (``render(T_w_cleft) -> (left, right[, depth])``),
:func:`open_synthetic` / :class:`SyntheticSequence` (``synthetic:NAME?key=value`` URIs), paths
(:func:`lemniscate`, :func:`straight`, :func:`square_loop`), the rig (:class:`CameraMount`,
:func:`camera_pose_from_robot`), world parameters and presets, INS emulation, and
:func:`synth` (render to an EuRoC folder or the robot's ROS bag).
"""

from __future__ import annotations

from vslam.io.synthetic.export import SynthOptions, synth
from vslam.io.synthetic.ins import InsNoise, ins_camera_trajectory
from vslam.io.synthetic.paths import (
    PATH_NAMES,
    RobotPath,
    lemniscate,
    make_path,
    square_loop,
    straight,
)
from vslam.io.synthetic.render import SensorModel, SyntheticWorld, default_camera
from vslam.io.synthetic.rig import CameraMount, camera_pose_from_robot, camera_poses_from_robot
from vslam.io.synthetic.sequence import (
    SyntheticConfig,
    SyntheticSequence,
    open_synthetic,
    parse_synthetic_params,
)
from vslam.io.synthetic.world import PRESETS, Scene, WorldParams, build_scene, preset

__all__ = [
    "PATH_NAMES",
    "PRESETS",
    "CameraMount",
    "InsNoise",
    "RobotPath",
    "Scene",
    "SensorModel",
    "SynthOptions",
    "SyntheticConfig",
    "SyntheticSequence",
    "SyntheticWorld",
    "WorldParams",
    "build_scene",
    "camera_pose_from_robot",
    "camera_poses_from_robot",
    "default_camera",
    "ins_camera_trajectory",
    "lemniscate",
    "make_path",
    "open_synthetic",
    "parse_synthetic_params",
    "preset",
    "square_loop",
    "straight",
    "synth",
]
