"""Beyond the paper's grid: an optuna search over continuous/integer ranges.

Each trial is a settings cell run through the same runner and results store as a grid sweep,
so trials are resumable rows like any other and appear in the same tables. The study itself
lives in an optuna SQLite storage next to the results store (``optuna.sqlite``), so a killed
search resumes: trials that were in flight are re-asked with the same settings (their finished
runs are found in the results store, not rerun). ``parallel`` trials are kept in flight with
optuna's ask/tell; two or more objectives run NSGA-II and the Pareto front is written.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tuning.grid import SearchSpace, Value
from tuning.jobs import JobOutcome, RunJob
from tuning.runner import Executor, make_jobs, run_jobs_counted
from tuning.store import ResultsStore, RunKey
from tuning.sweep import check_counts, validate_sequences
from tuning.tables import COLUMNS, CellSummary, summarize
from vslam.errors import SettingsError

__all__ = ["OBJECTIVE_ALIASES", "SearchResult", "Trial", "parse_objectives",
           "run_search", "write_front"]

log = logging.getLogger(__name__)

#: Short objective names accepted by ``--objectives`` (any summary column key works too).
OBJECTIVE_ALIASES: dict[str, str] = {"ape": "ape_odom_mm", "cpu": "cpu_percent", "fps": "fps"}
_BETTER = {c.summary_key: c.better for c in COLUMNS}


@dataclass(frozen=True)
class Trial:
    """One finished trial: its number, settings and objective values (means over sequences)."""

    number: int
    settings: dict[str, Any]
    values: tuple[float, ...]


@dataclass(frozen=True)
class SearchResult:
    """Every trial's cell summary, the best one by the first objective, and (for several
    objectives) the Pareto front optuna computed."""

    cells: list[CellSummary]
    best: CellSummary | None
    objective: str
    objectives: tuple[str, ...] = ()
    directions: tuple[str, ...] = ()
    trials: list[Trial] = field(default_factory=list)
    front: list[Trial] = field(default_factory=list)


def parse_objectives(text: str, flag: str = "--objectives") -> tuple[str, ...]:
    """``ape,cpu`` → summary keys; unknown, direction-less or repeated names are refused."""
    names = [t.strip() for t in text.split(",")]
    keys: list[str] = []
    valid = ", ".join([*OBJECTIVE_ALIASES, *(k for k, b in _BETTER.items() if b != "none")])
    for name in names:
        key = OBJECTIVE_ALIASES.get(name, name)
        if not name or _BETTER.get(key, "none") == "none":
            raise SettingsError(f"{flag}: {name!r} is not one of: {valid}")
        if key in keys:
            raise SettingsError(f"{flag}: {name!r} given twice (as {key})")
        keys.append(key)
    return tuple(keys)


def _direction(key: str) -> str:
    """optuna direction of a summary column (``fps`` up, errors and load down)."""
    return "maximize" if _BETTER.get(key) == "high" else "minimize"


def _study_name(space: SearchSpace, sequences: Sequence[str], objectives: Sequence[str],
                repeat: int, max_frames: int | None, launcher: Sequence[str] | None,
                seed: int) -> str:
    """A name that changes with everything that makes trials comparable (so a resumed search
    only continues the same question)."""
    spec = {"fixed": sorted((k, repr(v)) for k, v in dict(space.fixed).items()),
            "ranges": [list(map(repr, r)) for r in space.ranges],
            "sequences": list(sequences), "objectives": list(objectives), "repeat": repeat,
            "max_frames": max_frames, "launcher": list(launcher) if launcher else None,
            "seed": seed}
    digest = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]
    return f"search-{digest}"


def _check_objectives(objs: tuple[str, ...]) -> None:
    """Refuse an objective that is no summary column, or one named twice."""
    for key in objs:
        if key not in _BETTER:
            valid = ", ".join(c.summary_key for c in COLUMNS)
            raise SettingsError(f"--objective {key!r} is not one of: {valid}")
    if len(set(objs)) != len(objs):
        raise SettingsError(f"--objectives: {','.join(objs)} names an objective twice")


def _open_study(store_path: Path, name: str, objs: tuple[str, ...],
                directions: tuple[str, ...], seed: int) -> Any:
    """Create the study (TPE for one objective, NSGA-II for several) or resume it; a resumed
    study's sampler is seeded past its stored trials, or it would replay the first draws."""
    import optuna

    def sampler(offset: int) -> optuna.samplers.BaseSampler:
        return (optuna.samplers.TPESampler(seed=seed + offset) if len(objs) == 1
                else optuna.samplers.NSGAIISampler(seed=seed + offset))

    store_path.parent.mkdir(parents=True, exist_ok=True)
    url = f"sqlite:///{store_path}"
    study = optuna.create_study(storage=url, study_name=name, directions=list(directions),
                                sampler=sampler(0), load_if_exists=True)
    if earlier := len(study.get_trials(deepcopy=False)):
        log.info("resuming search %s (%d trials stored in %s)", name, earlier, store_path)
        study = optuna.load_study(study_name=name, storage=url, sampler=sampler(earlier))
    return study


