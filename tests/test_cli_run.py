"""``vslam run``: outputs and run.json keys, settings files and --set overrides, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from vslam.cli.main import main
from vslam.slam.run import ResourceMonitor, run_slam
from vslam.slam.settings import Settings

RUN_KEYS = (
    "sequence", "frames", "lost_frames", "relocalizations", "keyframes", "map_points",
    "loops_closed", "fps", "track_ms_p50", "track_ms_p95", "cpu_percent", "mem_percent",
    "peak_rss_mib",
)


def test_unknown_key_exits_2_with_the_list(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                           ) -> None:
    rc = main(["run", "synthetic:lemniscate", "--out", str(tmp_path / "o"),
               "--set", "ORBextractor.nFeaturez=2000"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("vslam: error: unknown settings key 'ORBextractor.nFeaturez'")
    assert "ORBextractor.nFeatures" in err and "Stereo.ThDepth" in err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--set", "ORBextractor.nFeatures=lots"], "expects a number"),
        (["--set", "Stereo.ThDepth=0"], "out of range"),
        (["--settings", "/nonexistent/orb.yaml"], "settings file not found"),
        (["--max-frames", "0"], "--max-frames"),
    ],
)
def test_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                           extra: list[str], needle: str) -> None:
    rc = main(["run", "synthetic:lemniscate", "--out", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and err.count("\n") == 1


def test_run_slam_writes_outputs(tmp_path: Path) -> None:
    from slam_planar_world import PlanarCorridor

    seq = PlanarCorridor(n=12, step=0.2, seed=4)
    res = run_slam(seq, Settings(), tmp_path / "run", max_frames=10, progress=False,
                   local_ba=False)
    summary = json.loads((tmp_path / "run" / "run.json").read_text())
    for k in (*RUN_KEYS, "ape_kf_rmse", "ape_odom_rmse", "rpe_odom_rmse"):
        assert k in summary, k
    assert summary["frames"] == 10 and summary["loops_closed"] == 0
    assert summary["ape_odom_rmse"] < 0.05
    assert summary["peak_rss_mib"] > 0 and 0 <= summary["cpu_percent"] <= 100
    lines = (tmp_path / "run" / "frames.tum").read_text().split("\n")
    rows = [ln.split() for ln in lines if ln and not ln.startswith("#")]
    assert len(rows) == len(res.online) == 10 and all(len(r) == 8 for r in rows)
    for name in ("keyframes.tum", "frames_final.tum"):
        assert (tmp_path / "run" / name).stat().st_size > 0


@pytest.mark.shared
def test_cli_run_kitti_with_settings_file(tmp_path: Path, shared_data: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    yaml = tmp_path / "orb.yaml"
    yaml.write_text("%YAML:1.0\nORBextractor.nFeatures: 1500\nThDepth: 35.0\n")
    out = tmp_path / "k"
    rc = main(["run", f"kitti:{shared_data / 'kitti_clip'}#90", "--out", str(out),
               "--settings", str(yaml), "--set", "ORBextractor.iniThFAST=12",
               "--max-frames", "6", "--quiet", "--no-local-ba", "--seed", "1"])
    assert rc == 0
    s = json.loads((out / "run.json").read_text())
    assert s["frames"] == 6 and s["lost_frames"] == 0
    assert s["settings"]["ORBextractor.nFeatures"] == 1500
    assert s["settings"]["Stereo.ThDepth"] == 35.0
    assert s["settings"]["ORBextractor.iniThFAST"] == 12
    assert s["ape_odom_rmse"] < 0.1


def test_rerun_recording_is_written(tmp_path: Path) -> None:
    from slam_planar_world import PlanarCorridor

    seq = PlanarCorridor(n=4, step=0.2, seed=5)
    rrd = tmp_path / "run.rrd"
    run_slam(seq, Settings(), tmp_path / "r", rerun_path=rrd, progress=False, local_ba=False)
    assert rrd.stat().st_size > 10_000


def test_resource_monitor_counts_child_processes() -> None:
    # local mapping's BA runs in a worker process: the run's CPU and memory must include it
    burn = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.5: pass"
    hold = (
        "import time\nb = bytearray(200 * 2**20)\n"
        "b[::4096] = b'x' * len(b[::4096])\ntime.sleep(1.5)"  # > the 1 s child re-listing
    )
    with ResourceMonitor(interval=0.02) as mon:
        own = mon.rss_now
        subprocess.run([sys.executable, "-c", burn], check=True)  # reaped child: CPU only
        subprocess.run([sys.executable, "-c", hold], check=True)  # live child: RSS sampled
    assert mon.cpu >= 0.45
    assert mon.peak_rss >= own + 150 * 2**20
