"""Why the lemniscate closes no loop: per-keyframe covisibility with lap-1 keyframes.

Runs ``run_slam`` (same outputs as ``vslam run``) with a diagnostic keyframe hook that, after
local mapping and before loop closing, records for each keyframe: its drift against truth,
how many of its covisible keyframes are "old" (>= ``--old-gap`` m of travel back), whether they
were covisible already when tracking created it (tracking's local map) or only after local
mapping (triangulation / fusion), whether the old points it sees were seen continuously (far
points) or after a gap (a return), and the ORB-SLAM3 place candidates among old keyframes
(score against the covisible minimum, excluded as connected, or whose group touches the
current one's). ``--analyse DIR`` only scores an existing run folder.

    .venv/bin/python benchmarks/bench_lemniscate_loops.py 'synthetic:lemniscate?laps=2' \
        --out /tmp/lemni/lc1 [--no-loop-closure] [--seed N]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["KeyframeProbe", "main", "score_run"]

log = logging.getLogger(__name__)


def score_run(out: Path) -> dict[str, Any]:
    """APE of keyframes.tum / frames.tum vs ground_truth.tum (and ins.tum), max |z error|."""
    from vslam.io import read_trajectory
    from vslam.metrics import ape

    gt = read_trajectory(out / "ground_truth.tum")
    kfs = read_trajectory(out / "keyframes.tum")
    odo = read_trajectory(out / "frames.tum")
    run = json.loads((out / "run.json").read_text())
    length = gt.path_length()
    res: dict[str, Any] = {"path_m": round(length, 3)}
    for name, est in (("kf", kfs), ("odom", odo)):
        r = ape(gt, est, align="se3")
        assert r.aligned_estimate is not None and r.reference is not None
        dz = r.aligned_estimate.positions[:, 2] - r.reference.positions[:, 2]
        res[f"ape_{name}_truth_m"] = round(float(r.stats.rmse), 5)
        res[f"ape_{name}_truth_pct"] = round(100 * float(r.stats.rmse) / length, 4)
        res[f"max_abs_z_{name}_m"] = round(float(np.abs(dz).max()), 4)
    if (out / "ins.tum").exists():
        ins = read_trajectory(out / "ins.tum")
        res["ape_kf_ins_m"] = round(float(ape(ins, kfs, align="se3").stats.rmse), 5)
        res["ape_odom_ins_m"] = round(float(ape(ins, odo, align="se3").stats.rmse), 5)
    for k in ("loops_closed", "reassociation_global_ba", "global_ba_merges", "keyframes",
              "keyframes_created", "fps", "lock_wait_ms_max", "backpressure_ms_max",
              "ape_kf_rmse", "ape_odom_rmse", "ape_kf_rmse_truth", "ape_odom_rmse_truth",
              "lost_frames", "maps", "wall_s", "reference"):
        res[k] = run.get(k)
    return res


class KeyframeProbe:
    """A keyframe hook (run under the map lock, before loop closing) recording covisibility
    with old keyframes, the origin of old points and ORB-SLAM3 place candidates."""

    def __init__(self, gt_T: np.ndarray, gt_s: np.ndarray, old_gap: float, gap_m: float) -> None:
        from vslam.slam.geometry import invert
        from vslam.slam.places.place_index import PlaceIndex
        from vslam.slam.places.vocabulary import Vocabulary

        self.gt_T = gt_T  # (N,4,4) truth camera poses, frame index aligned
        self.gt_s = gt_s  # (N,) truth path length at each frame
        self.T0inv = invert(gt_T[0])
        self.old_gap = old_gap
        self.gap_m = gap_m
        self.vocab = Vocabulary.default()
        self.index = PlaceIndex(self.vocab.n_words)
        self.kf_frame: dict[int, int] = {}
        self.at_creation: dict[int, dict[str, Any]] = {}
        self.records: list[dict[str, Any]] = []
        #: kf id -> what the real detector returned (loop-closing runs only)
        self.detected: dict[int, dict[str, Any]] = {}
        #: (frame, s, #old local kfs observing its matched points, #old added as neighbours,
        #: #local kfs) for frames whose local map holds old keyframes
        self.local_old: list[tuple[int, float, int, int, int]] = []
        self.links: list[dict[str, Any]] = []
        self._link_budget: dict[int, int] = {}

    # ---- called by the tracker wrapper right after a keyframe was created (tracking thread)
    def created(self, mp: Any, kf: Any) -> None:
        """Snapshot what tracking gave the new keyframe: covisible keyframes and its points."""
        self.kf_frame[kf.id] = kf.frame_index
        pts = kf.point_ids[kf.point_ids >= 0]
        self.at_creation[kf.id] = {
            "conn": set(mp.covis.get(kf.id, {})),
            "pts": set(pts.tolist()),
        }

    def local_map(self, mp: Any, frame: Any, local: list[int]) -> None:
        """Per frame: old keyframes in tracking's local map, split into observers of the
        frame's already matched points (K1) and covisibility/parent additions (K2)."""
        fi = frame.index
        old = [k for k in local if self._is_old(fi, k)]
        if not old:
            return
        pids = frame.point_ids[frame.point_ids >= 0]
        pids = pids[mp.alive[pids]]
        k1 = set(np.unique(mp.obs_kf[mp.rows_with_points(pids)]).tolist()) if pids.size else set()
        n1 = sum(1 for k in old if k in k1)
        sf = round(float(self.gt_s[fi]), 2)
        self.local_old.append((int(fi), sf, n1, len(old) - n1, len(local)))
        band = int(sf >= 40.0) + int(sf >= 61.4)
        if n1 and self._link_budget.get(band, 0) < 60:
            self._link_budget[band] = self._link_budget.get(band, 0) + 1
            self.links.append(self._link_points(mp, fi, pids, {k for k in old if k in k1}))

    def _link_points(self, mp: Any, fi: int, pids: np.ndarray, old: set[int]) -> dict[str, Any]:
        """The frame's matched points observed by old keyframes: how many, and the largest
        unseen stretch (m of truth path) between consecutive observers of each."""
        rows = mp.rows_with_points(pids)
        rows = rows[mp.obs_alive[rows]] if rows.size else rows
        okf, opt = mp.obs_kf[rows], mp.obs_pt[rows]
        link = np.unique(opt[np.isin(okf, np.fromiter(old, np.int64, len(old)))])
        sel = np.isin(opt, link)
        okf, opt = okf[sel], opt[sel]
        so = np.array([self.gt_s[self.kf_frame.get(int(k), fi)] for k in okf])
        order = np.lexsort((so, opt))
        okf, opt, so = okf[order], opt[order], so[order]
        gaps = []
        for q in link.tolist():
            m = opt == q
            g = np.diff(np.concatenate([so[m], [self.gt_s[fi]]]))
            gaps.append(float(g.max()) if g.size else 0.0)
        g = np.array(gaps) if gaps else np.zeros(0)
        return {"frame": int(fi), "s": round(float(self.gt_s[fi]), 2), "n_link": int(link.size),
                "n_continuous": int((g < 8.0).sum()),
                "max_gap_median": round(float(np.median(g)), 2) if g.size else None,
                "observers_median": float(np.median(np.bincount(
                    np.searchsorted(link, opt)))) if link.size else None,
                "depth_median": round(float(np.median(np.linalg.norm(
                    mp.pos[link] - (self.T0inv @ self.gt_T[fi])[:3, 3], axis=1))), 1)
                if link.size else None}

    def _is_old(self, kf_frame: int, other: int) -> bool:
        f = self.kf_frame.get(other)
        return f is not None and self.gt_s[kf_frame] - self.gt_s[f] >= self.old_gap

    def __call__(self, mp: Any, kf: Any) -> None:
        """Record one keyframe after local mapping (covisibility final for this keyframe)."""
        try:
            self._record(mp, kf)
        except Exception:  # a probe must never break the run
            log.exception("probe failed at keyframe %d", kf.id)

    def _record(self, mp: Any, kf: Any) -> None:
        from vslam.slam.geometry import invert

        fi = kf.frame_index
        self.kf_frame.setdefault(kf.id, fi)
        Tt = self.T0inv @ self.gt_T[fi]
        est = invert(kf.T_cw)
        err = est[:3, 3] - Tt[:3, 3]
        conn = set(mp.covis.get(kf.id, {}))
        old_conn = sorted(k for k in conn if self._is_old(fi, k))
        cre = self.at_creation.get(kf.id, {"conn": set(), "pts": set()})
        old_conn_cre = sorted(k for k in cre["conn"] if self._is_old(fi, k))
        # old points: first observed by an old keyframe
        pts = kf.point_ids[kf.point_ids >= 0]
        pts = pts[mp.alive[pts]]
        first = mp.first_kf[pts]
        old_pt = np.array([self._is_old(fi, int(k)) for k in first], dtype=bool)
        opts = pts[old_pt]
        from_tracking = int(sum(1 for p in opts.tolist() if p in cre["pts"]))
        # continuous vs gap: observer path lengths of each old point
        n_gap = 0
        if opts.size:
            n = mp.n_obs_rows
            mask = np.zeros(len(mp.alive), bool)
            mask[opts] = True
            rows = np.flatnonzero(mp.obs_alive[:n] & mask[mp.obs_pt[:n]])
            okf, opt = mp.obs_kf[rows], mp.obs_pt[rows]
            s = np.array([self.gt_s[self.kf_frame.get(int(k), fi)] for k in okf])
            order = np.lexsort((s, opt))
            opt, s = opt[order], s[order]
            jump = (opt[1:] == opt[:-1]) & (np.diff(s) >= self.gap_m)
            n_gap = int(np.unique(opt[1:][jump]).size)
        rec: dict[str, Any] = {
            "kf": kf.id, "frame": fi, "s": round(float(self.gt_s[fi]), 2),
            "xy": Tt[:2, 3].round(2).tolist(),
            "err": round(float(np.linalg.norm(err)), 4), "err_z": round(float(err[2]), 4),
            "n_conn": len(conn), "old_conn": len(old_conn),
            "old_conn_at_creation": len(old_conn_cre),
            "oldest_conn_s": (round(float(self.gt_s[self.kf_frame[min(old_conn)]]), 1)
                              if old_conn else None),
            "n_pts": int(pts.size), "old_pts": int(opts.size),
            "old_pts_from_tracking": from_tracking, "old_pts_gap": n_gap,
        }
        rec.update(self._candidates(mp, kf, conn, fi))
        self.records.append(rec)

    def _candidates(self, mp: Any, kf: Any, conn: set[int], fi: int) -> dict[str, Any]:
        """ORB-SLAM3 place-candidate stages restricted to old keyframes."""
        bow, _ = self.vocab.transform(kf.descriptors, 2)
        out: dict[str, Any] = {}
        if len(self.index):
            score, common = self.index.scores(bow)
            row_kf, alive = self.index.row_keyframes()
            in_map = alive & np.isin(row_kf, np.fromiter(mp.keyframes, np.int64, mp.n_keyframes))
            connected = conn | {kf.id}
            conn_rows = np.isin(row_kf, np.fromiter(connected, np.int64, len(connected)))
            nb = in_map & conn_rows & (row_kf != kf.id)
            min_score = float(score[nb].min()) if nb.any() else np.inf
            old = in_map & np.array([self._is_old(fi, int(k)) for k in row_kf], dtype=bool)
            out["old_in_index"] = int(old.sum())
            out["old_connected"] = int((old & conn_rows).sum())
            free = old & ~conn_rows & (common > 0)
            out["old_free"] = int(free.sum())
            out["min_score"] = round(min_score, 4) if np.isfinite(min_score) else None
            passing = free & (score >= min_score)
            out["old_pass_score"] = int(passing.sum())
            touch = 0
            for r in np.flatnonzero(passing):
                if connected.intersection(mp.covisible(int(row_kf[r]), 10)):
                    touch += 1
            out["old_pass_group_touches"] = touch
            # the detector's own filter: DBoW2's common-words ratio over all unconnected ones
            any_free = in_map & ~conn_rows & (common > 0)
            if any_free.any():
                max_common = int(common[any_free].max())
                surv = passing & (common >= 0.8 * max_common)
                keep = [int(r) for r in np.flatnonzero(surv)
                        if not connected.intersection(mp.covisible(int(row_kf[r]), 10))]
                out["old_survivors"] = len(keep)
                if keep:
                    here = (self.T0inv @ self.gt_T[fi])[:3, 3]
                    b = max(keep, key=lambda r: score[r])
                    kb = int(row_kf[b])
                    pb = (self.T0inv @ self.gt_T[self.kf_frame[kb]])[:3, 3]
                    out.update(best_surv=kb, best_surv_score=round(float(score[b]), 4),
                               best_surv_d=round(float(np.linalg.norm(pb - here)), 2))
            if old.any():
                here = (self.T0inv @ self.gt_T[fi])[:3, 3]
                oid = np.flatnonzero(old)
                d = np.array([np.linalg.norm(
                    (self.T0inv @ self.gt_T[self.kf_frame[int(row_kf[r])]])[:3, 3] - here)
                    for r in oid])
                r = int(oid[int(np.argmin(d))])
                k = int(row_kf[r])
                out.update(
                    near_old=k, near_old_d=round(float(d.min()), 2),
                    near_old_score=round(float(score[r]), 4), near_old_conn=bool(conn_rows[r]),
                    near_old_touch=bool(connected.intersection(mp.covisible(k, 10))),
                )
        self.index.add(kf.id, bow)
        return out


