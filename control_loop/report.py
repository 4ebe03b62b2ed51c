"""The closed loop's result format: what ``vslam closed-loop --out DIR`` writes and
``vslam report`` reads, as one frozen :class:`ClosedLoopReport`.

``save(dir)`` writes ``closed_loop.json`` (the settings, one summary per run, a
``format_version``) and one ``<terrain>_<config>.npz`` time series per run; ``load(dir)``
reads them back and refuses a file it cannot trust (another format version, a missing or
mistyped field, a broken series) with a :class:`~vslam.errors.FormatError` naming the file
and the field, so a report never draws numbers read with a guessed default."""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from vslam.errors import ControlError, FormatError
from vslam.fileio import write_json_atomic

__all__ = [
    "FORMAT_VERSION",
    "SERIES_KEYS",
    "TABLE_HEADERS",
    "ClosedLoopReport",
    "ClosedLoopRun",
    "RunSeries",
    "SlamFigures",
    "table_cells",
]

#: Version of the ``closed_loop.json`` + ``.npz`` layout; ``load`` refuses any other.
FORMAT_VERSION = 1
#: The SLAM figures a SLAM-fed run adds to its summary (from ``received_pose_metrics``).
SLAM_KEYS: tuple[str, ...] = ("pose_ape_rmse", "pose_ape_se3_rmse", "pose_rpe_rmse",
                              "pose_yaw_rmse_deg", "slam_ape_se3_rmse")
JSON_NAME = "closed_loop.json"


@dataclass(frozen=True)
class RunSeries:
    """One run's decimated time series (``SERIES_KEYS``), as plotted by the report."""

    t: np.ndarray
    pose: np.ndarray
    ref: np.ndarray
    E: np.ndarray
    state: np.ndarray
    wheel_ref: np.ndarray
    wheel_meas: np.ndarray
    nmpc_ms: np.ndarray

    @classmethod
    def from_result(cls, res: Any) -> RunSeries:
        """The series of a ``ScenarioResult``."""
        return cls(**{k: np.asarray(getattr(res, k)) for k in SERIES_KEYS})

    def save(self, path: Path) -> Path:
        """Write the arrays to ``path`` (compressed ``.npz``)."""
        np.savez_compressed(path, **{k: getattr(self, k) for k in SERIES_KEYS})
        return path

    @classmethod
    def load(cls, path: Path) -> RunSeries:
        """Read a series ``save`` wrote; FormatError naming the file and the missing array."""
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in SERIES_KEYS if k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
            raise FormatError(f"{path}: expected a closed-loop time series (.npz): "
                              f"{err}") from None
        for key in SERIES_KEYS:
            if key not in arrays:
                raise FormatError(f"{path}: {key}: expected the array, not in the file")
        n = len(arrays["t"])
        for key, arr in arrays.items():
            if key != "nmpc_ms" and len(arr) != n:
                raise FormatError(f"{path}: {key}: expected {n} samples (as t), got {len(arr)}")
        return cls(**arrays)


#: The arrays of one run's ``.npz`` time series (100 Hz, see ``ScenarioResult``).
SERIES_KEYS: tuple[str, ...] = tuple(f.name for f in fields(RunSeries))


@dataclass(frozen=True)
class SlamFigures:
    """Accuracy of the SLAM poses a run's controller received, and the SLAM's own figures."""

    pose_ape_rmse: float | None = None
    pose_ape_se3_rmse: float | None = None
    pose_rpe_rmse: float | None = None
    pose_yaw_rmse_deg: float | None = None
    slam_ape_se3_rmse: float | None = None
    slam: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_metrics(cls, m: Mapping[str, Any]) -> SlamFigures:
        """From ``control_loop.slam_source.received_pose_metrics`` (the rest goes in ``slam``)."""
        return cls(**{k: m.get(k) for k in SLAM_KEYS},
                   slam={k: v for k, v in m.items() if k not in SLAM_KEYS})

    def to_json(self) -> dict[str, Any]:
        """The keys a SLAM-fed run adds to its summary, in the order the CLI always wrote."""
        return {**{k: getattr(self, k) for k in SLAM_KEYS}, "slam": dict(self.slam)}


