"""The optuna search: K trials in flight, a killed search resumes, the Pareto front is right.

Runs go through ``tests/support/tuning_fake_run.py`` (via ``--launcher``) with figures that are an
analytic function of the settings: APE = 1000/nFeatures + iniThFAST/10 mm, CPU = nFeatures/100
%, fps = 30 - nFeatures/100. APE falls and CPU rises with nFeatures, so the front is known:
with iniThFAST fixed every trial is non-dominated; with both free it is checked against a
plain non-dominated filter written here.
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.support.bad_input import interruptible
from tuning.grid import SearchSpace
from tuning.runner import LocalExecutor, RunCommand
from tuning.search import SearchResult, parse_objectives, run_search
from tuning.store import ResultsStore
from vslam.errors import SettingsError, VslamError

optuna = pytest.importorskip("optuna")

FAKE_DIR = Path(__file__).resolve().parents[1] / "support"
SEQ = "synthetic:lemniscate?laps=0.05&speed=1&rate=10&width=480&height=320"
NF = "ORBextractor.nFeatures"
FAST = "ORBextractor.iniThFAST"


def _trade_fake(tmp: Path) -> Path:
    """The fake run with trade-off figures (APE down, CPU up with nFeatures)."""
    path = tmp / "trade_fake.py"
    path.write_text(textwrap.dedent(f"""\
        import sys
        sys.path.insert(0, {str(FAKE_DIR)!r})
        import tuning_fake_run as fake

        def figures(settings, seed):
            nf = float(settings["{NF}"])
            fast = float(settings.get("{FAST}", 20))
            return {{"ape_odom_rmse": 1.0 / nf + fast / 1e4, "cpu_percent": nf / 100.0,
                     "fps": 30.0 - nf / 100.0, "seed": seed}}

        fake.figures = figures
        sys.exit(fake.main())
        """))
    return path


def _ape_mm(settings: dict[str, object]) -> float:
    return 1000.0 / float(settings[NF]) + float(settings.get(FAST, 20)) / 10.0  # type: ignore[arg-type]


def _front_by_hand(points: list[tuple[float, float]]) -> set[int]:
    """Indices of points (both minimised) no other point is at least as good on both and
    better on one."""
    return {i for i, (a, b) in enumerate(points)
            if not any(c <= a and d <= b and (c, d) != (a, b) for c, d in points)}


def _space_file(tmp: Path, fast_range: bool = True) -> Path:
    grid = tmp / "space.yaml"
    fast = f"{FAST}: {{low: 8, high: 30, int: true}}\n" if fast_range else f"{FAST}: 20\n"
    grid.write_text(f"{NF}: {{low: 500, high: 2000, int: true}}\n" + fast)
    return grid


def _cli(tmp: Path, out: Path, count: Path, trials: int, parallel: int, sleep: float,
         *extra: str) -> subprocess.Popen[str]:
    launcher = f"{sys.executable} {_trade_fake(tmp)} --count-dir {count}"
    return subprocess.Popen(
        [sys.executable, "-m", "vslam.cli", "sweep", SEQ, "--grid", str(_space_file(tmp)),
         "--search", "optuna", "--trials", str(trials), "--parallel", str(parallel),
         "--out", str(out), "--launcher", launcher, "--no-plot", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "TUNING_FAKE_SLEEP": str(sleep)},
        preexec_fn=interruptible)


def _executions(count: Path) -> list[tuple[int, int | None, str]]:
    """(start ns, end ns or None if cut short, run folder) of every fake-run execution."""
    runs = []
    for start in count.glob("*.start"):
        end = start.with_suffix(".end")
        runs.append((start.stat().st_mtime_ns,
                     end.stat().st_mtime_ns if end.exists() else None, start.read_text()))
    return runs


def _max_overlap(runs: list[tuple[int, int | None, str]]) -> int:
    events = sorted([(s, 1) for s, _, _ in runs] + [(e, -1) for _, e, _ in runs if e],
                    key=lambda ev: (ev[0], ev[1]))
    level = peak = 0
    for _, step in events:
        level += step
        peak = max(peak, level)
    return peak


@pytest.mark.parametrize("parallel", [1, 2])
def test_parallel_keeps_k_trials_in_flight(tmp_path: Path, parallel: int) -> None:
    """--parallel 2 has two runs executing at once (--parallel 1, the control, never does);
    every trial runs once."""
    out, count = tmp_path / "out", tmp_path / "count"
    count.mkdir()
    proc = _cli(tmp_path, out, count, 6, parallel, 0.4)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    runs = _executions(count)
    assert _max_overlap(runs) == parallel
    assert all(end is not None for _, end, _ in runs)
    with ResultsStore(out / "results.sqlite") as store:
        rows = store.rows()
    assert len(runs) == len(rows) == len({r.out_dir for r in rows})  # each key ran once
    storage = f"sqlite:///{out / 'optuna.sqlite'}"
    (name,) = optuna.get_all_study_names(storage)
    study = optuna.load_study(study_name=name, storage=storage)
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 6
    for t in done:  # every trial was told its own run's figure
        assert t.value == pytest.approx(_ape_mm(t.params), rel=1e-9)


def test_killed_search_resumes_without_losing_or_repeating_a_run(tmp_path: Path) -> None:
    """SIGINT mid-search, then the same command: N trials in all, every run key executed to
    completion exactly once, the interrupted trials asked again rather than lost."""
    out, count = tmp_path / "out", tmp_path / "count"
    count.mkdir()
    proc = _cli(tmp_path, out, count, 8, 2, 1.0)
    deadline = time.time() + 60
    ok = 0
    while time.time() < deadline and ok < 2:
        time.sleep(0.1)
        if (out / "results.sqlite").exists():
            with ResultsStore(out / "results.sqlite") as s:
                ok = len(s.rows("ok"))
    # until a run is in flight (a fixed sleep fails on a loaded machine) while two of the 8
    # trials have not started, so the search cannot end before the signal is handled
    while time.time() < deadline and not any(end is None for _, end, _ in _executions(count)):
        assert len(_executions(count)) <= 6, "the search ran ahead of the test"
        time.sleep(0.05)
    assert len(_executions(count)) <= 6, "the search ran ahead of the test"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "Traceback" not in err, err
    cut = [r for r in _executions(count) if r[1] is None]
    assert cut, "nothing was in flight when the search was stopped"
    rerun = _cli(tmp_path, out, count, 8, 2, 0.0)
    _, err = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, err
    storage = f"sqlite:///{out / 'optuna.sqlite'}"
    (name,) = optuna.get_all_study_names(storage)
    study = optuna.load_study(study_name=name, storage=storage)
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 8
    with ResultsStore(out / "results.sqlite") as store:
        rows = store.rows()
    assert {r.status for r in rows} == {"ok"}
    # 8 random draws from 1501 x 23 cells: 8 distinct cells, unless the resumed search
    # replayed the first one's draws (then finished cells come back as new trials)
    assert len({tuple(sorted(t.params.items())) for t in done}) == len(rows) == 8
    completed = [folder for _, end, folder in _executions(count) if end is not None]
    assert sorted(completed) == sorted({r.out_dir for r in rows})  # each key completed once
    assert {folder for _, _, folder in cut} <= set(completed)  # the cut runs were rerun


def _search(tmp: Path, space: SearchSpace, trials: int, objectives: tuple[str, ...],
            parallel: int = 2, seed: int = 0) -> SearchResult:
    executor = LocalExecutor(parallel, RunCommand((sys.executable, str(_trade_fake(tmp)))))
    return run_search(space, (SEQ,), trials, executor, tmp / "r.sqlite", tmp,
                      objectives=objectives, parallel=parallel, seed=seed)


def test_front_with_one_free_axis_is_every_distinct_trial(tmp_path: Path) -> None:
    """iniThFAST fixed: APE strictly falls and CPU strictly rises with nFeatures, so every
    trial with its own nFeatures is on the front; figures equal the closed form."""
    space = SearchSpace(((NF, 500.0, 2000.0, True),), ((FAST, 20),))
    res = _search(tmp_path, space, 10, parse_objectives("ape,cpu"))
    assert res.directions == ("minimize", "minimize")
    assert len(res.trials) == 10
    assert {t.settings[NF] for t in res.front} == {t.settings[NF] for t in res.trials}
    for t in res.trials:
        assert t.values == pytest.approx((_ape_mm(t.settings), t.settings[NF] / 100.0))


def test_front_equals_the_non_dominated_set_and_is_written(tmp_path: Path) -> None:
    """Both axes free: optuna's front equals a by-hand non-dominated filter over all trials,
    and pareto.csv/md/png hold exactly it."""
    from tuning.search import write_front

    space = SearchSpace(((NF, 500.0, 2000.0, True), (FAST, 8.0, 30.0, True)))
    res = _search(tmp_path, space, 16, parse_objectives("ape,cpu"))
    pts = [t.values for t in res.trials]
    by_hand = {res.trials[i].number for i in _front_by_hand([(a, b) for a, b in pts])}
    assert {t.number for t in res.front} == by_hand
    assert len(by_hand) < len(res.trials)  # some trials are dominated: the test can fail
    written = write_front(res, tmp_path / "out")
    assert {p.name for p in written} == {"pareto.csv", "pareto.md", "pareto.png"}
    with open(tmp_path / "out" / "pareto.csv") as f:
        rows = list(csv.DictReader(f))
    assert {int(r["trial"]) for r in rows} == by_hand
    for r in rows:
        assert float(r["ape_odom_mm"]) == pytest.approx(
            _ape_mm({NF: r[NF], FAST: r[FAST]}), rel=1e-5)


def test_fps_is_maximised(tmp_path: Path) -> None:
    """ape,fps: fps is maximised (fps falls with nFeatures, APE falls too: a trade-off, so
    with iniThFAST fixed every trial is on the front); maximising by mistake would leave one."""
    space = SearchSpace(((NF, 500.0, 2000.0, True),), ((FAST, 20),))
    res = _search(tmp_path, space, 8, parse_objectives("ape,fps"))
    assert res.directions == ("minimize", "maximize")
    assert len({t.settings[NF] for t in res.front}) == len({t.settings[NF] for t in res.trials})
    assert len(res.front) > 1


def test_single_objective_search_and_rerun_adds_nothing(tmp_path: Path) -> None:
    """One objective (TPE) as before: the best cell has the least APE of all; the same search
    again finds its study and runs nothing more."""
    space = SearchSpace(((NF, 500.0, 2000.0, True),), ((FAST, 20),))
    executor = LocalExecutor(1, RunCommand((sys.executable, str(_trade_fake(tmp_path)))))
    seen: list[object] = []
    res = run_search(space, (SEQ,), 5, executor, tmp_path / "r.sqlite", tmp_path,
                     objective="ape_odom_mm", on_outcome=seen.append)
    assert res.best is not None
    assert res.best.get("ape_odom_mm") == min(c.get("ape_odom_mm") for c in res.cells)
    assert res.best.get("ape_odom_mm") == pytest.approx(_ape_mm(res.best.settings))
    ran = len(seen)
    again = run_search(space, (SEQ,), 5, executor, tmp_path / "r.sqlite", tmp_path,
                       objective="ape_odom_mm", on_outcome=seen.append)
    assert len(seen) == ran and len(again.trials) == 5


def test_search_killed_while_drawing_a_trial_resumes(tmp_path: Path) -> None:
    """A search stopped between a trial's ask and its last suggestion leaves a RUNNING trial
    with part of its settings (seen when SIGINT lands there): the rerun fails that trial
    (it ran nothing) instead of crashing on the missing key, and finishes the rest once."""
    space = SearchSpace(((NF, 500.0, 2000.0, True), (FAST, 8.0, 30.0, True)))
    executor = LocalExecutor(1, RunCommand((sys.executable, str(_trade_fake(tmp_path)))))
    seen: list[object] = []
    run_search(space, (SEQ,), 2, executor, tmp_path / "r.sqlite", tmp_path,
               on_outcome=seen.append)
    storage = f"sqlite:///{tmp_path / 'optuna.sqlite'}"
    (name,) = optuna.get_all_study_names(storage)
    study = optuna.load_study(study_name=name, storage=storage)
    cut = study.ask()
    cut.suggest_int(NF, 500, 2000)  # ...and the search is killed before iniThFAST
    res = run_search(space, (SEQ,), 3, executor, tmp_path / "r.sqlite", tmp_path,
                     on_outcome=seen.append)
    study = optuna.load_study(study_name=name, storage=storage)
    states = {t.number: t.state for t in study.trials}
    assert states[cut.number] == optuna.trial.TrialState.FAIL
    assert sum(s == optuna.trial.TrialState.COMPLETE for s in states.values()) == 3
    assert len(res.trials) == 3 and len(seen) == 3  # one run per trial, none repeated
    with ResultsStore(tmp_path / "r.sqlite") as store:
        assert len(store.rows("ok")) == 3


@pytest.mark.parametrize(("text", "expected"), [
    ("ape,nope", "'nope' is not one of"),
    ("ape,ape_odom_mm", "given twice"),
    ("ape,loops_closed", "'loops_closed' is not one of"),
    ("ape,", "'' is not one of"),
])
def test_bad_objectives_are_refused(text: str, expected: str) -> None:
    with pytest.raises(SettingsError, match=expected) as err:
        parse_objectives(text)
    assert isinstance(err.value, VslamError) and isinstance(err.value, ValueError)


@pytest.mark.slow
@pytest.mark.xdist_group("ray")
def test_ray_keeps_at_most_k_trials_in_flight(tmp_path: Path) -> None:
    """On Ray (4 CPUs, 1 per run) the search still holds 2 trials in flight with --parallel 2:
    Ray could run 4 at once, so a search that submitted every trial up front would show more;
    and it does reach 2."""
    pytest.importorskip("ray", reason="ray is in the [cluster] extra")
    from tuning.runner import RayExecutor

    count = tmp_path / "count"
    count.mkdir()
    cmd = RunCommand((sys.executable, str(_trade_fake(tmp_path)), "--count-dir", str(count),
                      "--sleep", "0.5"))
    space = SearchSpace(((NF, 500.0, 2000.0, True),), ((FAST, 20),))
    executor = RayExecutor(num_cpus=4, cpus_per_run=1, argv_builder=cmd, max_in_flight=2)
    res = run_search(space, (SEQ,), 6, executor, tmp_path / "r.sqlite", tmp_path,
                     objectives=parse_objectives("ape,cpu"), parallel=2)
    assert len(res.trials) == 6
    assert _max_overlap(_executions(count)) == 2