def _instrumented_run(args: argparse.Namespace) -> tuple[Any, KeyframeProbe]:
    import vslam.slam.frontend.tracking as trk
    import vslam.slam.run as runmod
    from vslam.io import open_sequence
    from vslam.slam.settings import Settings, apply_overrides

    with open_sequence(args.uri) as seq:
        gt = seq.ground_truth
    probe = KeyframeProbe(gt.matrices(), gt.cumulative_distance(), args.old_gap, args.gap)
    captured: list[Any] = []
    base = runmod.Slam

    class ProbedSlam(base):  # type: ignore[misc, valid-type]
        """Slam with the probe as a keyframe hook (before loop closing)."""

        def __init__(self, *a: Any, **kw: Any) -> None:
            kw["hooks"] = [probe]
            super().__init__(*a, **kw)
            captured.append(self)

    orig_create = trk.Tracker._create_keyframe

    def create(self: Any, frame: Any, fid: int) -> None:
        with self.map.lock:
            orig_create(self, frame, fid)
            probe.created(self.map, self.ref_kf)

    trk.Tracker._create_keyframe = create  # type: ignore[method-assign]
    orig_local = trk.Tracker._local_keyframes

    def local_keyframes(self: Any, frame: Any) -> tuple[list[int], Any]:
        local, ref = orig_local(self, frame)
        probe.local_map(self.map, frame, local)
        return local, ref

    trk.Tracker._local_keyframes = local_keyframes  # type: ignore[method-assign]
    import vslam.slam.places.loop_closing as lcm

    orig_detect = lcm.LoopCloser._detect

    def detect(self: Any, mp: Any, kf: Any, bow: Any) -> list[int]:
        cands = orig_detect(self, mp, kf, bow)
        groups = self.consistency.groups
        probe.detected[kf.id] = {
            "cands": list(map(int, cands)),
            "n_groups": len(groups),
            "max_consistency": max((c for _, c in groups), default=0),
        }
        return cands

    lcm.LoopCloser._detect = detect  # type: ignore[method-assign]
    runmod.Slam = ProbedSlam  # type: ignore[misc]
    overrides = list(args.set)
    if args.no_loop_closure:
        overrides.append("System.LoopClosing=0")
    settings = apply_overrides(Settings(), overrides)
    runmod.run_slam(args.uri, settings, args.out, progress=False, seed=args.seed)
    slam = captured[0]
    return slam, probe