#: The summary of ``ScenarioResult.to_json`` (the ``--json`` output), in its order, by the
#: JSON kind ``load`` checks (``?``: null allowed).
_SUMMARY_KINDS: dict[str, str] = {
    "terrain": "str", "config": "str", "completed": "bool", "stopped_by": "str?",
    "max_E": "float", "rms_E": "float", "min_margin": "float", "time_capped_s": "float",
    "wheel_rmse": "float", "nmpc_ms_p50": "float?", "nmpc_ms_p99": "float?",
    "max_E_true": "float", "fault": "str?", "detected_at_s": "float?", "poses_rejected": "int",
}
#: What ``closed_loop.json`` adds per run after the summary, in the order it always had.
_RECORD_KINDS: dict[str, str] = {
    "pose_source": "str", "tracking_cost": "float", "lyapunov_worst_margin": "float?",
    "lyapunov_violation_fraction": "float?", "lyapunov_mu": "float?", "lyapunov_ell": "float?",
    "realtime_factor": "float", "max_path_dev_true": "float", "barrier_margin": "float",
    "gate_max_d2": "float", "transitions": "list", "stop_explained": "str?",
}
_KINDS = {**_SUMMARY_KINDS, **_RECORD_KINDS}
SUMMARY_KEYS: tuple[str, ...] = tuple(_SUMMARY_KINDS)
RECORD_KEYS: tuple[str, ...] = tuple(_RECORD_KINDS)


@dataclass(frozen=True)
class ClosedLoopRun:
    """One scenario run as the closed-loop report keeps it: its summary figures (the
    ``ScenarioResult`` names), the SLAM figures of a SLAM-fed run, why a stale-pose stop
    happened, and its time series (None when the ``.npz`` is absent)."""

    terrain: str
    config: str
    completed: bool
    stopped_by: str | None
    max_E: float  # noqa: N815 - the paper's symbol, also the JSON key
    rms_E: float  # noqa: N815
    min_margin: float
    time_capped_s: float
    wheel_rmse: float
    nmpc_ms_p50: float | None
    nmpc_ms_p99: float | None
    max_E_true: float  # noqa: N815
    fault: str | None
    detected_at_s: float | None
    poses_rejected: int
    pose_source: str
    tracking_cost: float
    lyapunov_worst_margin: float | None
    lyapunov_violation_fraction: float | None
    lyapunov_mu: float | None
    lyapunov_ell: float | None
    realtime_factor: float
    max_path_dev_true: float
    barrier_margin: float
    gate_max_d2: float
    transitions: tuple[tuple[Any, ...], ...]
    stop_explained: str | None = None
    slam_figures: SlamFigures | None = None
    series: RunSeries | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_result(cls, res: Any, slam_figures: SlamFigures | None = None,
                    stop_explained: str | None = None) -> ClosedLoopRun:
        """From a ``control_loop.scenarios.ScenarioResult`` (figures and series)."""
        values = {k: getattr(res, k) for k in _KINDS if k != "stop_explained"}
        values["transitions"] = tuple(tuple(tr) for tr in res.transitions)
        return cls(**values, stop_explained=stop_explained, slam_figures=slam_figures,
                   series=RunSeries.from_result(res))

    @property
    def name(self) -> str:
        """``terrain_config``: the run's series file stem."""
        return f"{self.terrain}_{self.config}"

    def summary_json(self) -> dict[str, Any]:
        """The ``--json`` entry: ``ScenarioResult.to_json()`` keys (non-finite as null),
        then, for a SLAM-fed run, its SLAM figures and ``stop_explained``."""
        out = {k: _finite_or_none(getattr(self, k)) for k in SUMMARY_KEYS}
        if self.slam_figures is not None:
            out.update(self.slam_figures.to_json())
            out["stop_explained"] = self.stop_explained
        return out

    def record_json(self) -> dict[str, Any]:
        """The ``closed_loop.json`` entry: the summary, the run's other figures, the SLAM's."""
        out = {k: _finite_or_none(getattr(self, k)) for k in SUMMARY_KEYS}
        out.update({k: getattr(self, k) for k in RECORD_KEYS})
        out["transitions"] = [list(tr) for tr in self.transitions]
        if self.slam_figures is not None:
            out.update(self.slam_figures.to_json())
        return out

    @classmethod
    def from_json(cls, doc: Any, where: str) -> ClosedLoopRun:
        """A run from its ``closed_loop.json`` entry; FormatError naming ``where`` and the
        field that is missing or of the wrong kind."""
        if not isinstance(doc, dict):
            raise FormatError(f"{where}: expected an object, got {type(doc).__name__}")
        values = {k: _checked(doc, k, kind, where) for k, kind in _KINDS.items()}
        values["transitions"] = tuple(tuple(tr) if isinstance(tr, list) else (tr,)
                                      for tr in values["transitions"])
        slam = None
        if "slam" in doc:
            slam = SlamFigures(**{k: _checked(doc, k, "float?", where) for k in SLAM_KEYS},
                               slam=_checked(doc, "slam", "dict", where))
        return cls(**values, slam_figures=slam)


