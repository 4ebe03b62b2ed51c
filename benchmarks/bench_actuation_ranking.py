"""Why Table III's steady-state ranking does not come out in simulation: the four actuation
controllers under the paper's step and under three harder, physically motivated conditions.

    .venv/bin/python benchmarks/bench_actuation_ranking.py [--conditions all] [--quick]

Prints, per controller, the mean true steady-state error |r − y| (m/s, wheel radius 0.5 m)
over the four Table III conditions (nominal, hot oil, heavy turn, both) for:

1. **step** — the Table III step (``vslam actuation``: ramp to 0.6 rad/s, hold; final 20 %);
2. **multi-span** — 0 → 0.6 → 1.2 → 0.4 rad/s (ramps at 0.2 rad/s², 5 s holds), the error over
   the last second of each hold: the paper's figure shows tracking "across three time spans";
3. **load ripple** — the step with the drive load oscillating ±0.1 about the condition's load
   at 0.2 Hz and 1 Hz (terrain undulations of 1.5 m and 0.3 m wavelength at 0.3 m/s), the
   error over the last 5 s;
4. **model-based RAC leakage** — its σ-modification rate σ ∈ {0.01 (default), 0.1, 1} 1/s on
   the step, with the integral of |e| (IAE, m) over the run: what a larger forgetting rate
   does to it.

The model-based RAC's RBF term, adapted by φ(θ̇_ref)·e at a fixed operating point, is an
integrator: under every piecewise-constant reference its steady-state error goes to the
sensor floor, so a ranking with RSDNN lowest needs either the robot's recorded drive data or
a handicapped baseline. This script prints the figures behind that statement; it asserts
nothing. About 2 minutes on one core (``--quick``: nominal condition only).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from control_loop.actuation import (
    CONTROLLER_NAMES,
    DEFAULT_CONDITIONS,
    ActuationSettings,
    make_controllers,
    simulate_run,
)
from control_loop.actuator import DrivePair, DriveParams
from control_loop.baselines import ModelBasedRAC, ModelBasedRacGains
from control_loop.robot import RobotParams
from control_loop.sdnn import default_sdnn
from control_loop.stepinfo import stepinfo

__all__ = ["main", "multi_span_reference"]

RADIUS = RobotParams().wheel_radius


def multi_span_reference(
    t: np.ndarray, levels: tuple[float, ...], hold: float, accel: float
) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """θ̇_ref(t) ramping at ``accel`` between ``levels`` with ``hold`` s at each, and the
    (start, end) time of each hold's last second."""
    ref = np.zeros_like(t)
    windows: list[tuple[float, float]] = []
    t0, prev = 0.0, 0.0
    for lv in levels:
        ramp = abs(lv - prev) / accel
        seg = (t >= t0) & (t < t0 + ramp)
        ref[seg] = prev + np.sign(lv - prev) * accel * (t[seg] - t0)
        end = t0 + ramp + hold
        ref[(t >= t0 + ramp) & (t < end)] = lv
        windows.append((end - 1.0, end))
        t0, prev = end, lv
    ref[t >= t0] = prev
    return ref, windows


def _sse(t: np.ndarray, ref: np.ndarray, w: np.ndarray, a: float, b: float) -> float:
    """Mean |r − y| (m/s) over [a, b), both sides."""
    sel = (t >= a) & (t < b)
    return float(RADIUS * np.abs(ref[sel, None] - w[sel]).mean())


def _step_sse(run, settings: ActuationSettings) -> float:  # type: ignore[no-untyped-def]
    """Table III's steady-state error of one step run (m/s), both sides: stepinfo's, as
    ``vslam actuation`` reports it."""
    return float(np.mean([
        stepinfo(run.t, RADIUS * run.w_true[:, s], reference=RADIUS * run.ref, y_init=0.0,
                 final_window=settings.final_window).steady_state_error
        for s in range(2)
    ]))