def _print_windows(recs: list[dict[str, Any]], lap: float) -> None:
    """Print keyframes around each return to the figure-eight's centre (every half lap)."""
    print(f"\nkeyframes near each centre crossing (s = k * {lap / 2:.1f} m), +-8 m "
          "(oldC: covisible keyframes >= --old-gap m back; C/T: the nearest old keyframe is "
          "covisible / its group touches ours; surv/bestD: old candidates left after ORB-SLAM3's "
          "filters and the best one's distance; cands: what the detector returned):")
    hdr = ("kf", "s", "err", "err_z", "conn", "oldC", "oldC@cre", "oldPts", "fromTrk", "gapPts",
           "oldIdx", "oldFree", "minS", "pass", "touch", "nearOld", "d", "score", "C", "T",
           "surv", "bestD", "cons", "cands")
    print(" ".join(f"{h:>7}" for h in hdr))
    s_max = max(r["s"] for r in recs)
    k = 1
    while k * lap / 2 <= s_max + 1:
        c = k * lap / 2
        print(f"--- crossing at s = {c:.1f} m")
        for r in recs:
            if abs(r["s"] - c) <= 8:
                vals = (r["kf"], r["s"], r["err"], r["err_z"], r["n_conn"], r["old_conn"],
                        r["old_conn_at_creation"], r["old_pts"], r["old_pts_from_tracking"],
                        r["old_pts_gap"], r.get("old_in_index"), r.get("old_free"),
                        r.get("min_score"), r.get("old_pass_score"),
                        r.get("old_pass_group_touches"), r.get("near_old"),
                        r.get("near_old_d"), r.get("near_old_score"),
                        int(bool(r.get("near_old_conn"))), int(bool(r.get("near_old_touch"))),
                        r.get("old_survivors"), r.get("best_surv_d"), r.get("max_consistency"),
                        ",".join(map(str, r.get("cands", []))) or "-")
                print(" ".join(f"{v!s:>7}" for v in vals))
        k += 1


