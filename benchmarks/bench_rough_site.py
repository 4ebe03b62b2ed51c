"""Issue 14's targets on the rough work site, each printed with the command that gives it.

* ``drift`` — ``synthetic:lemniscate?preset=rough-site&laps=2`` with ``--no-loop-closure``:
  RPE translation RMSE over 10 m segments against exact truth (target 0.03–0.2 m, i.e.
  0.3–2 % drift), frames lost (target 0), keyframe APE against truth.
* ``loops`` — the same with loop closing: loops closed, at which lap each closed, whether any
  joins places that are truly apart (a false loop: the two keyframes' true positions more than
  ``--false-m`` apart), and the keyframe APE against the no-loop run's (target ≤ ½).
  ``--uri 'synthetic:lemniscate?preset=repetitive&laps=2'`` checks false loops there.
* ``kitti`` — three runs of the shared KITTI clip (concurrent, the default mode): the APE
  range (held-out real data).
* ``sweep SUMMARY.json|results.sqlite`` — does a ``vslam sweep --repeat 3`` separate its
  best and worst cells (APE odometry against truth) beyond their spread? Welch's t-test, as
  the table does (the store also reads a sweep still running).

Runs are ``--deterministic`` (seed 0) unless ``--concurrent``, so their figures repeat. The
metrics are what ``vslam eval`` prints on the run's files (the commands are printed)::

    .venv/bin/python benchmarks/bench_rough_site.py drift loops [--laps 2] [--out DIR]
    .venv/bin/python benchmarks/bench_rough_site.py loops --no-baseline \
        --uri 'synthetic:lemniscate?preset=repetitive&laps=2'
    .venv/bin/python benchmarks/bench_rough_site.py kitti
    .venv/bin/python benchmarks/bench_rough_site.py sweep demo_out/sweep/summary.json
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
KITTI = ROOT.parent / "shared" / "data" / "kitti_clip"


def _eval(kind: str, ref: Path, est: Path, *extra: str) -> float:
    """``vslam eval KIND REF EST …``'s RMSE, printed with its command."""
    from vslam.cli.main import main

    out = est.parent / f"eval_{kind}_{est.stem}_{len(extra)}.json"
    argv = ["eval", kind, str(ref), str(est), *extra, "--json", str(out)]
    if main(argv) != 0:
        raise RuntimeError(f"vslam {' '.join(argv)} failed")
    rmse = float(json.loads(out.read_text())["rmse"])
    print(f"    $ vslam {' '.join(argv[:-2])}  ->  rmse {rmse:.4f} m")
    return rmse


class _LoopLog(logging.Handler):
    """Records each "loop closed" message's keyframe pair with both keyframes' timestamps,
    looked up in the live map while both still exist (a keyframe may be culled later)."""

    def __init__(self, slams: list[Any]) -> None:
        super().__init__(logging.INFO)
        self.slams = slams
        self.loops: list[tuple[int, int, float | None, float | None, float]] = []

    def emit(self, record: logging.LogRecord) -> None:
        if not record.getMessage().startswith("loop closed"):
            return
        cur, old = int(record.args[0]), int(record.args[1])  # type: ignore[index]
        stamps = [self._stamp(k) for k in (cur, old)]
        self.loops.append((cur, old, stamps[0], stamps[1], float(record.args[3])))  # type: ignore[index]

    def _stamp(self, kf_id: int) -> float | None:
        for slam in self.slams:
            tracker = slam.tracker
            for mp in [tracker.map, *getattr(tracker, "maps", [])]:
                kf = mp.keyframes.get(kf_id)
                if kf is not None:
                    return float(kf.timestamp)
        return None


def _run(uri: str, out: Path, loops: bool, concurrent: bool) -> tuple[dict[str, Any], _LoopLog]:
    """One ``vslam run`` in this process (so the loop log can see the map)."""
    import vslam.slam.run as runmod
    from vslam.slam.settings import Settings, apply_overrides

    captured: list[Any] = []
    base = runmod.Slam

    class _Seen(base):  # type: ignore[misc, valid-type]
        """The run's Slam, kept so the loop log can look its keyframes up."""

        def __init__(self, *a: Any, **kw: Any) -> None:
            super().__init__(*a, **kw)
            captured.append(self)

    handler = _LoopLog(captured)
    lc_log = logging.getLogger("vslam.slam.places.loop_closing")
    lc_log.addHandler(handler)
    lc_log.setLevel(logging.INFO)
    flags = ([] if loops else ["--no-loop-closure"]) + ([] if concurrent else ["--deterministic"])
    print(f"  $ vslam run '{uri}' {' '.join(flags)} --out {out}")
    settings = apply_overrides(Settings(deterministic=not concurrent),
                               [] if loops else ["System.LoopClosing=0"])
    runmod.Slam = _Seen  # type: ignore[misc]
    t0 = time.perf_counter()
    try:
        res = runmod.run_slam(uri, settings, out, progress=False,
                              seed=None if concurrent else 0)
    finally:
        runmod.Slam = base  # type: ignore[misc]
        lc_log.removeHandler(handler)
    s = res.summary
    print(f"    {s['frames']} frames, {s['lost_frames']} lost, {s['keyframes']} keyframes, "
          f"{s['loops_closed']} loops closed, {time.perf_counter() - t0:.0f} s wall "
          f"(load {os.getloadavg()[0]:.1f})")
    return s, handler


