"""``control_loop.report.ClosedLoopReport``: what ``vslam closed-loop --out`` writes and the
report reads — the JSON keys users read, a lossless save/load round trip, and a refused (not
guessed) file when it is old, damaged or mistyped, naming the file and the field."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from control_loop.report import (
    RECORD_KEYS,
    SLAM_KEYS,
    SUMMARY_KEYS,
    ClosedLoopReport,
    SlamFigures,
    table_cells,
)
from control_loop.scenarios import JSON_KEYS, ScenarioResult
from vslam.errors import ControlError, FormatError

TOP_KEYS = ["format_version", "barrier_O", "pose_source", "solver", "horizon_s",
            "nmpc_period_ms", "laps", "rsdnn_ki", "runs"]


def _result(config: str = "full", **kw: object) -> ScenarioResult:
    """A made-up scenario result with time series (E rises linearly to max_E)."""
    t = np.linspace(0.0, 5.0, 51)
    base = dict(terrain="asphalt", config=config, completed=True, stopped_by=None, max_E=0.12,
                rms_E=0.05, min_margin=0.28, time_capped_s=0.0, wheel_rmse=0.01,
                nmpc_ms_p50=0.1, nmpc_ms_p99=0.4, pose_source="ins", max_E_true=math.nan,
                transitions=((1.0, "NORMAL", "CAP", "E high"),), t=t, E=0.024 * t,
                pose=np.column_stack([t, t * 0, t * 0]), ref=np.column_stack([t, t, t * 0]),
                state=np.zeros(51), wheel_ref=np.ones((51, 2)), wheel_meas=np.ones((51, 2)),
                nmpc_ms=np.full(10, 0.1), sim_time_s=5.0, wall_time_s=2.0)
    base.update(kw)
    return ScenarioResult(**base)  # type: ignore[arg-type]


def _report(*results: ScenarioResult, slam: bool = False) -> ClosedLoopReport:
    figs = [SlamFigures.from_metrics({"pose_ape_rmse": 0.02, "pose_ape_se3_rmse": 0.01,
                                      "pose_rpe_rmse": 0.005, "pose_yaw_rmse_deg": 0.3,
                                      "slam_ape_se3_rmse": 0.011, "lost": 0, "delivered": 99})
            for _ in results] if slam else None
    return ClosedLoopReport.from_results(results, pose_source="slam" if slam else "ins",
                                         solver="rti", horizon_s=4.0, nmpc_period_ms=1.0,
                                         laps=0.1, rsdnn_ki=1000.0, slam_figures=figs)


def test_summary_keys_are_the_scenario_result_json_keys() -> None:
    assert SUMMARY_KEYS == JSON_KEYS
    r = _result()
    assert _report(r).runs_json()["runs"][0] == r.to_json()  # --json: exactly to_json()


def test_saved_files_hold_the_keys_users_read_and_load_back_unchanged(tmp_path: Path) -> None:
    rep = _report(_result("no-nmpc", completed=False, stopped_by="barrier crossed"),
                  _result("full"))
    path = rep.save(tmp_path)
    doc = json.loads(path.read_text())
    assert list(doc) == TOP_KEYS and doc["format_version"] == 1 and doc["barrier_O"] == 0.4
    assert list(doc["runs"][0]) == [*SUMMARY_KEYS, *RECORD_KEYS]
    assert doc["runs"][0]["max_E_true"] is None  # NaN as null, as ScenarioResult.to_json
    assert doc["runs"][1]["realtime_factor"] == pytest.approx(2.5)  # 5 s simulated in 2 s
    assert doc["runs"][1]["transitions"] == [[1.0, "NORMAL", "CAP", "E high"]]
    back = ClosedLoopReport.load(tmp_path)
    same = json.dumps(rep.to_json())  # NaN figures (tracking_cost here) as NaN: != itself
    assert json.dumps(back.to_json()) == same == json.dumps(doc)
    assert math.isnan(back.runs[0].max_E_true)
    for a, b in zip(rep.runs, back.runs, strict=True):
        assert b.series is not None and a.series is not None
        for key in ("t", "pose", "ref", "E", "state", "wheel_ref", "wheel_meas", "nmpc_ms"):
            np.testing.assert_array_equal(getattr(a.series, key), getattr(b.series, key))


def test_slam_runs_carry_their_pose_figures_in_the_order_the_cli_wrote(tmp_path: Path) -> None:
    rep = _report(_result(), slam=True)
    summary = rep.runs_json()["runs"][0]
    assert list(summary) == [*JSON_KEYS, *SLAM_KEYS, "slam", "stop_explained"]
    assert summary["slam"] == {"lost": 0, "delivered": 99}
    rep.save(tmp_path)
    record = json.loads((tmp_path / "closed_loop.json").read_text())["runs"][0]
    assert list(record) == [*SUMMARY_KEYS, *RECORD_KEYS, *SLAM_KEYS, "slam"]
    back = ClosedLoopReport.load(tmp_path / "closed_loop.json")
    assert json.dumps(back.runs_json()) == json.dumps(rep.runs_json())
    assert back.runs[0].slam_figures == rep.runs[0].slam_figures
    assert table_cells(back.runs[0])["pose APE (m)"] == "0.020"


def test_one_barrier_per_report() -> None:
    with pytest.raises(ControlError, match="one barrier O"):
        _report(_result("sdnn"), _result(barrier=0.5))


def _edit(path: Path, change: object) -> None:
    doc = json.loads(path.read_text())
    change(doc)  # type: ignore[operator]
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize(("change", "needle"), [
    (lambda d: d.pop("format_version"), "format_version: expected 1"),
    (lambda d: d.update(format_version=2), "format_version: expected 1"),
    (lambda d: d.pop("barrier_O"), "barrier_O: expected the field"),
    (lambda d: d["runs"][0].pop("max_E"), "runs[0]: max_E: expected the field"),
    (lambda d: d["runs"][0].update(completed="yes"), "runs[0]: completed: expected true or"),
    (lambda d: d["runs"][0].update(poses_rejected=1.5), "poses_rejected: expected an integer"),
    (lambda d: d.update(runs={}), "runs: expected a list"),
])
def test_old_or_mistyped_file_is_refused_naming_file_and_field(
        tmp_path: Path, change: object, needle: str) -> None:
    path = _report(_result()).save(tmp_path)
    _edit(path, change)
    with pytest.raises(FormatError) as err:
        ClosedLoopReport.load(tmp_path)
    assert str(err.value).startswith(str(path)) and needle in str(err.value)


def test_not_json_is_refused(tmp_path: Path) -> None:
    (tmp_path / "closed_loop.json").write_text("{runs: ")
    with pytest.raises(FormatError, match=r"expected a closed_loop\.json"):
        ClosedLoopReport.load(tmp_path)


def test_broken_or_incomplete_series_is_refused_unless_the_reader_takes_it(
        tmp_path: Path) -> None:
    rep = _report(_result())
    rep.save(tmp_path)
    npz = tmp_path / "asphalt_full.npz"
    series = rep.runs[0].series
    assert series is not None
    np.savez(npz, **{k: getattr(series, k) for k in ("t", "pose", "ref", "state")})
    with pytest.raises(FormatError, match=r"asphalt_full\.npz: E: expected the array"):
        ClosedLoopReport.load(tmp_path)
    npz.write_bytes(b"not a zip")
    with pytest.raises(FormatError, match=r"asphalt_full\.npz: expected a closed-loop time"):
        ClosedLoopReport.load(tmp_path)
    seen: list[tuple[Path, object]] = []
    back = ClosedLoopReport.load(tmp_path, on_series_error=lambda p, e: seen.append((p, e)))
    assert back.runs[0].series is None and seen[0][0] == npz
    assert isinstance(seen[0][1], FormatError)
    npz.unlink()  # absent: no series, told with err None
    back = ClosedLoopReport.load(tmp_path, on_series_error=lambda p, e: seen.append((p, e)))
    assert back.runs[0].series is None and seen[-1] == (npz, None)
    assert json.dumps(replace(back.runs[0], series=series).record_json()) == json.dumps(
        rep.runs[0].record_json())