@dataclass
class _Search:
    """One :func:`run_search` on an open study and results store: asks trials as the
    executor has room, tells each when its runs are stored, and tracks those in flight."""

    study: Any
    store: ResultsStore
    space: SearchSpace
    objectives: tuple[str, ...]
    trials: int
    jobs_of_cell: Callable[[Mapping[str, Value]], list[RunJob]]
    validate: Callable[[Mapping[str, Value]], None] | None = None
    on_outcome: Callable[[JobOutcome], None] | None = None
    in_flight: dict[int, set[RunKey]] = field(default_factory=dict)  # trial -> runs not done
    owner_of: dict[RunKey, list[int]] = field(default_factory=dict)
    all_keys: dict[int, set[RunKey]] = field(default_factory=dict)
    ids: dict[int, int] = field(default_factory=dict)

    def cell_of(self, params: Mapping[str, Any]) -> dict[str, Value]:
        """The settings cell of a trial's parameters (integers where the range is)."""
        cell: dict[str, Value] = dict(self.space.fixed)
        for key, _low, _high, is_int in self.space.ranges:
            cell[key] = int(params[key]) if is_int else float(params[key])
        return cell

    def keys_of(self, params: Mapping[str, Any]) -> set[RunKey]:
        """The store keys of a trial's runs."""
        return {j.key for j in self.jobs_of_cell(self.cell_of(params))}

    def values_of(self, keys: set[RunKey]) -> list[float] | None:
        """The objectives over the stored runs ``keys`` (None when any is not finite)."""
        summary = summarize([r for r in self.store.rows()
                             if r.key in keys and r.status in ("ok", "failed")])
        vals = []
        for key in self.objectives:
            got = [c.get(key) for c in summary]
            vals.append(sum(got) / len(got) if got else math.nan)
        return vals if all(math.isfinite(v) for v in vals) else None

    def fail(self, number: int, trial_id: int) -> None:
        """Tell a trial failed but counted (its runs finished without figures, or its cell
        is one the SLAM refuses)."""
        import optuna

        self.study._storage.set_trial_user_attr(trial_id, "runs_failed", True)
        self.study.tell(number, state=optuna.trial.TrialState.FAIL)

    def tell(self, number: int, trial_id: int, keys: set[RunKey]) -> None:
        """Tell a trial its objectives from the stored runs ``keys``."""
        vals = self.values_of(keys)
        if vals is None:
            self.fail(number, trial_id)
        else:
            self.study.tell(number, vals if len(vals) > 1 else vals[0])

    def recover_running(self) -> None:
        """A trial left RUNNING by a killed search: told from the store if its runs all
        finished, else failed (not counted) and re-asked with the same settings; one killed
        between its ask and its last suggestion (so it ran nothing) is failed, not re-asked."""
        import optuna

        done_keys = self.store.finished_keys()
        names = {key for key, *_ in self.space.ranges}
        for t in self.study.get_trials(deepcopy=False,
                                       states=(optuna.trial.TrialState.RUNNING,)):
            if not names <= set(t.params):
                log.info("trial %d was stopped while its settings were drawn: failed (it "
                         "ran nothing)", t.number)
                self.study.tell(t.number, state=optuna.trial.TrialState.FAIL)
                continue
            keys = self.keys_of(t.params)
            if keys <= done_keys:
                log.info("trial %d: runs found in the store, told without rerunning", t.number)
                self.tell(t.number, t._trial_id, keys)
            else:
                log.info("trial %d was in flight when the search stopped: asked again",
                         t.number)
                self.study.tell(t.number, state=optuna.trial.TrialState.FAIL)
                self.study.enqueue_trial(dict(t.params))

    def counted(self) -> int:
        """Trials that count towards ``trials``: complete, or failed with finished runs."""
        import optuna

        state = optuna.trial.TrialState
        return sum(1 for t in self.study.get_trials(deepcopy=False)
                   if t.state == state.COMPLETE
                   or (t.state == state.FAIL and t.user_attrs.get("runs_failed")))

    def sample(self, trial: Any) -> dict[str, Value]:
        """The cell a newly asked trial suggests."""
        cell: dict[str, Value] = dict(self.space.fixed)
        for key, low, high, is_int in self.space.ranges:
            cell[key] = (trial.suggest_int(key, int(low), int(high)) if is_int
                         else trial.suggest_float(key, low, high))
        return cell

    def asked(self) -> Iterator[RunJob]:
        """Ask a trial whenever the executor has a free slot (after the finished ones
        were told), until ``trials`` are finished or in flight."""
        while self.counted() + len(self.in_flight) < self.trials:
            trial = self.study.ask()
            cell = self.sample(trial)
            if self.validate is not None:
                try:
                    self.validate(cell)
                except SettingsError as err:  # a sampled cell the SLAM refuses: a
                    log.warning("trial %d skipped: %s", trial.number, err)  # failed trial
                    self.fail(trial.number, trial._trial_id)
                    continue
            jobs = self.jobs_of_cell(cell)
            keys = {j.key for j in jobs}
            todo = keys - self.store.finished_keys()
            if not todo:  # the same cell ran before (same key): reuse, do not rerun
                self.tell(trial.number, trial._trial_id, keys)
                continue
            self.in_flight[trial.number] = set(todo)
            for k in todo:
                self.owner_of.setdefault(k, []).append(trial.number)
            self.all_keys[trial.number] = keys
            self.ids[trial.number] = trial._trial_id
            yield from (job for job in jobs if job.key in todo)

    def finished(self, outcome: JobOutcome) -> None:
        """One run stored: tell every trial it completes (two trials may share a cell)."""
        for number in self.owner_of.pop(outcome.job.key, []):
            self.in_flight[number].discard(outcome.job.key)
            if not self.in_flight[number]:
                del self.in_flight[number]
                self.tell(number, self.ids[number], self.all_keys[number])
        if self.on_outcome is not None:
            self.on_outcome(outcome)

    def tell_held_elsewhere(self) -> None:
        """Trials whose runs another live search holds: told from the runs stored."""
        for number in list(self.in_flight):
            log.warning("trial %d: %d run(s) held elsewhere; told from the runs stored",
                        number, len(self.in_flight.pop(number)))
            self.tell(number, self.ids[number], self.all_keys[number])

    def _result_keys(self, t: Any) -> set[RunKey] | None:
        """The run keys of a stored trial, or None (with a warning) when its cell is one the
        SLAM refuses: such a trial ran nothing, and one refused cell (e.g. stored by an
        earlier search) must not keep every other trial's results from being reported."""
        try:
            return self.keys_of(t.params)
        except SettingsError as err:
            log.warning("trial %d left out of the results: its cell is refused (%s)",
                        t.number, err)
            return None

    def results(self) -> tuple[list[CellSummary], list[Trial]]:
        """The cell summaries of every counted trial and the complete trials."""
        import optuna

        state = optuna.trial.TrialState
        wanted: set[RunKey] = set()
        result_trials = []
        for t in self.study.get_trials(deepcopy=False, states=(state.COMPLETE,)):
            keys = self._result_keys(t)
            if keys is not None:
                wanted |= keys
                result_trials.append(Trial(t.number, self.cell_of(t.params), tuple(t.values)))
        for t in self.study.get_trials(deepcopy=False, states=(state.FAIL,)):
            if t.user_attrs.get("runs_failed"):
                wanted |= self._result_keys(t) or set()
        cells = summarize([r for r in self.store.rows()
                           if r.key in wanted and r.status in ("ok", "failed")])
        return cells, result_trials


