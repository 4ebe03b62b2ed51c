"""``vslam run``: outputs and run.json keys, settings files and --set overrides, bad input."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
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
    from tests.support.slam_planar_world import PlanarCorridor

    seq = PlanarCorridor(n=12, step=0.2, seed=4)
    res = run_slam(seq, Settings(), tmp_path / "run", max_frames=10, progress=False,
                   local_ba=False)
    summary = json.loads((tmp_path / "run" / "run.json").read_text())
    for k in (*RUN_KEYS, "ape_kf_rmse", "ape_odom_rmse", "rpe_odom_rmse"):
        assert k in summary, k
    assert summary["frames"] == 10 and summary["loops_closed"] == 0
    assert summary["realtime"] is None  # every frame tracked: not a real-time replay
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
    from tests.support.slam_planar_world import PlanarCorridor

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


def test_out_on_a_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--out naming an existing file: exit 2, one line naming it, the file untouched."""
    target = tmp_path / "notes.txt"
    target.write_text("keep me\n")
    rc = main(["run", "synthetic:lemniscate", "--out", str(target), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith(f"vslam: error: {target}: exists and is not a folder")
    assert err.count("\n") == 1 and target.read_text() == "keep me\n"


@pytest.mark.shared
def test_damaged_images_are_counted_warned_and_strict_keeps_outputs(
        tmp_path: Path, shared_data: Path, capsys: pytest.CaptureFixture[str],
        caplog: pytest.LogCaptureFixture) -> None:
    """A KITTI copy with frame 2's left PNG cut to 300 bytes and frame 4's right PNG empty:
    both frames are missing from frames.tum, run.json counts and names them, the warning comes
    at the frame (before frame 3 is tracked); --strict stops at frame 2 with frames 0-1 kept."""
    from tests.bad_input.test_run import kitti_copy

    root = kitti_copy(tmp_path, {"image_0/000002.png": 300, "image_1/000004.png": 0},
                      shared_data)
    seq = root / "sequences" / "90"
    common = ["--no-local-ba", "--no-loop-closure", "--seed", "1"]  # not -q: it hides warnings
    out = tmp_path / "run"
    order: list[str] = []

    import vslam.slam.system as system

    real_track = system.Slam.track

    def track(self: system.Slam, frame: object) -> object:
        order.append(f"track {frame.index}")  # type: ignore[attr-defined]
        return real_track(self, frame)  # type: ignore[arg-type]

    class Spy(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            if "frame skipped" in record.getMessage():
                order.append("warn")

    spy = Spy(level=logging.WARNING)
    logging.getLogger("vslam.io.sequences").addHandler(spy)
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(system.Slam, "track", track)
            rc = main(["run", f"kitti:{root}#90", "--out", str(out), "--max-frames", "6",
                       *common])
    finally:
        logging.getLogger("vslam.io.sequences").removeHandler(spy)
    assert rc == 0
    # the warning for frame 2 comes after frame 1 is tracked and before frame 3
    assert order[:4] == ["track 0", "track 1", "warn", "track 3"], order
    s = json.loads((out / "run.json").read_text())
    assert s["skipped_frames"] == 2 and s["frames"] == 6 and s["completed"] is True
    assert [(r["index"], Path(r["file"])) for r in s["skipped"]] == [
        (2, seq / "image_0" / "000002.png"), (4, seq / "image_1" / "000004.png")]
    assert "truncated PNG" in s["skipped"][0]["reason"]
    assert "empty file (0 bytes)" in s["skipped"][1]["reason"]
    stamps = np.loadtxt(out / "frames.tum", ndmin=2)[:, 0]
    assert np.allclose(stamps, [0.0, 0.1, 0.3, 0.5, 0.6, 0.7])  # times.txt minus 0.2, 0.4
    capsys.readouterr()

    strict = tmp_path / "strict"
    rc = main(["run", f"kitti:{root}#90", "--out", str(strict), "--strict", *common])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith(
        f"vslam: error: {seq / 'image_0' / '000002.png'}: unreadable image: truncated PNG")
    s = json.loads((strict / "run.json").read_text())
    assert s["completed"] is False and s["frames"] == 2 and s["skipped_frames"] == 1
    assert "000002.png" in s["error"]
    assert np.allclose(np.loadtxt(strict / "frames.tum", ndmin=2)[:, 0], [0.0, 0.1])


@pytest.mark.shared
def test_run_json_records_the_camera_used(tmp_path: Path, shared_data: Path,
                                          caplog: pytest.LogCaptureFixture) -> None:
    """ORB-SLAM3's KITTI00-02 camera (fx 718.856) in --settings on the clip: run.json's camera
    and settings.camera are calib.txt's (fx 707.0912, bf 379.8145), the file's is kept aside,
    and the difference is warned."""
    yaml_path = tmp_path / "KITTI00-02.yaml"
    yaml_path.write_text(
        "%YAML:1.0\nCamera.type: \"PinHole\"\nCamera.fx: 718.856\nCamera.fy: 718.856\n"
        "Camera.cx: 607.1928\nCamera.cy: 185.2157\nCamera.width: 1241\nCamera.height: 376\n"
        "Camera.bf: 386.1448\nORBextractor.nFeatures: 1500\n")
    out = tmp_path / "k"
    with caplog.at_level(logging.WARNING):
        rc = main(["run", f"kitti:{shared_data / 'kitti_clip'}#90", "--out", str(out),
                   "--settings", str(yaml_path), "--max-frames", "2",
                   "--no-local-ba", "--no-loop-closure"])
    assert rc == 0
    s = json.loads((out / "run.json").read_text())
    for cam in (s["camera"], s["settings"]["camera"]):
        assert cam["fx"] == pytest.approx(707.0912) and cam["cx"] == pytest.approx(601.8873)
        assert cam["fx"] * cam["baseline"] == pytest.approx(379.8145)
        assert (cam["width"], cam["height"]) == (1226, 370)
    assert s["settings_file_camera"]["fx"] == pytest.approx(718.856)
    assert s["settings"]["ORBextractor.nFeatures"] == 1500
    assert "fx 718.856 vs 707.091" in caplog.text


def test_stdout_is_one_json_line(tmp_path: Path) -> None:
    """`vslam run … | python -m json.tool` works: stdout of the real console script holds the
    summary line only, logs (a settings warning here) go to stderr, no progress bar off a tty."""
    yaml_path = tmp_path / "s.yaml"
    yaml_path.write_text("%YAML:1.0\nORBextractor.nFeatures: 500\nfoo: 1\n")
    proc = subprocess.run(
        [str(Path(sys.executable).with_name("vslam")), "run",
         "synthetic:straight?duration=1&width=320&height=240",
         "--out", str(tmp_path / "o"), "--settings", str(yaml_path), "--max-frames", "3",
         "--no-local-ba", "--no-loop-closure"],
        capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 1, proc.stdout
    summary = json.loads(lines[0])
    assert summary["frames"] == 3
    assert "foo" in proc.stderr and "tracking" not in proc.stderr  # warning yes, bar no


def _tum_stamps(path: Path) -> list[float]:
    rows = [ln.split() for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    return [float(r[0]) for r in rows]


@pytest.mark.slow  # ~10 s to build the synthetic world, then the run (23 s under load)
def test_realtime_drops_frames_and_only_tracked_ones_have_poses(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--realtime at 4x the camera (80 frames in 4 s of camera time, 1 s of wall time): a
    2-core machine cannot track 80 frames/s, so frames drop; every frame is either tracked or
    dropped, frames.tum holds exactly the tracked frames' stamps (without --realtime:
    test_run_slam_writes_outputs)."""
    from vslam.io import open_sequence

    uri = "synthetic:lemniscate?laps=0.02"
    with open_sequence(uri) as seq:
        stamps = np.asarray(seq.timestamps(), dtype=np.float64)
    out = tmp_path / "rt"
    rc = main(["run", uri, "--out", str(out), "--realtime", "--realtime-speed", "4",
               "--no-loop-closure", "--seed", "1"])
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0
    s = json.loads((out / "run.json").read_text())
    rt = s["realtime"]
    assert rt["speed"] == 4.0 and rt["frames_total"] == len(stamps) == 80
    assert rt["dropped_frames"] > 0 and line["dropped_frames"] == rt["dropped_frames"]
    assert rt["dropped_frames"] + rt["frames_processed"] == len(stamps)
    assert rt["frames_processed"] == s["frames"]
    assert rt["dropped_fraction"] == pytest.approx(rt["dropped_frames"] / 80, abs=1e-4)
    dropped = set(rt["dropped"])
    assert len(dropped) == rt["dropped_frames"] and dropped <= set(range(80))
    processed = [float(stamps[i]) for i in range(80) if i not in dropped]
    online = _tum_stamps(out / "frames.tum")
    # tracked = processed minus lost: frames.tum has those stamps, in order, and no other
    assert len(online) == len(processed) - s["lost_frames"] == rt["poses"]
    assert set(online) <= set(processed) and online == sorted(online)
    assert not set(online) & {float(stamps[i]) for i in dropped}
    assert rt["latency_ms_p50"] > 0 and rt["latency_ms_p99"] >= rt["latency_ms_p50"]


FAKE_RUN = '''\
import json, sys
from pathlib import Path
argv = sys.argv[1:]
out = Path(argv[argv.index("--out") + 1])
out.mkdir(parents=True, exist_ok=True)
(out / "run.json").write_text(json.dumps({"frames": 5, "argv": argv, "ape_odom_rmse": 0.01,
                                          "ape_kf_rmse": 0.01, "cpu_percent": 10.0}))
'''


def test_sweep_realtime_reaches_every_run_and_its_key(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """vslam sweep --realtime passes --realtime --realtime-speed X to each run (a stand-in
    launcher records its argv), and the flag is part of the run key: the same grid without it
    runs again, --realtime and --realtime-speed 1 are one key."""
    from tuning.store import ResultsStore

    script = tmp_path / "fake_run.py"
    script.write_text(FAKE_RUN)
    grid = tmp_path / "g.yaml"
    grid.write_text("ORBextractor.nFeatures: [1000, 2000]\n")
    db = tmp_path / "r.sqlite"

    def sweep(*extra: str) -> str:
        rc = main(["sweep", "synthetic:straight?duration=1", "--grid", str(grid), "--db",
                   str(db), "--out", str(tmp_path / "out"), "--workers", "1", "--no-plot",
                   "--launcher", f"{sys.executable} {script}", *extra])
        err = capsys.readouterr().err
        assert rc == 0, err
        return err

    assert "ran 2, skipped 0" in sweep("--realtime", "--realtime-speed", "2")
    with ResultsStore(db) as store:
        argvs = [r.metrics["argv"] for r in store.rows()]
    assert len(argvs) == 2
    assert all(a[-3:] == ["--realtime", "--realtime-speed", "2.0"] for a in argvs), argvs
    assert "ran 2, skipped 0" in sweep()  # not real time: other runs
    assert "ran 2, skipped 0" in sweep("--realtime")
    assert "ran 0, skipped 2" in sweep("--realtime", "--realtime-speed", "1")
    with ResultsStore(db) as store:
        tails = sorted(tuple(r.metrics["argv"][-3:]) for r in store.rows())
    assert sum(t == ("--realtime", "--realtime-speed", "1.0") for t in tails) == 2
    assert sum("--realtime" not in t for t in tails) == 2
