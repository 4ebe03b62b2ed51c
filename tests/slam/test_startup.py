"""Start-up figures: the process age behind run.json's ``first_pose_s`` (issue 19)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from vslam.slam import startup
from vslam.slam.run import run_slam
from vslam.slam.settings import Settings


def test_process_age_counts_from_the_process_start_not_from_python() -> None:
    """A child that sleeps 0.6 s before asking: its age is at least that, at most the wall
    time the parent saw from before the child was spawned to after it exited."""
    code = (
        "import time; time.sleep(0.6)\n"
        "from vslam.slam.startup import process_age_s\n"
        "print(process_age_s())\n"
    )
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    wall = time.perf_counter() - t0
    age = float(proc.stdout)
    assert 0.6 <= age <= wall + 0.02  # /proc counts in 10 ms ticks


def test_process_age_without_proc_falls_back_to_psutil(monkeypatch: pytest.MonkeyPatch) -> None:
    exact = startup.process_age_s()

    def no_proc() -> float:
        raise OSError("no /proc")

    monkeypatch.setattr(startup, "_proc_age_s", no_proc)
    coarse = startup.process_age_s()
    assert abs(coarse - exact) < 1.5  # psutil's boot-time base may be whole seconds


@pytest.mark.shared
def test_run_json_states_the_time_to_the_first_pose(tmp_path: Path, shared_data: Path) -> None:
    """``first_pose_s`` lies between this process's age before the run and after it."""
    before = startup.process_age_s()
    res = run_slam(f"kitti:{shared_data / 'kitti_clip'}#90", Settings(), tmp_path / "run",
                   max_frames=2, progress=False)
    after = startup.process_age_s()
    assert res.summary["tracked_frames"] >= 1
    assert before <= res.summary["first_pose_s"] <= after