@dataclass(frozen=True)
class ClosedLoopReport:
    """A set of closed-loop runs and the settings they ran with (barrier O, pose source,
    solver, horizon, NMPC period, laps, RSDNN k_I) — ``vslam closed-loop``'s results."""

    barrier_O: float  # noqa: N815 - the paper's symbol, also the JSON key
    pose_source: str
    solver: str
    horizon_s: float
    nmpc_period_ms: float
    laps: float
    rsdnn_ki: float
    runs: tuple[ClosedLoopRun, ...]

    @classmethod
    def from_results(cls, results: Sequence[Any], *, pose_source: str, solver: str,
                     horizon_s: float, nmpc_period_ms: float, laps: float, rsdnn_ki: float,
                     slam_figures: Sequence[SlamFigures | None] | None = None,
                     stop_explained: Sequence[str | None] | None = None) -> ClosedLoopReport:
        """From ``ScenarioResult`` objects (one barrier O for all) and their SLAM extras."""
        barriers = {float(r.barrier) for r in results}
        if len(barriers) > 1:
            raise ControlError(f"closed-loop report: expected one barrier O, got {barriers}")
        n = len(results)
        figs = list(slam_figures) if slam_figures is not None else [None] * n
        why = list(stop_explained) if stop_explained is not None else [None] * n
        runs = tuple(ClosedLoopRun.from_result(r, f, w)
                     for r, f, w in zip(results, figs, why, strict=True))
        return cls(barriers.pop() if barriers else 0.4, pose_source, solver, float(horizon_s),
                   nmpc_period_ms, float(laps), float(rsdnn_ki), runs)

    def runs_json(self) -> dict[str, Any]:
        """The ``--json`` document: ``{"runs": [...]}``."""
        return {"runs": [r.summary_json() for r in self.runs]}

    def to_json(self) -> dict[str, Any]:
        """The ``closed_loop.json`` document (the keys it always had, plus its version)."""
        return {"format_version": FORMAT_VERSION, "barrier_O": self.barrier_O,
                "pose_source": self.pose_source, "solver": self.solver,
                "horizon_s": self.horizon_s, "nmpc_period_ms": self.nmpc_period_ms,
                "laps": self.laps, "rsdnn_ki": self.rsdnn_ki,
                "runs": [r.record_json() for r in self.runs]}

    def save(self, out: str | Path) -> Path:
        """Write ``out/closed_loop.json`` and each run's ``out/<terrain>_<config>.npz``."""
        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / JSON_NAME
        write_json_atomic(path, self.to_json())
        for r in self.runs:
            if r.series is not None:
                r.series.save(folder / f"{r.name}.npz")
        return path

    @classmethod
    def load(cls, path: str | Path,
             on_series_error: Callable[[Path, FormatError | None], None] | None = None,
             ) -> ClosedLoopReport:
        """Read what ``save`` wrote (``path``: the folder or its ``closed_loop.json``).

        A run's ``.npz`` that is absent gives ``series=None``; one that is broken raises,
        unless ``on_series_error(npz, err)`` is given (``err`` None: absent): then that run
        gets ``series=None`` too and the rest of the report still loads."""
        p = Path(path)
        p = p / JSON_NAME if p.is_dir() else p
        doc = _read_doc(p)
        top = {k: _checked(doc, k, kind, str(p)) for k, kind in (
            ("barrier_O", "float"), ("pose_source", "str"), ("solver", "str"),
            ("horizon_s", "float"), ("nmpc_period_ms", "float"), ("laps", "float"),
            ("rsdnn_ki", "float"), ("runs", "list"))}
        runs = []
        for i, item in enumerate(top.pop("runs")):
            run = ClosedLoopRun.from_json(item, f"{p}: runs[{i}]")
            runs.append(replace(run, series=_series(p.parent / f"{run.name}.npz",
                                                    on_series_error)))
        return cls(**top, runs=tuple(runs))


