"""Loop closure end to end: the same sequence with and without loop closing, scored against
exact truth. Prints loops closed, keyframe APE (m and % of path), max |z error| (height drift),
the loop events and the global-BA merges. Nothing is asserted.

    .venv/bin/python benchmarks/bench_loops.py [URI] [--max-frames N] [--set KEY=VALUE ...]
        [--only on|off] [--out DIR]

Default URI: ``synthetic:lemniscate?laps=1.2`` (the start is revisited after one lap). A
handicapped front end (e.g. ``--set ORBextractor.nFeatures=400``) makes drift, and so loops,
larger. On the shared 2-core machine a 1.2-lap run takes 10-15 min; figures are pessimistic.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vslam.metrics import ape
from vslam.slam.run import run_slam
from vslam.slam.settings import Settings, apply_overrides


def score(res: Any, gt: Any) -> dict[str, float]:
    """APE of the keyframes against exact truth, its share of the path, max |z error|."""
    a = ape(gt, res.keyframes, align="se3")
    dz = np.abs(a.aligned_estimate.positions[:, 2] - a.reference.positions[:, 2])
    length = float(gt.path_length())
    return {
        "ape_kf_m": float(a.stats.rmse),
        "ape_kf_pct": 100.0 * float(a.stats.rmse) / length,
        "max_abs_z_m": float(dz.max()),
        "path_m": length,
    }


def run(uri: str, settings: Settings, out: Path, max_frames: int | None) -> dict[str, Any]:
    """One run; its summary plus the truth-scored figures and loop-closer details."""
    from vslam.io import open_sequence

    res = run_slam(uri, settings, out, max_frames=max_frames, progress=False, reference="truth")
    with open_sequence(uri) as seq:
        gt = seq.ground_truth
    assert gt is not None
    if max_frames is not None:
        gt = gt[: min(len(gt), max_frames)]
    row = dict(res.summary)
    row.update(score(res, gt))
    return row


def main() -> None:
    """Parse arguments, run with loop closing on and off, print the comparison."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("uri", nargs="?", default="synthetic:lemniscate?laps=1.2")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--only", choices=["on", "off"], default=None)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    base = apply_overrides(Settings(), args.set)
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_loops_"))
    rows = {}
    for name, lc in (("on", 1), ("off", 0)):
        if args.only not in (None, name):
            continue
        s = apply_overrides(base, [f"System.LoopClosing={lc}"])
        rows[name] = run(args.uri, s, out / name, args.max_frames)
    print(f"# {args.uri} {' '.join(args.set)} (outputs in {out})")
    keys = [
        ("loops_closed", "loops", "{:d}"),
        ("keyframes", "keyframes", "{:d}"),
        ("path_m", "path (m)", "{:.1f}"),
        ("ape_kf_m", "APE KF vs truth (m)", "{:.4f}"),
        ("ape_kf_pct", "APE KF (% of path)", "{:.3f}"),
        ("max_abs_z_m", "max |z error| (m)", "{:.4f}"),
        ("ape_odom_rmse", "APE online (m)", "{:.4f}"),
        ("place_query_ms_p50", "place query p50 (ms)", "{}"),
        ("loop_ms_p50", "loop closing p50 (ms)", "{}"),
        ("fps", "frames/s", "{}"),
    ]
    print(f"{'':24s}" + "".join(f"{n:>12s}" for n in rows))
    for key, label, fmt in keys:
        cells = []
        for r in rows.values():
            v = r.get(key)
            cells.append("-" if v is None else fmt.format(v))
        print(f"{label:24s}" + "".join(f"{c:>12s}" for c in cells))
    if "on" in rows and "off" in rows:
        ratio = rows["on"]["ape_kf_m"] / max(rows["off"]["ape_kf_m"], 1e-12)
        print(f"APE KF on / off: {ratio:.2f}")


if __name__ == "__main__":
    main()