def main(argv: list[str] | None = None) -> int:
    """Run (or only score) one lemniscate run and print the figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("uri", nargs="?", default="synthetic:lemniscate?laps=2")
    p.add_argument("--out", default="/tmp/lemni/run")
    p.add_argument("--no-loop-closure", action="store_true")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--old-gap", type=float, default=20.0,
                   help="a keyframe is 'old' >= this many m of travel back (truth)")
    p.add_argument("--gap", type=float, default=8.0,
                   help="an old point re-observed after >= this many m unseen is a 'gap' point")
    p.add_argument("--lap", type=float, default=61.4, help="lap length (m) for the windows")
    p.add_argument("--analyse", default=None, metavar="DIR", help="only score DIR")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if args.analyse:
        print(json.dumps(score_run(Path(args.analyse)), indent=1))
        return 0
    out = Path(args.out)
    slam, probe = _instrumented_run(args)
    lc = slam.loop_closer
    extra = {
        "reassociations": [list(map(int, r)) for r in (lc.reassociations if lc else [])],
        "loop_events": [str(e) for e in (lc.events if lc else [])],
        "rejected": [[int(a), int(b), str(c)] for a, b, c in (lc.rejected if lc else [])],
    }
    for r in probe.records:
        r.update(probe.detected.get(r["kf"], {}))
    (out / "probe.json").write_text(json.dumps({"extra": extra, "records": probe.records,
                                                     "local_old": probe.local_old,
                                                     "links": probe.links}))
    print(json.dumps(score_run(out), indent=1))
    kf_s = {r["kf"]: r["s"] for r in probe.records}
    print(f"loop events: {extra['loop_events']}")
    print(f"verifications rejected: {len(extra['rejected'])}")
    for lo, hi in ((0, 25), (25, 36), (36, 56), (56, 67), (67, 87), (87, 98), (98, 118),
                   (118, 130)):
        rs = [r for r in extra["rejected"] if lo <= kf_s.get(r[0], -1) < hi]
        reasons: dict[str, int] = {}
        for _, _, why in rs:
            key = why.split(" ", 1)[1] if why[:1].isdigit() else why
            reasons[key] = reasons.get(key, 0) + 1
        print(f"  current kf at s in [{lo}, {hi}) m: {len(rs)} rejected {reasons}")
    for kid, oldest in extra["reassociations"]:
        print(f"re-association global BA at kf {kid} (s = {kf_s.get(kid)} m), oldest re-observed "
              f"kf {oldest} (s = {kf_s.get(oldest)} m)")
    lo = probe.local_old
    for a, b in ((25.0, 40.0), (40.0, 61.4), (61.4, 123.0)):
        sel = [x for x in lo if a <= x[1] < b]
        if sel:
            f0 = sel[0]
            print(f"s in [{a}, {b}) m: {len(sel)} frames with old keyframes in the local map; "
                  f"first at frame {f0[0]} (s = {f0[1]} m): {f0[2]} old observers of its matched "
                  f"points, {f0[3]} old added as covisible/parent neighbours, of {f0[4]}")
    for a, b in ((25.0, 40.0), (40.0, 61.4), (61.4, 123.0)):
        sel = [x for x in probe.links if a <= x["s"] < b][:3]
        for x in sel:
            print(f"  link at frame {x['frame']} (s = {x['s']} m): {x['n_link']} matched points "
                  f"seen by old keyframes, {x['n_continuous']} of them never unseen >= 8 m; "
                  f"median largest unseen stretch {x['max_gap_median']} m, median "
                  f"{x['observers_median']} observers, median distance {x['depth_median']} m")
    _print_windows(probe.records, args.lap)
    return 0


if __name__ == "__main__":
    sys.exit(main())