def _series(npz: Path, on_error: Callable[[Path, FormatError | None], None] | None
            ) -> RunSeries | None:
    """The series in ``npz``; None when absent or (with ``on_error``) broken."""
    if not npz.exists():
        if on_error is not None:
            on_error(npz, None)
        return None
    try:
        return RunSeries.load(npz)
    except FormatError as err:
        if on_error is None:
            raise
        on_error(npz, err)
        return None


def _read_doc(path: Path) -> dict[str, Any]:
    """The JSON object of a ``closed_loop.json`` of this format version, or FormatError."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise FormatError(f"{path}: expected a closed_loop.json file ({err})") from None
    if not isinstance(doc, dict):
        raise FormatError(f"{path}: expected a JSON object, got {type(doc).__name__}")
    version = doc.get("format_version")
    if version != FORMAT_VERSION:
        raise FormatError(f"{path}: format_version: expected {FORMAT_VERSION} (rerun vslam "
                          f"closed-loop to rewrite it), got {version!r}")
    return doc


def _finite_or_none(value: Any) -> Any:
    """Non-finite floats as None (strict JSON), as ``ScenarioResult.to_json`` writes them."""
    return None if isinstance(value, float) and not math.isfinite(value) else value


_KIND_WORDS = {"str": "a string", "bool": "true or false", "float": "a number",
               "int": "an integer", "list": "a list", "dict": "an object"}


def _checked(doc: Mapping[str, Any], key: str, kind: str, where: str) -> Any:
    """``doc[key]`` checked against its kind (``float``: null reads as NaN; ``?``: null
    allowed); FormatError ``where: key: expected …`` when missing or of another kind."""
    if key not in doc:
        raise FormatError(f"{where}: {key}: expected the field, not in the file")
    value = doc[key]
    base = kind.rstrip("?")
    if value is None and (kind.endswith("?") or base == "float"):
        return None if kind.endswith("?") else math.nan
    number = isinstance(value, int | float) and not isinstance(value, bool)
    ok = {"str": isinstance(value, str), "bool": isinstance(value, bool),
          "float": number, "int": isinstance(value, int) and not isinstance(value, bool),
          "list": isinstance(value, list), "dict": isinstance(value, dict)}[base]
    if not ok:
        raise FormatError(f"{where}: {key}: expected {_KIND_WORDS[base]}, got {value!r}")
    return float(value) if base == "float" else value


#: Every closed-loop table column (the CLI and the HTML report each show a subset).
TABLE_HEADERS: tuple[str, ...] = (
    "terrain", "config", "pose source", "outcome", "max E (m)", "RMS E (m)", "min margin (m)",
    "capped (s)", "wheel RMSE (rad/s)", "NMPC p50/p99 (ms)", "×real time", "pose APE (m)")


def table_cells(run: ClosedLoopRun) -> dict[str, str]:
    """One run's text under every ``TABLE_HEADERS`` column (``outcome`` unstyled)."""
    ape = run.slam_figures.pose_ape_rmse if run.slam_figures is not None else None
    nm = "–" if run.nmpc_ms_p50 is None else f"{run.nmpc_ms_p50:.3f} / {run.nmpc_ms_p99:.3f}"
    return {
        "terrain": run.terrain, "config": run.config, "pose source": run.pose_source,
        "outcome": "completed" if run.completed else f"stopped: {run.stopped_by}",
        "max E (m)": f"{run.max_E:.3f}", "RMS E (m)": f"{run.rms_E:.3f}",
        "min margin (m)": f"{run.min_margin:.3f}", "capped (s)": f"{run.time_capped_s:.1f}",
        "wheel RMSE (rad/s)": f"{run.wheel_rmse:.4f}", "NMPC p50/p99 (ms)": nm,
        "×real time": f"{run.realtime_factor:.1f}",
        "pose APE (m)": "–" if ape is None else f"{ape:.3f}",
    }

