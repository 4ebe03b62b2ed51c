"""``vslam eval``: JSON shape, table output, and every bad-input case as one line + exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslam.cli.main import main
from vslam.io.bag_poses import write_bag_trajectory
from vslam.io.trajectories import read_trajectory, write_trajectory
from vslam.metrics import JSON_KEYS
from vslam.trajectory import Trajectory


def _traj(n: int = 50, t0: float = 100.0, seed: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    p = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    return Trajectory(t0 + 0.1 * np.arange(n), p,
                      Rotation.from_rotvec(rng.normal(scale=0.3, size=(n, 3))).as_quat())


@pytest.fixture()
def pair(tmp_path: Path) -> tuple[Path, Path]:
    ref = _traj()
    est = ref.transform(Rotation.from_euler("z", 0.4).as_matrix(), [1.0, 2.0, 0.0], 2.0)
    write_trajectory(ref, tmp_path / "ref.txt")
    write_trajectory(est, tmp_path / "est.txt")
    return tmp_path / "ref.txt", tmp_path / "est.txt"


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err, "expected an error line"
    line = err[-1]
    assert line.startswith("vslam: error: ")
    assert "Traceback" not in "\n".join(err)
    return line


def test_json_has_exactly_the_issue_keys(pair: tuple[Path, Path], tmp_path: Path) -> None:
    ref, est = pair
    out = tmp_path / "o.json"
    assert main(["eval", "ape", str(ref), str(est), "--align", "sim3", "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert list(got) == [*JSON_KEYS, "scale"]
    assert got["scale"] == pytest.approx(0.5, rel=1e-9)  # est is ref scaled by 2
    assert got["rmse"] == pytest.approx(0.0, abs=1e-9) and got["pairs"] == 50
    assert main(["eval", "rpe", str(ref), str(est), "--delta", "2", "--unit", "m",
                 "--align", "se3", "--json", str(out)]) == 0
    assert list(json.loads(out.read_text())) == list(JSON_KEYS)


def test_json_to_stdout_and_table(pair: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
                                  ) -> None:
    ref, est = pair
    assert main(["eval", "rpe", str(ref), str(est), "--relation", "rot-deg", "--json", "-"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["metric"] == "rpe" and got["relation"] == "rot-deg" and got["pairs"] == 49
    assert got["max"] == pytest.approx(0.0, abs=1e-6)  # a similarity keeps relative rotations
    assert main(["eval", "ape", str(ref), str(est), "--align", "posyaw"]) == 0
    out = capsys.readouterr().out
    assert "APE w.r.t. trans (m)" in out and "rmse" in out and "4-DoF" in out


def test_interpolate_and_offset_flags(tmp_path: Path) -> None:
    """EST lies on REF's segments 35 ms after REF's poses, with a 0.3 s clock offset."""
    ref = _traj(n=200, seed=1)
    k = np.arange(5, 195, 3)
    p = ref.positions[k] + 0.35 * (ref.positions[k + 1] - ref.positions[k])
    est = Trajectory(ref.timestamps[k] + 0.035 - 0.3, p, ref.quaternions[k])
    write_trajectory(ref, tmp_path / "r.txt")
    write_trajectory(est, tmp_path / "e.txt")
    base = ["eval", "ape", str(tmp_path / "r.txt"), str(tmp_path / "e.txt"), "--t-offset", "0.3",
            "--t-max-diff", "0.06", "--json"]
    assert main([*base, str(tmp_path / "n.json")]) == 0
    assert main([*base, str(tmp_path / "i.json"), "--interpolate"]) == 0
    near = json.loads((tmp_path / "n.json").read_text())
    interp = json.loads((tmp_path / "i.json").read_text())
    assert near["pairs"] == interp["pairs"] == len(est)
    steps = np.linalg.norm(ref.positions[k + 1] - ref.positions[k], axis=1)
    assert near["rmse"] == pytest.approx(0.35 * np.sqrt(np.mean(steps**2)), rel=1e-6)
    assert interp["rmse"] == pytest.approx(0.0, abs=1e-6)
    assert main([*base[:-5], "--json", str(tmp_path / "x.json")]) == 2  # no offset: no overlap


def test_kitti_drift_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    n = 400
    p = np.column_stack([np.arange(n) * 1.0, np.zeros(n), np.zeros(n)])
    q = np.tile([0, 0, 0, 1.0], (n, 1))
    write_trajectory(Trajectory(np.arange(n) * 1.0, p, q), tmp_path / "g.txt", fmt="kitti")
    write_trajectory(Trajectory(np.arange(n) * 1.0, p * 1.02, q), tmp_path / "e.txt", fmt="kitti")
    assert main(["eval", "kitti-drift", str(tmp_path / "g.txt"), str(tmp_path / "e.txt"),
                 "--json", "-"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert 2.0 < got["trans_pct"] < 2.03 and got["rot_deg_per_100m"] == pytest.approx(0.0)
    assert [x["length_m"] for x in got["per_length"]] == [100.0 * k for k in range(1, 9)]


# ---------------------------------------------------------------- bad input → exit 2
@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("1 2 3 4 5 6 7 8\n1 2 3 4 5 6 7\n", "bad.txt line 2: 7 columns, expected 8"),
        ("1 0 0 0 0 0 0 1\n2 0 0 x 0 0 0 1\n", "bad.txt line 2: column 4 is 'x', expected a num"),
        ("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 2 0\n", "has norm 2, expected a unit quaternion"),
        ("1311868164363181000 0 0 0 0 0 0 1\n", "timestamps look like nanoseconds"),
    ],
)
def test_bad_estimate_file(pair: tuple[Path, Path], tmp_path: Path, text: str, needle: str,
                           capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bad.txt").write_text(text)
    assert main(["eval", "ape", str(pair[0]), str(tmp_path / "bad.txt")]) == 2
    line = _err(capsys)
    assert needle in line and "bad.txt" in line


def test_missing_file(pair: tuple[Path, Path], tmp_path: Path,
                      capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "ape", str(pair[0]), str(tmp_path / "none.txt")]) == 2
    assert "none.txt: trajectory file not found" in _err(capsys)


def test_duplicate_and_unsorted_stamps_warn_but_run(tmp_path: Path, pair: tuple[Path, Path],
                                                    capsys: pytest.CaptureFixture[str],
                                                    caplog: pytest.LogCaptureFixture) -> None:
    text = pair[0].read_text().splitlines()
    rows = [r for r in text if not r.startswith("#")]
    # row 10 replaced by a duplicate of row 9, rows 11 and 12 swapped
    rows = [*rows[:10], rows[9], rows[12], rows[11], *rows[13:]]
    (tmp_path / "dup.txt").write_text("\n".join(rows) + "\n")
    assert main(["eval", "ape", str(tmp_path / "dup.txt"), str(pair[0]), "--json", "-"]) == 0
    assert "1 duplicated timestamp(s)" in caplog.text and "not sorted" in caplog.text
    got = json.loads(capsys.readouterr().out)
    assert got["rmse"] == pytest.approx(0.0, abs=1e-12)
    assert got["pairs"] == 49  # the stamp of the replaced row 10 has no partner within 0.01 s


def test_no_overlapping_stamps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_trajectory(_traj(t0=100.0), tmp_path / "a.txt")
    write_trajectory(_traj(t0=900.0), tmp_path / "b.txt")
    assert main(["eval", "ape", str(tmp_path / "a.txt"), str(tmp_path / "b.txt")]) == 2
    assert "no overlapping timestamps between" in _err(capsys)


def test_ns_vs_seconds_hint(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t = _traj(t0=1.4e9)
    write_trajectory(t, tmp_path / "a.txt")
    write_trajectory(t.with_timestamps(t.timestamps / 1e9), tmp_path / "c.txt")
    assert main(["eval", "ape", str(tmp_path / "a.txt"), str(tmp_path / "c.txt")]) == 2
    assert "looks like nanoseconds and the other like seconds" in _err(capsys)


def test_bag_without_topic(tmp_path: Path, pair: tuple[Path, Path],
                           capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "run.bag"
    write_bag_trajectory(_traj(n=5), bag, "/slam/pose")
    assert main(["eval", "ape", f"bag:{bag}#/gt", str(pair[1])]) == 2
    line = _err(capsys)
    assert "run.bag: no topic '/gt'; the bag has: /slam/pose (geometry_msgs/msg/PoseSt" in line


def test_too_few_poses_to_align(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_trajectory(_traj(n=2), tmp_path / "a.txt")
    assert main(["eval", "ape", str(tmp_path / "a.txt"), str(tmp_path / "a.txt"),
                 "--align", "se3"]) == 2
    assert "too few poses to align with se3: 2 (need at least 3)" in _err(capsys)


def test_kitti_length_mismatch(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_trajectory(_traj(n=10).with_timestamps(np.arange(10.0)), tmp_path / "a.txt", fmt="kitti")
    write_trajectory(_traj(n=8).with_timestamps(np.arange(8.0)), tmp_path / "b.txt", fmt="kitti")
    assert main(["eval", "ape", str(tmp_path / "a.txt"), str(tmp_path / "b.txt")]) == 2
    assert "pairing by index" in _err(capsys)


@pytest.mark.parametrize("sub", ["ape", "rpe", "kitti-drift"])
def test_help_renders(sub: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as ex:
        main(["eval", sub, "--help"])
    assert ex.value.code == 0
    assert "--t-max-diff" in capsys.readouterr().out


# ---------------------------------------------------------------- stamps: refuse, pair, warn
def test_kitti_with_times_and_kitti_vs_kitti_still_pair(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    """The stamp-less refusal leaves ``kitti:FILE#TIMES``, ``<stem>_times.txt`` and two KITTI
    files (index pairing, as evo) working: the same poses give rmse 0 over every pose."""
    t = _traj(n=40)
    write_trajectory(t, tmp_path / "est.tum")
    write_trajectory(t.with_timestamps(np.arange(40.0)), tmp_path / "gt.kitti")  # no times
    np.savetxt(tmp_path / "times.txt", t.timestamps, fmt="%.9f")
    runs = {
        "explicit_times": [f"kitti:{tmp_path / 'gt.kitti'}#{tmp_path / 'times.txt'}",
                           str(tmp_path / "est.tum")],
        "kitti_vs_kitti": [str(tmp_path / "gt.kitti"), str(tmp_path / "gt.kitti")],
    }
    for name, uris in runs.items():
        assert main(["eval", "ape", *uris, "--align", "se3", "--json", "-"]) == 0, name
        got = json.loads(capsys.readouterr().out)
        assert got["pairs"] == 40 and got["rmse"] == pytest.approx(0.0, abs=1e-9), name
        assert "warnings" not in got, name
    write_trajectory(t, tmp_path / "auto.kitti")  # stamps not 0..N-1: auto_times.txt written
    assert (tmp_path / "auto_times.txt").is_file()
    assert main(["eval", "rpe", str(tmp_path / "auto.kitti"), str(tmp_path / "est.tum"),
                 "--json", "-"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["pairs"] == 39 and got["rmse"] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.shared
def test_shared_kitti_clip_with_its_times_file(shared_data: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    """The issue's case: poses/90.txt against a stamped trajectory is refused, and with
    ``#times.txt`` it pairs all 51 poses with the clip's own ground truth written as TUM."""
    clip = shared_data / "kitti_clip"
    gt = read_trajectory(f"kitti:{clip / 'poses' / '90.txt'}#{clip / 'sequences/90/times.txt'}")
    assert len(gt) == 51 and gt.timestamps[1] == pytest.approx(0.1)
    moved = gt.transform(Rotation.from_euler("z", 0.3).as_matrix(), [5.0, -2.0, 1.0])
    write_trajectory(moved, tmp_path / "est.tum")
    assert main(["eval", "ape", str(clip / "poses" / "90.txt"), str(tmp_path / "est.tum")]) == 2
    assert "#TIMES" in _err(capsys)
    assert main(["eval", "ape", f"kitti:{clip / 'poses' / '90.txt'}#"
                 f"{clip / 'sequences' / '90' / 'times.txt'}", str(tmp_path / "est.tum"),
                 "--align", "se3", "--json", "-"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["pairs"] == 51 and got["rmse"] == pytest.approx(0.0, abs=1e-6)


def test_under_half_paired_warns_in_log_and_json(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """EST's last 30 of 50 stamps fall past REF's end: 20 pairs (40 %) warn, on stderr without
    -v and in the JSON; a clean pairing (all 50) has neither."""
    ref = _traj(n=50)
    est = ref.with_timestamps(ref.timestamps + 3.0)  # only the first 20 of est overlap ref
    write_trajectory(ref, tmp_path / "r.tum")
    write_trajectory(est, tmp_path / "e.tum")
    assert main(["eval", "ape", str(tmp_path / "r.tum"), str(tmp_path / "e.tum"),
                 "--json", "-"]) == 0
    cap = capsys.readouterr()
    got = json.loads(cap.out)
    assert got["pairs"] == 20
    assert list(got)[:len(JSON_KEYS)] == list(JSON_KEYS) and list(got)[-1] == "warnings"
    assert "only 20 of 50 poses" in got["warnings"][0]
    assert "WARNING" in cap.err and "only 20 of 50 poses" in cap.err
    assert main(["eval", "ape", str(tmp_path / "r.tum"), str(tmp_path / "r.tum"),
                 "--json", "-"]) == 0
    cap = capsys.readouterr()
    assert "warnings" not in json.loads(cap.out) and "only" not in cap.err
    assert main(["-q", "eval", "ape", str(tmp_path / "r.tum"), str(tmp_path / "e.tum")]) == 0
    assert "only 20 of 50" not in capsys.readouterr().err  # -q: errors only


@pytest.mark.shared
def test_under_half_warning_on_evo_bag_case(shared_data: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """evo's own bag case pairs 2550 of ORB-SLAM's 8362 poses: same numbers, plus a warning."""
    bag = shared_data / "trajectories" / "ROS_example.bag"
    assert main(["eval", "ape", f"bag:{bag}#groundtruth", f"bag:{bag}#ORB-SLAM", "--align",
                 "sim3", "--json", "-"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["pairs"] == 2550 and got["rmse"] == pytest.approx(5.404707, abs=1e-6)
    assert got["warnings"] == [
        f"only 2550 of 8362 poses of {bag}#ORB-SLAM are paired (30 %): the metric covers under "
        "half of the shorter trajectory; check the stamps, --t-max-diff and --t-offset"]


# ---------------------------------------------------------------- the CLI frame
def test_version_verbosity_and_defaults_in_help(capsys: pytest.CaptureFixture[str]) -> None:
    """--version prints the installed version; -v/-q parse before and after the subcommand;
    every subcommand's --help shows defaults."""
    from importlib.metadata import version

    from vslam.cli.main import build_parser

    with pytest.raises(SystemExit) as ex:
        main(["--version"])
    assert ex.value.code == 0
    assert capsys.readouterr().out.strip() == f"vslam {version('vslam-workbench')}"
    parser = build_parser()
    for argv in (["-v", "eval", "ape", "a", "b"], ["eval", "ape", "a", "b", "-v"],
                 ["eval", "ape", "-q", "a", "b"], ["-q", "info", "x"], ["run", "x", "--out", "o",
                                                                         "-q"]):
        parser.parse_args(argv)  # no SystemExit
    # defaults the subcommand modules do not spell out themselves, added by main's formatter
    shown = {"run": "(default: auto)", "synth": "(default: euroc)", "sweep": "(default: 3600.0)",
             "report": "(default: auto)", "demo": "(default: 2)"}
    for cmd, text in shown.items():
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        assert text in " ".join(capsys.readouterr().out.split()), cmd


def test_output_files_respect_umask(pair: tuple[Path, Path], tmp_path: Path) -> None:
    """--json files are created 0666 & ~umask (0644 under umask 022), not mkstemp's 0600."""
    import os
    import stat

    old = os.umask(0o022)
    try:
        assert main(["eval", "ape", str(pair[0]), str(pair[1]), "--json",
                     str(tmp_path / "o.json")]) == 0
        os.umask(0o027)
        assert main(["eval", "ape", str(pair[0]), str(pair[1]), "--json",
                     str(tmp_path / "p.json")]) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "o.json").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "p.json").stat().st_mode) == 0o640
    assert not list(tmp_path.glob(".*.tmp"))  # no temp file left behind