def run_search(
    space: SearchSpace,
    sequences: tuple[str, ...],
    trials: int,
    executor: Executor,
    db: Path,
    out: Path,
    objective: str = "ape_odom_mm",
    repeat: int = 1,
    max_frames: int | None = None,
    seed: int = 0,
    validate: Callable[[Mapping[str, Value]], None] | None = None,
    on_outcome: Callable[[JobOutcome], None] | None = None,
    timeout_s: float | None = None,
    launcher: tuple[str, ...] | None = None,
    check_sequence: Callable[[str], int | None] | None = None,
    objectives: Sequence[str] | None = None,
    parallel: int = 1,
    storage: Path | None = None,
) -> SearchResult:
    """Run ``trials`` trials (TPE for one objective, NSGA-II for several), ``parallel`` at once.

    The study is stored in ``storage`` (default ``optuna.sqlite`` beside ``db``) and resumed
    when the same search is run again; counts, (with ``validate``) the fixed values and both
    ends of every range, and (with ``check_sequence``) sequences are refused before the first
    trial. ``executor`` should run at least ``parallel`` jobs at once.
    """
    import optuna

    objs = tuple(objectives) if objectives else (objective,)
    _check_objectives(objs)
    check_counts(repeat=repeat, max_frames=max_frames, timeout_s=timeout_s, trials=trials,
                 parallel=parallel)
    if validate is not None:
        space.validate(validate)
    frames = validate_sequences(sequences, check_sequence)
    directions = tuple(_direction(k) for k in objs)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = _open_study(storage if storage is not None else db.parent / "optuna.sqlite",
                        _study_name(space, sequences, objs, repeat, max_frames, launcher, seed),
                        objs, directions, seed)

    def jobs_of(cell: Mapping[str, Value]) -> list[RunJob]:
        return make_jobs(sequences, [cell], repeat, out / "runs", max_frames, timeout_s,
                         launcher=launcher, frame_counts=frames)

    with ResultsStore(db) as store:
        search = _Search(study, store, space, objs, trials, jobs_of, validate, on_outcome)
        search.recover_running()
        run_jobs_counted(search.asked(), store, executor, on_outcome=search.finished)
        search.tell_held_elsewhere()
        cells, result_trials = search.results()
    return _search_result(study, cells, result_trials, objs, directions)