def drift_and_loops(uri: str, out: Path, targets: set[str], concurrent: bool,
                    false_m: float, baseline: bool = True) -> None:
    """The no-loop drift target, then (if asked) the loop targets against that run
    (``baseline=False``: the loop run alone, e.g. to count false loops)."""
    from vslam.io.sequences import open_sequence

    with open_sequence(uri) as seq:
        gt = seq.ground_truth
        laps = float(dict(p.split("=") for p in uri.partition("?")[2].split("&") if p)
                     .get("laps", 1.0))
    assert gt is not None
    lap_m = gt.path_length() / laps
    print(f"{uri}: {len(gt)} frames, path {gt.path_length():.1f} m ({lap_m:.1f} m per lap)")
    kf_ape: dict[str, float] = {}
    for loops in (False, True):
        name = "loop" if loops else "noloop"
        if (name == "noloop" and (not targets & {"drift", "loops"} or (
                "drift" not in targets and not baseline))) or (
                name == "loop" and "loops" not in targets):
            continue
        d = out / name
        s, log_ = _run(uri, d, loops, concurrent)
        gt_tum = d / "ground_truth.tum"
        kf_ape[name] = _eval("ape", gt_tum, d / "keyframes.tum", "--align", "se3")
        # Sim(3) alignment takes out a consistent scale error (the calibration's depth bias,
        # which no loop can remove): what is left is the drift a loop could correct
        kf_ape[name + "_sim3"] = _eval("ape", gt_tum, d / "keyframes.tum", "--align", "sim3")
        print(f"    returns closed by re-observing old points (global BA): "
              f"{s.get('reassociation_global_ba') or 0}")
        if not loops:
            rpe = _eval("rpe", gt_tum, d / "frames.tum", "--delta", "10", "--unit", "m")
            ok = 0.03 <= rpe <= 0.2 and s["lost_frames"] == 0
            print(f"  drift: RPE {rpe:.3f} m over 10 m = {rpe / 10 * 100:.2f} %, "
                  f"{s['lost_frames']} frames lost -> target (0.03-0.2 m, 0 lost) "
                  f"{'met' if ok else 'NOT met'}")
            continue
        dist = gt.cumulative_distance()
        pos = gt.positions
        false = 0
        per_lap: dict[int, int] = {}
        for cur, old, t_cur, t_old, corr in log_.loops:
            if t_cur is None or t_old is None:
                print(f"  loop {cur}-{old}: a keyframe is gone from the map (not checked)")
                continue
            i, j = (int(np.argmin(np.abs(gt.timestamps - t))) for t in (t_cur, t_old))
            apart = float(np.linalg.norm(pos[i] - pos[j]))
            lap = int(dist[i] // lap_m) + 1
            per_lap[lap] = per_lap.get(lap, 0) + 1
            false += apart > false_m
            print(f"  loop {cur}-{old}: at {dist[i]:.1f} m (lap {lap}) with the keyframe of "
                  f"{dist[j]:.1f} m; true positions {apart:.2f} m apart "
                  f"({'FALSE' if apart > false_m else 'true'}), correction {corr:.3f} m")
        want = range(2, int(np.ceil(laps)) + 1)
        ok_laps = all(per_lap.get(k, 0) >= 1 for k in want)
        line = (f"  loops: {s['loops_closed']} closed, per lap {dict(sorted(per_lap.items()))},"
                f" {false} false (> {false_m:g} m apart) -> >= 1 per lap after the first "
                f"{'met' if ok_laps else 'NOT met'}, no false loop "
                f"{'met' if false == 0 else 'NOT met'}")
        print(line)
        if "noloop" in kf_ape:
            ratio = kf_ape["loop"] / kf_ape["noloop"]
            print(f"  keyframe APE vs truth: {kf_ape['loop']:.3f} m with loops, "
                  f"{kf_ape['noloop']:.3f} m without = x{ratio:.2f} -> target (<= 0.5) "
                  f"{'met' if ratio <= 0.5 else 'NOT met'}; Sim(3)-aligned "
                  f"{kf_ape['loop_sim3']:.3f} vs {kf_ape['noloop_sim3']:.3f} m = "
                  f"x{kf_ape['loop_sim3'] / kf_ape['noloop_sim3']:.2f}")


def kitti(out: Path, runs: int) -> None:
    """The shared KITTI clip's APE over ``runs`` concurrent runs (the default mode, whose
    thread timing makes runs differ: its run-to-run range; deterministic runs repeat)."""
    if not KITTI.is_dir():
        print(f"kitti: {KITTI} absent, skipped")
        return
    uri = f"kitti:{KITTI}#90"
    apes: dict[str, list[float]] = {"frames": [], "keyframes": []}
    for k in range(runs):
        d = out / f"kitti{k}"
        _run(uri, d, True, True)
        for name, got in apes.items():
            got.append(_eval("ape", d / "ground_truth.tum", d / f"{name}.tum", "--align", "se3"))
    for name, got in apes.items():
        print(f"kitti clip APE ({name}, SE(3)) over {runs} runs: {min(got):.4f}-{max(got):.4f} m"
              f" (mean {np.mean(got):.4f})")


def _label(settings: dict[str, Any]) -> str:
    return ", ".join(f"{k.split('.')[-1]}={v}" for k, v in sorted(settings.items()))


def _store_rows(db: Path, metric: str) -> list[Any]:
    """Cells of a sweep's SQLite store from its finished runs (a sweep still running, or
    stopped: ``summary.json`` is written at the end); ``metric`` a run.json key in m → mm."""
    import sqlite3

    from tuning.ranking import CellStat

    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    runs: dict[tuple[str, str], list[float]] = {}
    for seq, sj, mj in con.execute(
            "SELECT sequence, settings_json, metrics_json FROM runs WHERE status = 'ok'"):
        value = json.loads(mj or "{}").get(metric)
        if value is not None:
            runs.setdefault((seq, sj), []).append(float(value) * 1000)
    con.close()
    return [CellStat(_label(json.loads(sj)) + (f" [{seq}]" if len({q for q, _ in runs}) > 1
                                              else ""), float(np.mean(v)),
                     float(np.std(v, ddof=1)) if len(v) > 1 else float("nan"), len(v), None)
            for (seq, sj), v in runs.items()]


def sweep(summary: Path, metric: str) -> None:
    """Best and worst cells of a sweep's ``summary.json`` (or its SQLite store, ``metric``
    then a run.json key such as ``ape_odom_rmse_truth``) and whether Welch separates them."""
    from tuning.ranking import CellStat, welch_p

    if summary.suffix == ".sqlite":
        rows = _store_rows(summary, metric)
    else:
        cells = [c for c in json.loads(summary.read_text())["cells"]
                 if c.get(metric) is not None]
        rows = [CellStat(_label(c["settings"]), float(c[metric]),
                         float(c["std"].get(metric, float("nan"))),
                         int(c["runs"]) - int(c["failed"]), c) for c in cells]
    if not rows:
        print(f"sweep: no cell has {metric}")
        return
    rows.sort(key=lambda r: r.mean)
    print(f"sweep {summary}: {len(rows)} cells, {metric} (mean ± std over repetitions):")
    for r in rows:
        print(f"  {r.mean:9.2f} ± {r.std:6.2f} (n={r.n})  {r.label}")
    best, worst = rows[0], rows[-1]
    p = welch_p(best, worst)
    spread = max(best.std, worst.std)
    print(f"  best vs worst: {worst.mean - best.mean:.2f} mm apart, spreads {best.std:.2f} / "
          f"{worst.std:.2f} mm, Welch p = {p if p is None else f'{p:.3g}'} -> separated "
          f"{'yes' if p is not None and p < 0.05 else 'no'}"
          f"{' (zero spread: identical repetitions, no test of noise)' if spread == 0 else ''}")


def main() -> None:
    """Parse the targets and run them."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("targets", nargs="+", help="drift, loops, kitti, sweep SUMMARY.json")
    p.add_argument("--uri", default=None, help="default: the rough site, --laps laps")
    p.add_argument("--laps", type=float, default=2.0)
    p.add_argument("--out", type=Path, default=Path("/tmp/bench_rough_site"))
    p.add_argument("--concurrent", action="store_true", help="not --deterministic")
    p.add_argument("--false-m", type=float, default=3.0,
                   help="a loop between keyframes truly farther apart is false (m)")
    p.add_argument("--no-baseline", action="store_true",
                   help="loops: skip the no-loop run (no APE ratio; false loops only)")
    p.add_argument("--kitti-runs", type=int, default=3)
    p.add_argument("--metric", default=None, help="sweep column (default: ape_odom_truth_mm "
                   "in summary.json, ape_odom_rmse_truth in a store)")
    a = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    wanted = set(a.targets)
    uri = a.uri or f"synthetic:lemniscate?preset=rough-site&laps={a.laps:g}"
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    if wanted & {"drift", "loops"}:
        drift_and_loops(uri, a.out, wanted, a.concurrent, a.false_m, not a.no_baseline)
    if "kitti" in wanted:
        kitti(a.out, a.kitti_runs)
    if "sweep" in wanted:
        paths = [Path(t) for t in a.targets if t.endswith((".json", ".sqlite"))]
        if not paths:
            p.error("sweep: give the sweep's summary.json or results.sqlite")
        for path in paths:
            sweep(path, a.metric or ("ape_odom_rmse_truth" if path.suffix == ".sqlite"
                                     else "ape_odom_truth_mm"))


if __name__ == "__main__":
    main()
