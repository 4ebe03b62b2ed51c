"""The package tops' public names are the project's contract (users import them): every name
recorded here stays in the top's ``__all__`` and resolves to an object defined in that package.
Recorded from the tops' ``__all__`` on 2026-12-22 (session 9); a name may be added freely, but
removing or renaming one must go through a deprecation first (then update this record)."""

from __future__ import annotations

import importlib
import inspect

import pytest

#: package top -> the public names it exported when recorded (space-separated).
RECORDED: dict[str, str] = {
    "vslam": "StereoCamera StereoFrame StereoSequence Trajectory VslamError",
    "vslam.io": "open_sequence read_trajectory write_trajectory",
    "vslam.metrics": (
        "ALIGN_METHODS AlignMethod Alignment Association AssociationSettings DELTA_UNITS "
        "DriftResult ErrorStats JSON_KEYS KITTI_LENGTHS MetricResult RELATIONS Relation "
        "align_trajectory ape ape_errors associate error_stats interpolate_trajectory "
        "kitti_drift kitti_segment_errors matching_time_indices pairs_by_angle pairs_by_index "
        "pairs_by_path rpe rpe_errors umeyama "
    ),
    "vslam.slam": (
        "Pose RunResult Settings Slam apply_overrides load_settings run_slam settings_hash "
        "valid_keys "
    ),
    "vslam.slam.frontend": (
        "Features Frame FreezeDetector FrontEnd OrbExtractor OrbParams PoseResult Pyramid "
        "StereoMatches StereoParams TH_HIGH TH_LOW TrackResult TrackState Tracker "
        "TrackerOptions build_pyramid hamming_pairs knn_match match_stereo optimize_pose "
        "search_by_projection "
    ),
    "vslam.slam.backend": (
        "BAProblem BAResult BAWorker BackendUnavailableError BundleAdjustmentError "
        "GlobalBAError GlobalBAParams GlobalBundleAdjuster KeyFrame KeyframeDatabase "
        "KeyframeHook LocalBAParams LocalMapper LocalMappingOptions Map PoseGraphError "
        "PoseGraphParams bundle_adjust commit_pair map_problem optimize_essential_graph "
        "triangulate_pair window_problem write_back "
    ),
    "vslam.slam.places": (
        "BowVector EssentialGraph LoopClosedEvent LoopCloser LoopClosingParams "
        "LoopConsistency LoopKeyframe LoopVerification LoopVerifyError LoopVerifyParams "
        "PlaceIndex PlaceIndexError Vocabulary bow_score descriptors_from_sequences "
        "estimate_se3_ransac verify_loop "
    ),
    "tuning": (
        "CellStat CellSummary Grid LocalExecutor PAPER_GRID Ranking RayExecutor ResultsStore "
        "RunCommand RunJob RunKey RunRow SearchSpace SweepConfig SweepResult best_cell "
        "cell_stats load_grid make_jobs run_jobs run_sweep settings_hash summarize "
    ),
    "control_loop": (
        "Asphalt ClosedLoopParams ClosedLoopReport DrivePair DriveParams IdealTerrain "
        "IpoptNmpc LemniscateParams MLP ModelBasedRAC ModelFreeRAC NmpcParams Plant "
        "PoseSource RSDNN RobotParams RsdnnGains RtiNmpc SDNN SafetyParams SafetySupervisor "
        "ScenarioResult SkidSteerKinematics SkidSteerRobot SlamPoseSource SoftSoil StepInfo "
        "SupervisorState Terrain body_twist collect_ramp_data default_sdnn lemniscate_path "
        "make_pose_source make_slam_pose_source make_solver make_terrain "
        "received_pose_metrics run_actuation run_closed_loop_set run_scenario se2_rate "
        "stepinfo train_lm train_scg wheel_jacobian "
    ),
    "reports": "Report build_report",
}


@pytest.mark.parametrize("top", sorted(RECORDED))
def test_recorded_names_stay_exported(top: str) -> None:
    """A recorded name missing from ``__all__`` breaks users' imports without a warning."""
    missing = sorted(set(RECORDED[top].split()) - set(importlib.import_module(top).__all__))
    assert not missing, f"{top} no longer exports {missing} (deprecate first)"


@pytest.mark.parametrize("top", sorted(RECORDED))
def test_every_exported_name_resolves_inside_its_package(top: str) -> None:
    """Each ``__all__`` name resolves; classes and functions come from the package's own modules
    (the root package for the SLAM rooms, which re-export each other's errors)."""
    mod = importlib.import_module(top)
    root = top.split(".")[0]
    for name in mod.__all__:
        obj = getattr(mod, name)
        home = getattr(obj, "__module__", None)
        if (inspect.isclass(obj) or inspect.isfunction(obj)) and isinstance(home, str):
            assert home.split(".")[0] == root, f"{top}.{name} comes from {home}"


def test_the_named_entry_points_of_the_issue() -> None:
    """The names scripts use most (issue 18's list) resolve to callables."""
    import control_loop
    import vslam.slam

    for fn in (control_loop.run_scenario, control_loop.make_pose_source, vslam.slam.run_slam):
        assert callable(fn)