def _search_result(study: Any, cells: list[CellSummary], result_trials: list[Trial],
                   objs: tuple[str, ...], directions: tuple[str, ...]) -> SearchResult:
    """The result: the best cell by the first objective and, for several, optuna's front."""
    front: list[Trial] = []
    if len(objs) > 1:
        best_numbers = {t.number for t in study.best_trials}
        front = sorted((t for t in result_trials if t.number in best_numbers),
                       key=lambda t: t.values)
    sign = 1.0 if directions[0] == "minimize" else -1.0
    finite = [c for c in cells if math.isfinite(c.get(objs[0]))]
    best = min(finite, key=lambda c: sign * c.get(objs[0])) if finite else None
    return SearchResult(cells, best, objs[0], objs, directions, result_trials, front)


def write_front(result: SearchResult, out: Path, plot: bool = True) -> list[Path]:
    """``pareto.csv`` and ``pareto.md`` (the front's trials, settings and objective values)
    and, for two objectives, ``pareto.png``: every trial and the front as a step line."""
    out.mkdir(parents=True, exist_ok=True)
    keys = sorted({k for t in result.front for k in t.settings})
    header = ["trial", *keys, *result.objectives]
    rows = [[str(t.number), *(str(t.settings.get(k, "")) for k in keys),
             *(f"{v:.6g}" for v in t.values)] for t in result.front]
    written = [out / "pareto.csv", out / "pareto.md"]
    with open(written[0], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    dirs = ", ".join(f"{o} ({'max' if d == 'maximize' else 'min'})"
                     for o, d in zip(result.objectives, result.directions, strict=True))
    md = [f"Pareto front of {len(result.trials)} trials: {dirs}; {len(result.front)} "
          "non-dominated", "", "| " + " | ".join(header) + " |",
          "|" + "---|" * len(header)]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    written[1].write_text("\n".join(md) + "\n")
    if plot and len(result.objectives) == 2:
        written.append(_plot_front(result, out / "pareto.png"))
    return written


def _plot_front(result: SearchResult, path: Path) -> Path:
    """Scatter of every trial with the computed front drawn as a step line: the boundary of
    the region the front dominates (above/right of the steps for two minimised objectives)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    xs = [t.values[0] for t in result.trials]
    ys = [t.values[1] for t in result.trials]
    ax.scatter(xs, ys, s=18, color="0.6", label="trials", zorder=2)
    fx = [t.values[0] for t in result.front]
    fy = [t.values[1] for t in result.front]
    ax.scatter(fx, fy, s=30, color="C3", label="Pareto front", zorder=3)
    if fx:
        # the boundary of the dominated region: each front point holds until the next one
        where = "post" if result.directions[0] == "minimize" else "pre"
        ax.step(fx, fy, where=where, color="C3", lw=1.2, zorder=3)
    ax.set_xlabel(f"{result.objectives[0]} ({result.directions[0]})")
    ax.set_ylabel(f"{result.objectives[1]} ({result.directions[1]})")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
