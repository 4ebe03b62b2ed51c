"""The actuation-level comparison (the paper's Table III): wheel-speed step tracking of the
model-free RAC, the model-based RAC with NN, the SDNN policy and the RSDNN policy on the
black-box drive, in nominal and out-of-training-distribution conditions.

The step: the wheel reference rises from 0 to ``step_speed`` at the NMPC's |θ̈| bound
(0.2 rad/s², so 3 s for 0.6 rad/s = 0.3 m/s), then holds — the reference a low-level loop
actually receives from the NMPC. The pose error seen by the barrier is held at ``E`` (the
test ignores the robot task, as the paper's does); metrics come from the TRUE wheel rim
speed (m/s) of both sides (averaged); the controllers see it only through the 1 kHz sensor
model of :mod:`control_loop.sensors` (noise, quantisation, a few ms of delay) and command the
PMSMs through its rpm channel (integer rpm). The steady-state error as the sensor reports
it is kept beside the true one: noise adds ≈ 0.8·σ to a mean |r − y| of the reading.

What comes out (default settings, ``vslam actuation``): the model-free RAC (no model, no
integral action) lags the ramp and creeps up to the reference (latest peak, largest IAE
with the SDNN policy) with SSE ≈ δ_ρ·900 rpm/γ_ρ; the model-based RAC's RBF term is an
integrator at a fixed operating point, so its true SSE is ≈ 0; RSDNN beats the SDNN policy
but, being proportional in e with a gain capped at ≈ 1,000 rpm per rad/s by the drive's
2.9 Hz hydraulic mode, keeps SSE ≈ SDNN mismatch / gain, so it does *not* have the lowest
SSE of the four — unlike the paper's Table III. Mean over the four conditions at the time
of writing (true SSE, m/s): model-free 0.012, model-based 0.000, SDNN 0.020, RSDNN 0.011;
RSDNN's nominal run never settles in the 2 % band (its gain sits near the mode's margin,
so sensor noise and the 3 ms delay keep it ringing at ±0.006 m/s)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field

import numpy as np
from rich.table import Table

from control_loop.actuator import DrivePair, DriveParams
from control_loop.baselines import ModelBasedRAC, ModelFreeRAC
from control_loop.plant import FloatArray
from control_loop.robot import RobotParams
from control_loop.rsdnn import RSDNN, LowLevelController, RsdnnGains
from control_loop.sdnn import SDNN, default_sdnn
from control_loop.sensors import CommandChannel, CommandModel, SensorModel, WheelSpeedSensor
from control_loop.stepinfo import StepInfo, stepinfo
from vslam.errors import ControlError

__all__ = [
    "CONTROLLER_NAMES",
    "TUNING_FIXED",
    "TUNING_GRIDS",
    "ActuationCondition",
    "ActuationReport",
    "ActuationSettings",
    "ControllerResult",
    "StepRun",
    "make_controllers",
    "reference_profile",
    "render_table",
    "report_to_json",
    "run_actuation",
    "simulate_run",
    "simulate_step",
    "tune_gains",
]

CONTROLLER_NAMES: tuple[str, ...] = ("model-free-rac", "model-based-rac", "sdnn", "rsdnn")


@dataclass(frozen=True)
class ActuationCondition:
    """Operating condition of one run: oil ``viscosity_factor`` (< 1 hot oil, more leakage)
    and normalised drive ``load`` (the SDNN's training data spans 0–0.33)."""

    name: str
    viscosity_factor: float = 1.0
    load: float = 0.15


DEFAULT_CONDITIONS: tuple[ActuationCondition, ...] = (
    ActuationCondition("nominal", 1.0, 0.15),
    ActuationCondition("hot-oil", 0.5, 0.15),
    ActuationCondition("heavy-turn", 1.0, 0.7),
    ActuationCondition("hot-oil+heavy-turn", 0.5, 0.7),
)


@dataclass(frozen=True)
class ActuationSettings:
    """Experiment settings (see module docstring). ``sensor`` / ``command``: measurement and
    command-channel models (:mod:`control_loop.sensors`, defaults justified there);
    ``SensorModel.ideal()`` and ``CommandModel(quantum=0)`` give the idealised loop."""

    step_speed: float = 0.6
    ramp_accel: float = 0.2
    duration: float = 15.0
    dt: float = 1e-3
    E: float = 0.2
    sensor: SensorModel = field(default_factory=SensorModel)
    command: CommandModel = field(default_factory=CommandModel)
    seed: int = 0
    final_window: float = 0.2
    conditions: tuple[ActuationCondition, ...] = DEFAULT_CONDITIONS

    def __post_init__(self) -> None:
        if not (self.step_speed > 0 and self.ramp_accel > 0 and self.dt > 0):
            raise ControlError("ActuationSettings: step_speed, ramp_accel and dt must be > 0")
        if self.duration < self.step_speed / self.ramp_accel + 1.0:
            raise ControlError(
                f"ActuationSettings.duration: expected >= ramp time + 1 s, got {self.duration}"
            )
        if not self.conditions:
            raise ControlError("ActuationSettings.conditions: expected at least one condition")


@dataclass(frozen=True)
class ControllerResult:
    """Table III row: metrics in s and m/s (mean over conditions and both sides), from the
    true wheel speed; ``measured_sse_mps`` is the steady-state error of the sensor reading."""

    name: str
    peak_time_s: float
    overshoot_mps: float
    settling_time_s: float
    steady_state_error_mps: float
    measured_sse_mps: float = float("nan")


@dataclass(frozen=True)
class StepRun:
    """One step test: time (N,), reference (N,), true and measured wheel speed (N, 2) rad/s,
    rpm command as received by the inverter (N, 2)."""

    t: FloatArray
    ref: FloatArray
    w_true: FloatArray
    w_meas: FloatArray
    u: FloatArray


@dataclass(frozen=True)
class ActuationReport:
    """All rows (mean over conditions) plus per-condition rows."""

    controllers: tuple[ControllerResult, ...]
    per_condition: Mapping[str, tuple[ControllerResult, ...]] = field(default_factory=dict)
    settings: ActuationSettings = field(default_factory=ActuationSettings)


def reference_profile(t: FloatArray, settings: ActuationSettings) -> FloatArray:
    """θ̇_ref(t): ramp at ``ramp_accel`` from 0 up to ``step_speed``, then hold."""
    return np.minimum(settings.ramp_accel * np.asarray(t, dtype=np.float64), settings.step_speed)


def make_controllers(
    sdnn: SDNN, drive_params: DriveParams | None = None, rsdnn_gains: RsdnnGains | None = None
) -> dict[str, Callable[[], LowLevelController]]:
    """Factories for the four controllers, keyed by their CLI/JSON names."""
    dp = drive_params if drive_params is not None else DriveParams()
    return {
        "model-free-rac": lambda: ModelFreeRAC(),
        "model-based-rac": lambda: ModelBasedRAC(dp),
        "sdnn": lambda: RSDNN(sdnn, rsdnn_gains, adaptive=False),
        "rsdnn": lambda: RSDNN(sdnn, rsdnn_gains, adaptive=True),
    }


def simulate_run(
    controller: LowLevelController,
    drive: DrivePair,
    settings: ActuationSettings,
    load: float | FloatArray,
    reference: FloatArray | None = None,
) -> StepRun:
    """Run one test through the sensor and command models of ``settings``: the step of
    ``settings`` unless ``reference`` (N,) rad/s is given (N = duration/dt samples); ``load``
    is a constant or (N,) per-sample drive load (both sides)."""
    s = settings
    n = round(s.duration / s.dt)
    t = np.arange(1, n + 1) * s.dt
    ref = reference_profile(t - s.dt, s) if reference is None else np.asarray(reference, float)
    lo = np.broadcast_to(np.asarray(load, dtype=np.float64), (n,))
    if ref.shape != (n,):
        raise ControlError(f"simulate_run: reference: expected shape ({n},), got {ref.shape}")
    sensor = WheelSpeedSensor(s.sensor, s.dt, s.seed)
    channel = CommandChannel(s.command)
    w = np.empty((n, 2))
    y = np.empty((n, 2))
    us = np.empty((n, 2))
    drive.reset()
    controller.reset()
    for k in range(n):
        meas = sensor.measure(drive.wheel_speed)
        r = (ref[k], ref[k])
        u = channel.apply(controller.command(r, meas, s.E, s.dt), s.dt)
        y[k] = meas
        us[k] = u
        w[k] = drive.step(u, (lo[k], lo[k]), s.dt)
    return StepRun(t, ref, w, y, us)


def simulate_step(
    controller: LowLevelController,
    drive: DrivePair,
    settings: ActuationSettings,
    load: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Run one step test; returns (t (N,), θ̇_ref (N,), true wheel speeds (N, 2))."""
    run = simulate_run(controller, drive, settings, load)
    return run.t, run.ref, run.w_true


def _metrics(
    t: FloatArray, ref: FloatArray, w: FloatArray, radius: float, settings: ActuationSettings
) -> list[StepInfo]:
    return [
        stepinfo(
            t,
            radius * w[:, s],
            reference=radius * ref,
            y_init=0.0,
            final_window=settings.final_window,
        )
        for s in range(2)
    ]


def _measured_sse(run: StepRun, radius: float, settings: ActuationSettings) -> list[float]:
    """Per side: mean |r − y_measured| (m/s) over the final window (as stepinfo's SSE)."""
    n_final = max(1, round(settings.final_window * run.t.size))
    err = np.abs(run.ref[-n_final:, None] - run.w_meas[-n_final:])
    return [float(v) for v in radius * err.mean(axis=0)]


def _row(name: str, infos: list[StepInfo], measured: list[float] | None = None) -> ControllerResult:
    def mean(vals: list[float]) -> float:
        finite = [v for v in vals if math.isfinite(v)]
        return float(np.mean(finite)) if finite and len(finite) == len(vals) else float("nan")

    return ControllerResult(
        name,
        mean([i.peak_time for i in infos]),
        mean([i.overshoot for i in infos]),
        mean([i.settling_time for i in infos]),
        mean([i.steady_state_error for i in infos]),
        mean(measured) if measured else float("nan"),
    )


def run_actuation(
    settings: ActuationSettings | None = None,
    sdnn: SDNN | None = None,
    drive_params: DriveParams | None = None,
    robot_params: RobotParams | None = None,
    controllers: tuple[str, ...] = CONTROLLER_NAMES,
    progress: Callable[[str], None] | None = None,
    rsdnn_gains: RsdnnGains | None = None,
) -> ActuationReport:
    """Run every controller in every condition; rows are means over conditions and sides
    (NaN settling time if any run never settles)."""
    s = settings if settings is not None else ActuationSettings()
    dp = drive_params if drive_params is not None else DriveParams()
    rp = robot_params if robot_params is not None else RobotParams()
    model = sdnn if sdnn is not None else default_sdnn(dp, rp)
    factories = make_controllers(model, dp, rsdnn_gains)
    unknown = [c for c in controllers if c not in factories]
    if unknown:
        raise ControlError(f"controllers: unknown {unknown}; expected some of {CONTROLLER_NAMES}")
    per_cond: dict[str, list[ControllerResult]] = {}
    all_infos: dict[str, list[StepInfo]] = {c: [] for c in controllers}
    all_meas: dict[str, list[float]] = {c: [] for c in controllers}
    for cond in s.conditions:
        drive = DrivePair(dp.with_conditions(viscosity_factor=cond.viscosity_factor), seed=s.seed)
        rows = []
        for name in controllers:
            if progress is not None:
                progress(f"{cond.name}: {name}")
            run = simulate_run(factories[name](), drive, s, cond.load)
            infos = _metrics(run.t, run.ref, run.w_true, rp.wheel_radius, s)
            meas = _measured_sse(run, rp.wheel_radius, s)
            all_infos[name].extend(infos)
            all_meas[name].extend(meas)
            rows.append(_row(name, infos, meas))
        per_cond[cond.name] = rows
    return ActuationReport(
        tuple(_row(c, all_infos[c], all_meas[c]) for c in controllers),
        {k: tuple(v) for k, v in per_cond.items()},
        s,
    )


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else round(float(x), 6)


def report_to_json(report: ActuationReport) -> dict[str, object]:
    """``{"controllers": [{"name", "peak_time_s", "overshoot_mps", "settling_time_s",
    "steady_state_error_mps"}], "measured_steady_state_error_mps": {name: value},
    "per_condition": {...}, "settings": {...}}`` (NaN → null). Table metrics are from the
    true wheel speed; the measured SSE (sensor reading) is reported separately."""
    keys = ("name", "peak_time_s", "overshoot_mps", "settling_time_s", "steady_state_error_mps")

    def rows(rs: tuple[ControllerResult, ...]) -> list[dict[str, object]]:
        out = []
        for r in rs:
            d = asdict(r)
            out.append({k: (_num(d[k]) if isinstance(d[k], float) else d[k]) for k in keys})
        return out

    settings = asdict(report.settings)
    settings["command"]["max_rate"] = _num(report.settings.command.max_rate)  # inf → null
    return {
        "controllers": rows(report.controllers),
        "measured_steady_state_error_mps": {
            r.name: _num(r.measured_sse_mps) for r in report.controllers
        },
        "per_condition": {k: rows(v) for k, v in report.per_condition.items()},
        "per_condition_measured_sse_mps": {
            k: {r.name: _num(r.measured_sse_mps) for r in v}
            for k, v in report.per_condition.items()
        },
        "settings": settings,
    }


def render_table(rows: tuple[ControllerResult, ...], title: str) -> Table:
    """Rich table in the layout of the paper's Table III (best value per column in green)."""
    table = Table(title=title)
    table.add_column("Control\nmethod", no_wrap=True)
    cols = [
        ("Peak\ntime (s)", "peak_time_s"),
        ("Maximum\novershoot\n(m/s)", "overshoot_mps"),
        ("Settling\ntime (s)", "settling_time_s"),
        ("Steady-state\nerror (m/s)", "steady_state_error_mps"),
        ("SSE as\nmeasured\n(m/s)", "measured_sse_mps"),
    ]
    for header, _ in cols:
        table.add_column(header, justify="right")
    best = {}
    for _, key in cols:
        vals = [getattr(r, key) for r in rows if math.isfinite(getattr(r, key))]
        best[key] = min(vals) if vals else None
    for r in rows:
        cells = []
        for _, key in cols:
            v = getattr(r, key)
            txt = "—" if not math.isfinite(v) else f"{v:.3f}"
            cells.append(
                f"[green]{txt}[/green]" if best[key] is not None and v == best[key] else txt
            )
        table.add_row(r.name, *cells)
    return table


# Grids of the fair tuning protocol (``tune_gains``, nominal condition, default sensor model).
# The model-free grid is the last of three refinements (coarse: k ∈ {250, 500, 900},
# γ_ρ ∈ {1e3 … 1e6}, δ_ρ ∈ {0.1, 0.5, 2}, φ ∈ {0.01, 0.05, 0.2}); its optimum is interior.
# The model-based and RSDNN defaults were re-checked with the sensor model: still the best.
TUNING_GRIDS: dict[str, dict[str, tuple[float, ...]]] = {
    "model-free-rac": {
        "k": (500.0, 700.0, 900.0),
        "gamma_rho": (1000.0, 2000.0, 5000.0),
        "delta_rho": (0.02, 0.05, 0.1),
        "phi": (0.002, 0.01),
    },
    "model-based-rac": {
        "k": (100.0, 250.0, 500.0, 900.0),
        "Gamma": (300.0, 1000.0, 3000.0, 10000.0),
        "sigma": (0.01, 0.1),
    },
    "rsdnn": {
        "epsilon": (500.0, 1000.0, 1500.0, 1800.0),
        "gamma": (200.0, 400.0, 800.0, 1600.0),
        "delta": (0.1, 0.5),
    },
}


TUNING_FIXED: dict[str, dict[str, object]] = {"model-free-rac": {"robust": "bound"}}
"""Non-grid gain fields used by :func:`tune_gains` when ``fixed`` is not given."""


def tune_gains(
    name: str,
    sdnn: SDNN | None = None,
    settings: ActuationSettings | None = None,
    grid: Mapping[str, tuple[float, ...]] | None = None,
    drive_params: DriveParams | None = None,
    fixed: Mapping[str, object] | None = None,
) -> list[tuple[float, dict[str, float]]]:
    """The fair tuning protocol behind the defaults: grid-search each controller's gains on
    the *nominal* condition only (in distribution; the defaults used 40 s runs), scoring
    the mean |θ̇_ref − θ̇| over the run (IAE/T, both sides; oscillation and slowness both
    cost), with the measurement/command models of ``settings`` in the loop (as tuning on the
    machine would be). ``fixed`` holds non-grid gain fields (e.g. ``{"robust": "bound"}``).
    Returns (score, gains) sorted best first. The SDNN policy has no gains to tune."""
    import itertools

    from control_loop.baselines import ModelBasedRacGains, ModelFreeRacGains

    s = settings if settings is not None else ActuationSettings()
    dp = drive_params if drive_params is not None else DriveParams()
    g = dict(grid if grid is not None else TUNING_GRIDS[name])
    nominal = s.conditions[0]
    out: list[tuple[float, dict[str, float]]] = []
    for values in itertools.product(*g.values()):
        gains = dict(zip(g.keys(), values, strict=True))
        extra = dict(fixed if fixed is not None else TUNING_FIXED.get(name, {}))
        ctrl: LowLevelController
        if name == "model-free-rac":
            ctrl = ModelFreeRAC(ModelFreeRacGains(**gains, **extra))  # type: ignore[arg-type]
        elif name == "model-based-rac":
            ctrl = ModelBasedRAC(dp, ModelBasedRacGains(**gains, **extra))  # type: ignore[arg-type]
        elif name == "rsdnn":
            model = sdnn if sdnn is not None else default_sdnn(dp)
            pair = {k: (v, v) for k, v in gains.items()}
            if "epsilon" in pair:
                pair["kappa"] = (0.5 * gains["epsilon"],) * 2
            ctrl = RSDNN(model, RsdnnGains(**pair))
        else:
            raise ControlError(f"tune_gains: no gains to tune for {name!r}")
        drive = DrivePair(dp.with_conditions(viscosity_factor=nominal.viscosity_factor), s.seed)
        _, ref, w = simulate_step(ctrl, drive, s, nominal.load)
        out.append((float(np.mean(np.abs(w - ref[:, None]))), gains))
    out.sort(key=lambda r: r[0])
    return out