def main() -> None:
    """Run the four experiments and print one table per experiment."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="nominal condition only")
    args = ap.parse_args()
    conditions = DEFAULT_CONDITIONS[:1] if args.quick else DEFAULT_CONDITIONS
    dp = DriveParams()
    factories = make_controllers(default_sdnn(dp, RobotParams()), dp)
    base = ActuationSettings()
    print(f"# actuation ranking probe: {len(conditions)} condition(s), "
          f"load average {os.getloadavg()[0]:.2f}")
    t_start = time.perf_counter()

    def mean_over_conditions(run_one) -> dict[str, float]:  # type: ignore[no-untyped-def]
        out: dict[str, list[float]] = {c: [] for c in CONTROLLER_NAMES}
        for cond in conditions:
            drive = DrivePair(dp.with_conditions(viscosity_factor=cond.viscosity_factor),
                              seed=base.seed)
            for name in CONTROLLER_NAMES:
                out[name].append(run_one(factories[name](), drive, cond.load))
        return {k: float(np.mean(v)) for k, v in out.items()}

    # 1. the Table III step
    def step(ctrl, drive, load):  # type: ignore[no-untyped-def]
        return _step_sse(simulate_run(ctrl, drive, base, load), base)

    # 2. multi-span
    levels, hold = (0.6, 1.2, 0.4), 5.0
    ms = replace(base, duration=3.0 + 5 + 3.0 + 5 + 4.0 + 5 + 0.5)
    t_ms = np.arange(1, round(ms.duration / ms.dt) + 1) * ms.dt
    ref_ms, windows = multi_span_reference(t_ms - ms.dt, levels, hold, base.ramp_accel)

    def multi(ctrl, drive, load):  # type: ignore[no-untyped-def]
        run = simulate_run(ctrl, drive, ms, load, reference=ref_ms)
        return float(np.mean([_sse(run.t, run.ref, run.w_true, a, b) for a, b in windows]))

    # 3. load ripple
    t_st = np.arange(1, round(base.duration / base.dt) + 1) * base.dt

    def ripple(freq: float):  # type: ignore[no-untyped-def]
        def one(ctrl, drive, load):  # type: ignore[no-untyped-def]
            lo = np.clip(load + 0.1 * np.sin(2 * np.pi * freq * t_st), 0.0, None)
            run = simulate_run(ctrl, drive, base, lo)
            return _sse(run.t, run.ref, run.w_true, base.duration - 5.0, base.duration + 1)
        return one

    tables = {
        "step (Table III)": mean_over_conditions(step),
        "multi-span holds": mean_over_conditions(multi),
        "load ripple 0.2 Hz": mean_over_conditions(ripple(0.2)),
        "load ripple 1 Hz": mean_over_conditions(ripple(1.0)),
    }
    print(f"\n{'steady-state error (m/s)':26s}" + "".join(f"{c:>17s}" for c in CONTROLLER_NAMES))
    for title, row in tables.items():
        best = min(row, key=row.__getitem__)
        print(f"{title:26s}" + "".join(f"{row[c]:17.4f}" for c in CONTROLLER_NAMES)
              + f"   lowest: {best}")

    # 4. the model-based RAC's leakage
    print(f"\n{'model-based RAC sigma':26s}{'SSE step (m/s)':>17s}{'IAE (m)':>17s}")
    for sigma in (0.01, 0.1, 1.0):
        sse, iae = [], []
        for cond in conditions:
            drive = DrivePair(dp.with_conditions(viscosity_factor=cond.viscosity_factor),
                              seed=base.seed)
            ctrl = ModelBasedRAC(dp, ModelBasedRacGains(sigma=sigma))
            run = simulate_run(ctrl, drive, base, cond.load)
            sse.append(_step_sse(run, base))
            iae.append(float(RADIUS * np.abs(run.ref[:, None] - run.w_true).mean(axis=1).sum()
                             * base.dt))
        print(f"{sigma:<26g}{np.mean(sse):17.4f}{np.mean(iae):17.4f}")
    print(f"\n({time.perf_counter() - t_start:.0f} s)")


if __name__ == "__main__":
    main()
