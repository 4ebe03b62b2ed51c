"""Monte-Carlo safety figures (``control_loop.monte_carlo``, ``vslam closed-loop
--monte-carlo``) and the stale-pose stop explanation (``slam_source.explain_stale_stop``).

The aggregation is checked on made-up runs against statistics computed by hand, the Wilson
interval against its formula and scipy, the real runs against direct ``run_scenario`` calls
with the same seed, and the explanation against a SLAM-like source whose processing times
the test chose (and against reruns with the flags it suggests)."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from control_loop.monte_carlo import (
    McProgress,
    McRun,
    McRunSpec,
    MonteCarloParams,
    MonteCarloResult,
    RunOptions,
    run_monte_carlo,
    stop_kind,
    wilson_interval,
)
from control_loop.safety import SafetyParams
from control_loop.scenarios import CLOSED_LOOP_GAINS, run_scenario
from control_loop.scheduler import SchedulerParams
from control_loop.slam_source import CaptureRecord, SlamSourceParams, explain_stale_stop
from vslam.cli.main import main
from vslam.errors import ControlError, FormatError

BARRIER = "barrier crossed (E = 0.412 m >= O = 0.400 m)"
#: Made-up per-seed outcomes on asphalt: (max_E, max_E_true, path dev, stopped_by).
FAKE_ASPHALT = {
    0: (0.10, 0.12, 0.05, None),
    1: (0.20, 0.22, 0.07, None),
    2: (0.30, 0.41, 0.30, BARRIER),
    3: (0.05, 0.06, 0.02, "stale pose (0.612 s > 0.500 s)"),
    4: (0.25, 0.24, 0.09, "stale pose (0.700 s > 0.500 s)"),
}


def fake_runner(spec: McRunSpec, progress: Any = None) -> McRun:
    """A stand-in for ``run_one``: asphalt runs from ``FAKE_ASPHALT``; soft-soil runs
    complete with max E = seed / 10 (true E twice that); no simulation."""
    if progress is not None:
        progress(0.5)
    if spec.terrain == "asphalt":
        e, et, dev, stop = FAKE_ASPHALT[spec.seed]
    else:
        e, et, dev, stop = spec.seed / 10, spec.seed / 5, spec.seed / 20, None
    return McRun(spec.terrain, spec.config, spec.seed, stop is None, stop, e, et, dev, rms_E=e / 2)


def test_summary_matches_hand_computed_statistics() -> None:
    events: list[McProgress] = []
    res = run_monte_carlo(
        MonteCarloParams(n=5, terrains=("asphalt", "soft-soil"), configs=("full",), workers=1),
        RunOptions(), runner=fake_runner, on_progress=events.append,
    )
    assert [(r.terrain, r.seed) for r in res.runs] == [
        *(("asphalt", s) for s in range(5)), *(("soft-soil", s) for s in range(5))]
    a, s = res.cells
    assert (a.terrain, a.config, a.n, s.terrain) == ("asphalt", "full", 5, "soft-soil")
    # max E 0.10 0.20 0.30 0.05 0.25: sorted 0.05 0.10 0.20 0.25 0.30; p95 at rank 3.8.
    assert a.max_E.mean == pytest.approx(0.18)
    assert a.max_E.p50 == pytest.approx(0.20)
    assert a.max_E.p95 == pytest.approx(0.25 + 0.8 * 0.05)
    assert a.max_E.max == pytest.approx(0.30)
    # true E 0.12 0.22 0.41 0.06 0.24: sorted 0.06 0.12 0.22 0.24 0.41.
    assert a.max_E_true.mean == pytest.approx(0.21)
    assert a.max_E_true.p50 == pytest.approx(0.22)
    assert a.max_E_true.p95 == pytest.approx(0.24 + 0.8 * 0.17)
    assert a.max_path_dev_true.max == pytest.approx(0.30)
    assert a.max_path_dev_true.mean == pytest.approx(0.106)
    assert a.barrier_stops == 1 and a.p_barrier == pytest.approx(0.2)
    assert a.other_stops == {"stale pose": 2}
    assert a.completed == 2
    assert (a.worst_seed, a.worst_max_E_true) == (2, pytest.approx(0.41))
    # Wilson 95 % for 1 of 5 by hand: centre (p + z²/2n)/(1 + z²/n), half-width
    # z/(1 + z²/n)·sqrt(p(1−p)/n + z²/4n²).
    z = 1.959963984540054
    den = 1 + z * z / 5
    centre = (0.2 + z * z / 10) / den
    half = z / den * math.sqrt(0.2 * 0.8 / 5 + z * z / 100)
    assert a.p_barrier_ci95 == pytest.approx((centre - half, centre + half), abs=1e-12)
    assert a.p_barrier_ci95 == pytest.approx((0.0362, 0.6245), abs=1e-4)
    # soft soil: max E 0 .1 .2 .3 .4, all completed, worst seed 4 (true E 0.8).
    assert s.max_E.mean == pytest.approx(0.2) and s.max_E.p95 == pytest.approx(0.38)
    assert s.barrier_stops == 0 and s.other_stops == {} and s.completed == 5
    assert s.p_barrier_ci95[0] == 0.0 and s.p_barrier_ci95[1] == pytest.approx(
        z * z / 5 / (1 + z * z / 5))
    assert (s.worst_seed, s.worst_max_E_true) == (4, pytest.approx(0.8))
    # Progress: each run's start, its half-way report, its end (with the run), in order.
    assert [(e.spec.index, e.fraction, e.run is not None) for e in events[:3]] == [
        (0, 0.0, False), (0, 0.5, False), (0, 1.0, True)]
    assert sum(e.run is not None for e in events) == 10


def test_first_seed_offsets_every_run_and_nan_true_errors_are_left_out() -> None:
    def runner(spec: McRunSpec, progress: Any = None) -> McRun:
        et = math.nan if spec.seed == 11 else 0.1 * spec.seed
        return McRun(spec.terrain, spec.config, spec.seed, True, None, 0.1, et, 0.0)

    res = run_monte_carlo(MonteCarloParams(n=3, seed=10, terrains=("asphalt",),
                                           configs=("sdnn",), workers=1), runner=runner)
    assert [r.seed for r in res.runs] == [10, 11, 12]
    assert res.settings["seeds"] == [10, 11, 12]
    c = res.cells[0]
    assert c.max_E_true.n == 2 and c.max_E_true.mean == pytest.approx(1.1)
    assert c.worst_seed == 12


def test_process_pool_gives_the_in_process_result() -> None:
    params = MonteCarloParams(n=5, terrains=("asphalt", "soft-soil"), configs=("full",),
                              workers=1)
    here = run_monte_carlo(params, runner=fake_runner)
    pooled = run_monte_carlo(replace(params, workers=2), runner=fake_runner,
                             on_progress=lambda e: None)
    assert pooled.runs == here.runs and pooled.cells == here.cells


@pytest.mark.parametrize(("k", "n"), [(0, 1), (0, 3), (1, 3), (3, 3), (2, 8), (7, 20), (50, 50)])
def test_wilson_interval_matches_scipy(k: int, n: int) -> None:
    from scipy.stats import binomtest

    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = wilson_interval(k, n)
    assert (lo, hi) == pytest.approx((ci.low, ci.high), abs=1e-12)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_wilson_interval_refuses_impossible_counts() -> None:
    for k, n in ((1, 0), (4, 3), (-1, 3)):
        with pytest.raises(ControlError):
            wilson_interval(k, n)


def test_stop_kinds_group_reasons_without_their_numbers() -> None:
    assert stop_kind("stale pose (0.612 s > 0.500 s)") == "stale pose"
    assert stop_kind(BARRIER) == "barrier crossed"
    assert stop_kind("pose fault: pose inconsistent with the wheels (d² = 40.1 > 21.1) "
                     "for 0.25 s") == "pose fault: pose inconsistent with the wheels"
    assert stop_kind("sensor dropout") == "sensor dropout"


def test_save_load_round_trip_and_an_edited_file_is_refused(tmp_path: Path) -> None:
    res = run_monte_carlo(MonteCarloParams(n=5, terrains=("asphalt",), configs=("full",),
                                           workers=1), runner=fake_runner)
    path = res.save(tmp_path / "monte_carlo.json")
    back = MonteCarloResult.load(path)
    assert back.runs == res.runs and back.cells == res.cells
    doc = json.loads(path.read_text())
    assert doc["cells"][0]["other_stops"] == {"stale pose": 2}
    doc["runs"][2]["stopped_by"] = None  # the barrier stop edited away, the summary kept
    path.write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="cells"):
        MonteCarloResult.load(path)
    path.write_text("{}")
    with pytest.raises(FormatError, match="schema"):
        MonteCarloResult.load(path)


def test_params_refuse_counts_below_one() -> None:
    for kw in ({"n": 0}, {"n": -3}, {"n": 2, "workers": 0}):
        with pytest.raises(ControlError):
            MonteCarloParams(**kw)  # type: ignore[arg-type]


def test_ray_missing_is_one_line(monkeypatch: pytest.MonkeyPatch,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ControlError, match="needs Ray"):
        run_monte_carlo(MonteCarloParams(n=1, executor="ray"), runner=fake_runner)
    rc = main(["closed-loop", "--quiet", "--pose-source", "truth", "--monte-carlo", "2",
               "--executor", "ray"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "needs Ray" in err[0]


@pytest.mark.slow
def test_cli_monte_carlo_runs_equal_direct_runs_with_the_same_seed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    laps = 0.03
    rc = main(["closed-loop", "--quiet", "--pose-source", "truth", "--terrain", "asphalt",
               "--config", "no-nmpc", "--laps", str(laps), "--monte-carlo", "3",
               "--seed", "5", "--workers", "2", "--out", str(tmp_path)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "P(barrier stop)" in out and "asphalt" in out
    doc = json.loads((tmp_path / "monte_carlo.json").read_text())
    assert [r["seed"] for r in doc["runs"]] == [5, 6, 7]
    for rec in doc["runs"]:
        s = rec["seed"]
        direct = run_scenario(
            "asphalt", "no-nmpc", pose_source="truth", laps=laps, seed=s,
            scheduler_params=SchedulerParams(seed=s),
            safety_params=SafetyParams(pose_timeout_s=0.5), gains=CLOSED_LOOP_GAINS,
        )
        assert rec["max_E"] == direct.max_E
        assert rec["max_E_true"] == direct.max_E_true
        assert rec["max_path_dev_true"] == direct.max_path_dev_true
        assert rec["completed"] == direct.completed
    # The seed reaches the terrain: three seeds, three different runs.
    assert len({r["max_E"] for r in doc["runs"]}) == 3
    cell = doc["cells"][0]
    maxes = [r["max_E"] for r in doc["runs"]]
    assert cell["max_E"]["max"] == max(maxes)
    assert cell["max_E"]["p50"] == pytest.approx(float(np.median(maxes)))


# --------------------------------------------------------------------------- stale poses
class LateSlam:
    """A SLAM-like pose source: the true pose at 20 Hz, delivered after a processing time
    the test chooses (``proc_ms(stamp)`` × ``time_scale``), one frame at a time (a frame
    captured while busy is dropped); keeps :class:`CaptureRecord` s as the real one does."""

    noise_sigma = (0.03, 0.01)
    noise_tau = 0.0
    name = "slam"

    def __init__(self, proc_ms: Any, time_scale: float = 1.0) -> None:
        self.params = SlamSourceParams(time_scale=time_scale)
        self.rate_hz = 20.0
        self.delay_s = 1.5
        self._proc = proc_ms
        self._k = 0
        self._busy = -math.inf
        self._pending: list[int] = []
        self.records: list[CaptureRecord] = []

    def measure(self, t: float, true_pose: Any) -> tuple[Any, float] | None:
        """Capture on the 20 Hz grid, deliver what is ready (newest wins)."""
        cap = self._k / self.rate_hz
        if t + 1e-9 >= cap:
            self._k += 1
            k = len(self.records)
            pose = np.array(true_pose, dtype=np.float64)
            if self._busy > cap + 1e-9:
                self.records.append(CaptureRecord(k, cap, pose, "busy"))
            else:
                proc = float(self._proc(cap))
                ready = cap + proc * 1e-3 * self.params.time_scale
                self._busy = ready
                self.records.append(CaptureRecord(k, cap, pose, "pending", track_ms=proc,
                                                  proc_ms=proc, ready=ready, pose=pose))
                self._pending.append(k)
        out = None
        while self._pending and self.records[self._pending[0]].ready <= t + 1e-9:
            out = self._pending.pop(0)
        if out is None:
            return None
        rec = self.records[out]
        self.records[out] = replace(rec, status="delivered", delivered_at=t)
        return rec.pose, rec.stamp


def _slow_at_2s(stamp: float) -> float:
    """40 ms per frame, except 900 ms for the frame captured at t = 2 s."""
    return 900.0 if abs(stamp - 2.0) < 1e-6 else 40.0


def _run(source: Any, timeout: float) -> Any:
    return run_scenario("asphalt", "no-nmpc", pose_source=source, laps=0.02, seed=0,
                        safety_params=SafetyParams(pose_timeout_s=timeout))


def test_stale_pose_stop_names_the_slam_time_and_the_rerun_flags() -> None:
    src = LateSlam(_slow_at_2s)
    res = _run(src, 0.5)
    assert res.stopped_by is not None and res.stopped_by.startswith("stale pose")
    text = explain_stale_stop(src, res.stopped_by, res.brake_s, 0.5)
    assert text is not None
    assert "the SLAM took 0.90 s" in text
    assert "captured at t=2.00 s" in text
    proc = [r.proc_ms for r in src.records if math.isfinite(r.proc_ms)]
    assert f"p99 track {np.percentile(proc, 99) / 1e3:.2f} s" in text
    assert "after t=1.95 s" in text  # the last pose that did arrive
    # Within the timeout with a 2× margin: 0.5 · 0.5 s / 0.9 s = 0.277… → 0.27; the pose
    # captured at 2 s arrives 0.95 s after the one of 1.95 s: × 1.2, up to 0.05 s → 1.15.
    assert "--slam-time-scale 0.27" in text and "--pose-timeout-s 1.15" in text
    # Either suggestion, taken, runs the same drive without the stop.
    assert _run(LateSlam(_slow_at_2s, time_scale=0.27), 0.5).completed
    assert _run(LateSlam(_slow_at_2s), 1.15).completed


def test_stale_pose_explanation_mentions_the_scale_and_only_explains_stale_stops() -> None:
    src = LateSlam(_slow_at_2s, time_scale=2.0)  # 450 ms measured × 2
    src._proc = lambda s: 450.0 if abs(s - 2.0) < 1e-6 else 20.0
    res = _run(src, 0.5)
    text = explain_stale_stop(src, res.stopped_by, res.brake_s, 0.5)
    assert text is not None and "took 0.90 s" in text
    assert "450 ms measured here × --slam-time-scale 2" in text
    assert "--slam-time-scale 0.55" in text  # 2 · 0.25 / 0.9 = 0.555…
    assert explain_stale_stop(src, BARRIER, res.brake_s, 0.5) is None
    assert explain_stale_stop(src, None, None, 0.5) is None


@pytest.mark.slow
def test_real_slam_too_slow_stops_on_stale_poses_and_says_why(tmp_path: Path) -> None:
    rc = main(["closed-loop", "--quiet", "--terrain", "asphalt", "--config", "no-nmpc",
               "--laps", "0.02", "--pose-source", "slam", "--slam-time-scale", "20",
               "--out", str(tmp_path)])
    assert rc == 0
    run = json.loads((tmp_path / "closed_loop.json").read_text())["runs"][0]
    assert run["stopped_by"].startswith("stale pose")
    text = run["stop_explained"]
    assert text.startswith("stale pose: the SLAM took ")
    # The number it names is the SLAM's own processing time of the late frame × 20 (the
    # text shows both), and it must exceed what the 0.5 s timeout allows after the last
    # pose's 20 Hz capture, or the run would not have stopped.
    took = float(text.split("took ")[1].split(" s")[0])
    measured_ms = float(text.split("(")[2].split(" ms measured")[0])
    # the text rounds the measured ms to an integer: ±0.5 ms × 20
    assert measured_ms > 0 and took == pytest.approx(20 * measured_ms / 1e3, abs=0.0105)
    assert took > 0.5 - 0.05
    assert "--slam-time-scale 20" in text and "rerun with --slam-time-scale" in text


def test_cli_monte_carlo_json_on_stdout_is_the_only_stdout(
    capsys: pytest.CaptureFixture[str],
) -> None:
    rc = main(["closed-loop", "--quiet", "--pose-source", "truth", "--terrain", "asphalt",
               "--config", "no-nmpc", "--laps", "0.01", "--monte-carlo", "1", "--json", "-"])
    assert rc == 0
    cap = capsys.readouterr()
    doc = json.loads(cap.out)  # nothing but the JSON document
    assert doc["settings"]["n"] == 1 and len(doc["runs"]) == 1
    assert doc["cells"][0]["n"] == 1 and doc["cells"][0]["max_E"]["max"] == doc["runs"][0]["max_E"]
    assert "P(barrier stop)" in cap.err  # the table went to stderr
