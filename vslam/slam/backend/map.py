"""The map: keyframes, map points as arrays, an observation table and the covisibility graph.

Map points live in growable arrays indexed by their id (positions, descriptors, viewing
normals, scale-invariance distances, visible/found counters). Observations are three parallel
index arrays (keyframe id, point id, feature index) so a local bundle adjustment can take a
window of the map as arrays and write results back. Keyframes sharing ≥ 15 points are
connected, weighted by the count; each keyframe's spanning-tree parent is its strongest
neighbour at insertion, as in ORB-SLAM.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vslam.arrays import F64, I64
from vslam.slam.frontend.frame import Frame, Pyramid
from vslam.slam.geometry import invert

__all__ = ["COVIS_MIN_SHARED", "KeyFrame", "Map"]

log = logging.getLogger(__name__)

#: Keyframes sharing at least this many map points are connected in the covisibility graph.
COVIS_MIN_SHARED = 15

#: Columns of the observation table (one row per keyframe-point observation).
_OBS_COLUMNS = ("obs_kf", "obs_pt", "obs_feat", "obs_alive", "obs_w", "obs_oct")
#: Per-point arrays, indexed by point id.
_POINT_COLUMNS = ("pos", "desc", "normal_sum", "max_dist", "min_dist", "n_obs", "visible",
                  "found", "first_kf", "ref_kf", "alive")


@dataclass(eq=False)
class KeyFrame:
    """A keyframe: a frame's features frozen with a pose that local mapping may refine."""

    id: int
    frame_index: int
    timestamp: float
    T_cw: F64 = field(repr=False)
    xy: F64 = field(repr=False)
    octave: NDArray[np.int32] = field(repr=False)
    angle: NDArray[np.float32] = field(repr=False)
    descriptors: NDArray[np.uint8] = field(repr=False)
    u_right: F64 = field(repr=False)
    depth: F64 = field(repr=False)
    point_ids: I64 = field(repr=False)
    map_id: int = 0
    #: Culled (ORB-SLAM's bad flag): no longer in the map; its pose follows ``parent_kf``.
    bad: bool = False
    #: At culling: the spanning-tree parent and ``T_cp`` = this pose relative to it.
    parent_kf: KeyFrame | None = field(default=None, repr=False)
    T_cp: F64 | None = field(default=None, repr=False)
    #: (vocabulary, bag of words) once computed: local mapping's place index and loop
    #: closing share one transform (see ``Vocabulary.keyframe_bow``).
    bow_cache: tuple[object, object] | None = field(default=None, repr=False)

    @classmethod
    def from_frame(cls, kf_id: int, frame: Frame, map_id: int) -> KeyFrame:
        """Freeze a tracked frame (its pose must be set) as keyframe ``kf_id``."""
        if frame.T_cw is None:
            raise ValueError("a keyframe needs a pose")
        return cls(
            id=kf_id,
            frame_index=frame.index,
            timestamp=frame.timestamp,
            T_cw=frame.T_cw.copy(),
            xy=frame.xy,
            octave=frame.octave,
            angle=frame.angle,
            descriptors=frame.descriptors,
            u_right=frame.u_right,
            depth=frame.depth,
            point_ids=np.full(frame.n, -1, dtype=np.int64),
            map_id=map_id,
        )

    @property
    def T_wc(self) -> F64:  # noqa: N802 - ORB-SLAM's name for it
        """Camera pose in the world."""
        return invert(self.T_cw)

    def resolve(self) -> tuple[KeyFrame, F64]:
        """(first live keyframe up the parent chain, ``T_c_live``): ORB-SLAM's way of writing
        frames whose reference keyframe was culled (``T_cw = T_c_live · T_live_w``)."""
        kf: KeyFrame = self
        T = np.eye(4)
        while kf.bad and kf.parent_kf is not None and kf.T_cp is not None:
            T = T @ kf.T_cp
            kf = kf.parent_kf
        return kf, T

    def final_T_cw(self) -> F64:  # noqa: N802 - ORB-SLAM's name for it
        """This keyframe's pose now: its own, or through its parent chain when culled."""
        live, T = self.resolve()
        return T @ live.T_cw if live is not self else self.T_cw

    @property
    def center(self) -> F64:
        """Camera centre in the world."""
        return -self.T_cw[:3, :3].T @ self.T_cw[:3, 3]


class Map:
    """Keyframes, map points and their observations for one map (one origin)."""

    def __init__(
        self,
        pyramid: Pyramid,
        map_id: int = 0,
        capacity: int = 4096,
        lock: threading.RLock | None = None,
    ) -> None:
        self.pyramid = pyramid
        self.map_id = map_id
        #: Held by tracking for a frame and by local mapping for each structural update.
        self.lock = lock if lock is not None else threading.RLock()
        #: Keyframes culled from this map.
        self.n_culled_keyframes = 0
        self.keyframes: dict[int, KeyFrame] = {}
        self.covis: dict[int, dict[int, int]] = {}
        self.parent: dict[int, int] = {}
        self.root: int | None = None
        self._n = 0
        self.pos = np.zeros((capacity, 3))
        self.desc = np.zeros((capacity, 32), np.uint8)
        self.normal_sum = np.zeros((capacity, 3))
        self.max_dist = np.zeros(capacity)
        self.min_dist = np.zeros(capacity)
        self.n_obs = np.zeros(capacity, np.int64)
        self.visible = np.zeros(capacity, np.int64)
        self.found = np.zeros(capacity, np.int64)
        self.first_kf = np.zeros(capacity, np.int64)
        self.ref_kf = np.zeros(capacity, np.int64)
        self.alive = np.zeros(capacity, bool)
        self._obs_n = 0
        self.obs_kf = np.zeros(capacity * 4, np.int64)
        self.obs_pt = np.zeros(capacity * 4, np.int64)
        self.obs_feat = np.zeros(capacity * 4, np.int64)
        self.obs_alive = np.zeros(capacity * 4, bool)
        self.obs_w = np.zeros(capacity * 4, np.int64)
        self.obs_oct = np.zeros(capacity * 4, np.int64)

    # ----------------------------------------------------------------- sizes
    @property
    def n_points(self) -> int:
        """Number of live map points."""
        return int(self.alive[: self._n].sum())

    @property
    def n_keyframes(self) -> int:
        """Number of keyframes."""
        return len(self.keyframes)

    def point_ids(self) -> I64:
        """Ids of all live points."""
        return np.flatnonzero(self.alive[: self._n])

    def point_mask(self, pts: I64) -> NDArray[np.bool_]:
        """Boolean (n_allocated,) mask of point ids: an O(n) stand-in for ``np.isin``."""
        m = np.zeros(self._n, bool)
        m[np.asarray(pts, np.int64)] = True
        return m

    @property
    def n_point_slots(self) -> int:
        """Point ids allocated so far, live and dead: the used length of the per-point arrays."""
        return self._n

    @property
    def n_obs_rows(self) -> int:
        """Observation rows used so far, live and dead: the used length of the ``obs_*`` arrays
        (global BA and loop closing snapshot them)."""
        return self._obs_n

    def rows_with_points(self, pts: I64) -> I64:
        """Live observation rows of any of ``pts`` (tracking reads their keyframes)."""
        n = self._obs_n
        return np.flatnonzero(self.obs_alive[:n] & self.point_mask(pts)[self.obs_pt[:n]])

    def live_rows(self) -> I64:
        """Every live observation row, in table order (bundle-adjustment problems)."""
        return np.flatnonzero(self.obs_alive[: self._obs_n])

    def observations(self, pts: I64) -> tuple[I64, I64]:
        """(keyframe id, point id) of every live observation of any of ``pts``, in row order
        (loop closing's re-association reads who saw a point when)."""
        rows = self.rows_with_points(pts)
        return self.obs_kf[rows], self.obs_pt[rows]

    def observing_keyframes(self, pts: I64) -> list[int]:
        """Keyframes of this map observing any of ``pts``, the most shared first (ties by id):
        tracking's local keyframes and relocalisation candidates."""
        ks, cnt = np.unique(self.obs_kf[self.rows_with_points(pts)], return_counts=True)
        order = np.argsort(-cnt, kind="stable")
        return [int(k) for k in ks[order] if int(k) in self.keyframes]

    def parent_of(self, kf_id: int) -> int | None:
        """Spanning-tree parent of a keyframe (None for the root or an unknown id)."""
        return self.parent.get(kf_id)

    def spanning_tree(self) -> list[tuple[int, int]]:
        """(child, parent) edges of the spanning tree, in insertion order (essential graph)."""
        return list(self.parent.items())

    def covisibility_edges(self, min_weight: int = 0) -> list[tuple[int, int, int]]:
        """(a, b, shared points) of each covisibility edge once (a < b) of at least
        ``min_weight``, in the graph's order (the essential graph's strong edges)."""
        return [
            (a, b, w)
            for a, nbs in self.covis.items()
            for b, w in nbs.items()
            if b > a and w >= min_weight
        ]

    def columns(self) -> tuple[dict[str, NDArray[np.generic]], dict[str, NDArray[np.generic]]]:
        """(per-point, observation) arrays by name, their used parts only (views): what a map
        file stores of the point and observation tables."""
        pts = {name: getattr(self, name)[: self._n] for name in _POINT_COLUMNS}
        return pts, {name: getattr(self, name)[: self._obs_n] for name in _OBS_COLUMNS}

    def set_columns(
        self, points: dict[str, NDArray[np.generic]], obs: dict[str, NDArray[np.generic]]
    ) -> None:
        """Replace the point and observation tables by :meth:`columns`-shaped arrays (a loaded
        map file); keyframes, covisibility and the spanning tree are set separately."""
        for cols, names in ((points, _POINT_COLUMNS), (obs, _OBS_COLUMNS)):
            for name in names:
                setattr(self, name, np.array(cols[name], dtype=getattr(self, name).dtype))
        self._n = int(self.pos.shape[0])
        self._obs_n = int(self.obs_kf.shape[0])
        self._grow_points(self._n + 1)
        self._grow_obs(self._obs_n + 1)

    # ----------------------------------------------------------------- storage
    def _grow_points(self, need: int) -> None:
        cap = self.pos.shape[0]
        if need <= cap:
            return
        new = max(need, 2 * cap)
        for name in _POINT_COLUMNS:
            old = getattr(self, name)
            arr = np.zeros((new, *old.shape[1:]), old.dtype)
            arr[:cap] = old
            setattr(self, name, arr)

    def _grow_obs(self, need: int) -> None:
        cap = self.obs_kf.shape[0]
        if need <= cap:
            return
        new = max(need, 2 * cap)
        for name in _OBS_COLUMNS:
            old = getattr(self, name)
            arr = np.zeros(new, old.dtype)
            arr[:cap] = old
            setattr(self, name, arr)

    def _add_obs(self, kf: KeyFrame, feat: I64, pts: I64) -> None:
        k = feat.size
        self._grow_obs(self._obs_n + k)
        sl = slice(self._obs_n, self._obs_n + k)
        self.obs_kf[sl] = kf.id
        self.obs_pt[sl] = pts
        self.obs_feat[sl] = feat
        self.obs_alive[sl] = True
        # ORB-SLAM counts a stereo observation twice
        self.obs_w[sl] = np.where(kf.u_right[feat] >= 0, 2, 1)
        self.obs_oct[sl] = kf.octave[feat]
        np.add.at(self.n_obs, pts, self.obs_w[sl])
        self._obs_n += k
        kf.point_ids[feat] = pts
        centre = kf.center
        d = self.pos[pts] - centre
        dn = np.linalg.norm(d, axis=1, keepdims=True)
        np.add.at(self.normal_sum, pts, d / np.maximum(dn, 1e-9))

    # ----------------------------------------------------------------- keyframes and points
    def add_keyframe(self, kf: KeyFrame) -> None:
        """Insert a keyframe (its observations are added separately)."""
        self.keyframes[kf.id] = kf
        self.covis.setdefault(kf.id, {})
        if self.root is None:
            self.root = kf.id

    def create_points(self, kf: KeyFrame, feat: I64, xyz_w: F64) -> I64:
        """New map points at ``xyz_w`` observed by features ``feat`` of ``kf``; their ids."""
        k = feat.size
        if k == 0:
            return np.zeros(0, np.int64)
        self._grow_points(self._n + k)
        ids = np.arange(self._n, self._n + k, dtype=np.int64)
        self._n += k
        self.pos[ids] = xyz_w
        self.desc[ids] = kf.descriptors[feat]
        dist = np.linalg.norm(xyz_w - kf.center, axis=1)
        s = self.pyramid.scale_factors
        self.max_dist[ids] = dist * s[kf.octave[feat]]
        self.min_dist[ids] = self.max_dist[ids] / s[-1]
        self.n_obs[ids] = 0
        self.normal_sum[ids] = 0.0
        self.visible[ids] = 1
        self.found[ids] = 1
        self.first_kf[ids] = kf.id
        self.ref_kf[ids] = kf.id
        self.alive[ids] = True
        self._add_obs(kf, feat, ids)
        return ids

    def add_observations(self, kf: KeyFrame, feat: I64, pts: I64) -> None:
        """Record that features ``feat`` of ``kf`` observe existing live points ``pts``."""
        ok = self.alive[pts] & (kf.point_ids[feat] < 0)
        feat, pts = feat[ok], pts[ok]
        # a point observed twice by one keyframe keeps its first observation
        _, first = np.unique(pts, return_index=True)
        feat, pts = feat[first], pts[first]
        if feat.size:
            self._add_obs(kf, feat, pts)
            self.desc[pts] = kf.descriptors[feat]

    def erase_points(self, pts: I64) -> None:
        """Remove points from the map and from every keyframe observing them."""
        pts = np.asarray(pts, np.int64)
        if pts.size == 0:
            return
        self.alive[pts] = False
        rows = self.rows_with_points(pts)
        for kid in np.unique(self.obs_kf[rows]):
            kf = self.keyframes.get(int(kid))
            if kf is not None:
                r = rows[self.obs_kf[rows] == kid]
                kf.point_ids[self.obs_feat[r]] = -1
        self.obs_alive[rows] = False

    def erase_observations(self, rows: I64) -> None:
        """Drop observation rows (e.g. bundle-adjustment outliers); orphaned points die."""
        rows = np.asarray(rows, np.int64)
        rows = rows[self.obs_alive[rows]]
        if rows.size == 0:
            return
        self.obs_alive[rows] = False
        for kid in np.unique(self.obs_kf[rows]):
            kf = self.keyframes.get(int(kid))
            if kf is not None:
                r = rows[self.obs_kf[rows] == kid]
                kf.point_ids[self.obs_feat[r]] = -1
        pts = self.obs_pt[rows]
        np.subtract.at(self.n_obs, pts, self.obs_w[rows])
        dead = np.unique(pts[self.n_obs[pts] <= 0])
        if dead.size:
            self.erase_points(dead)

    def replace_point(self, old: int, new: int) -> None:
        """Fuse point ``old`` into ``new`` (loop fusion): its observations move to ``new``
        except in keyframes already observing ``new``; ``old`` dies."""
        if old == new or not (self.alive[old] and self.alive[new]):
            return
        n = self._obs_n
        rows = np.flatnonzero(self.obs_alive[:n] & (self.obs_pt[:n] == old))
        have = set(self.obs_kf[:n][self.obs_alive[:n] & (self.obs_pt[:n] == new)].tolist())
        move = np.array([int(self.obs_kf[r]) not in have for r in rows], dtype=bool)
        keep_rows, drop_rows = rows[move], rows[~move]
        for r in keep_rows.tolist():
            kf = self.keyframes.get(int(self.obs_kf[r]))
            if kf is not None:
                kf.point_ids[self.obs_feat[r]] = new
        self.obs_pt[keep_rows] = new
        self.n_obs[new] += int(self.obs_w[keep_rows].sum())
        self.normal_sum[new] += self.normal_sum[old]
        self.visible[new] += self.visible[old]
        self.found[new] += self.found[old]
        for r in drop_rows.tolist():
            kf = self.keyframes.get(int(self.obs_kf[r]))
            if kf is not None:
                kf.point_ids[self.obs_feat[r]] = -1
        self.obs_alive[drop_rows] = False
        self.alive[old] = False

    def replace_points(self, old: I64, new: I64) -> int:
        """Vectorised :meth:`replace_point` for many pairs (duplicate fusion): each ``old[i]``
        dies and its observations move to ``new[i]`` except where a keyframe already observes
        ``new[i]``. Pairs with a dead or repeated point are skipped; returns #fused."""
        old = np.asarray(old, np.int64)
        new = np.asarray(new, np.int64)
        ok = (old != new) & self.alive[old] & self.alive[new]
        old, new = old[ok], new[ok]
        # one target per old point, and no point both fused away and fused into
        _, first = np.unique(old, return_index=True)
        old, new = old[first], new[first]
        keep = ~np.isin(new, old)
        old, new = old[keep], new[keep]
        if old.size == 0:
            return 0
        n = self._obs_n
        target = np.full(self._n, -1, np.int64)
        target[old] = new
        live = np.flatnonzero(self.obs_alive[:n])
        rows = live[target[self.obs_pt[live]] >= 0]
        dest = target[self.obs_pt[rows]]
        big = np.int64(self._n + 1)
        have = live[self.point_mask(new)[self.obs_pt[live]]]
        have_key = self.obs_kf[have] * big + self.obs_pt[have]
        key = self.obs_kf[rows] * big + dest
        move = ~np.isin(key, have_key)
        # two old points of one keyframe fused into the same point: the first keeps it
        _, uniq = np.unique(key, return_index=True)
        first_of_key = np.zeros(rows.size, bool)
        first_of_key[uniq] = True
        move &= first_of_key
        mv, drop = rows[move], rows[~move]
        self.obs_pt[mv] = dest[move]
        np.add.at(self.n_obs, dest[move], self.obs_w[mv])
        for r_set, pid in ((mv, dest[move]), (drop, np.full(drop.size, -1, np.int64))):
            kfs = self.obs_kf[r_set]
            for kid in np.unique(kfs).tolist():
                kf = self.keyframes.get(int(kid))
                if kf is not None:
                    sel = kfs == kid
                    kf.point_ids[self.obs_feat[r_set[sel]]] = pid[sel]
        self.obs_alive[drop] = False
        np.add.at(self.normal_sum, new, self.normal_sum[old])
        np.add.at(self.visible, new, self.visible[old])
        np.add.at(self.found, new, self.found[old])
        self.alive[old] = False
        self.n_obs[old] = 0
        return int(old.size)

    def erase_keyframe(self, kf_id: int) -> bool:
        """Cull a keyframe (ORB-SLAM's SetBadFlag): drop its observations, re-parent its
        spanning-tree children and remember its pose relative to its parent. Never the root."""
        kf = self.keyframes.get(kf_id)
        if kf is None or kf_id == self.root:
            return False
        par_id = self.parent.get(kf_id)
        if par_id is None or par_id not in self.keyframes:
            nb = [k for k in self.covisible(kf_id) if k != kf_id]
            if not nb:
                return False
            par_id = nb[0]
        parent = self.keyframes[par_id]
        # children pick their strongest neighbour among the parent and re-parented siblings
        children = sorted(c for c, p in self.parent.items() if p == kf_id)
        cands = {par_id}
        for c in children:
            w = self.covis.get(c, {})
            best = max((k for k in cands if k in w), key=lambda k: w[k], default=par_id)
            self.parent[c] = best
            cands.add(c)
        kf.T_cp = kf.T_cw @ invert(parent.T_cw)
        kf.parent_kf = parent
        # observations: drop them; points referenced by this keyframe get another reference
        n = self._obs_n
        rows = np.flatnonzero(self.obs_alive[:n] & (self.obs_kf[:n] == kf_id))
        pts = self.obs_pt[rows]
        self.erase_observations(rows)
        kf.point_ids[:] = -1
        orphan = pts[self.alive[pts] & (self.ref_kf[pts] == kf_id)]
        if orphan.size:
            r = self.rows_with_points(orphan)
            p_u, first = np.unique(self.obs_pt[r], return_index=True)
            self.ref_kf[p_u] = self.obs_kf[r[first]]
        for other in self.covis.pop(kf_id, {}):
            self.covis.get(other, {}).pop(kf_id, None)
        self.parent.pop(kf_id, None)
        del self.keyframes[kf_id]
        kf.bad = True
        self.n_culled_keyframes += 1
        return True

    def redundant_fraction(self, kf_id: int, th_depth: float, min_obs: int = 3) -> float:
        """Fraction of ``kf_id``'s close points (stereo depth ≤ ``th_depth``) that at least
        ``min_obs`` other keyframes observe at the same or a finer scale (octave ≤ own + 1,
        as ORB-SLAM's keyframe culling). 0 for a keyframe without close points."""
        kf = self.keyframes[kf_id]
        f = np.flatnonzero(kf.point_ids >= 0)
        f = f[self.alive[kf.point_ids[f]] & (kf.depth[f] > 0) & (kf.depth[f] <= th_depth)]
        if f.size == 0:
            return 0.0
        pts = kf.point_ids[f]
        own_oct = np.full(self._n, -1, np.int64)
        own_oct[pts] = kf.octave[f]
        rows = self.rows_with_points(pts)
        rows = rows[self.obs_kf[rows] != kf_id]
        rp = self.obs_pt[rows]
        fine = self.obs_oct[rows] <= own_oct[rp] + 1
        cnt = np.bincount(rp[fine], minlength=self._n)
        # ORB-SLAM only counts points with more than min_obs observation units
        redundant = (cnt[pts] >= min_obs) & (self.n_obs[pts] > min_obs)
        return float(redundant.sum()) / float(pts.size)

    def compact_observations(self, min_dead_fraction: float = 0.5) -> bool:
        """Drop dead observation rows when they are at least this fraction of the table
        (row numbers change: only when no bundle-adjustment problem is outstanding)."""
        n = self._obs_n
        if n < 4096:
            return False
        live = self.obs_alive[:n]
        n_live = int(live.sum())
        if n - n_live < min_dead_fraction * n:
            return False
        cap = max(4096, 2 * n_live)
        for name in _OBS_COLUMNS:
            arr = getattr(self, name)
            out = np.zeros(cap, arr.dtype)
            out[:n_live] = arr[:n][live]
            setattr(self, name, out)
        self._obs_n = n_live
        return True

    def increase_visible(self, pts: I64) -> None:
        """Points predicted to be in view of a tracked frame."""
        np.add.at(self.visible, pts, 1)

    def increase_found(self, pts: I64) -> None:
        """Points actually matched in a tracked frame."""
        np.add.at(self.found, pts, 1)

    def normals(self, pts: I64) -> F64:
        """Unit mean viewing directions of points."""
        n = self.normal_sum[pts]
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)

    def predict_level(self, pts: I64, dist: F64) -> I64:
        """ORB-SLAM's predicted pyramid level of points seen at distance ``dist``."""
        ratio = self.max_dist[pts] / np.maximum(dist, 1e-9)
        lvl = np.ceil(np.log(np.maximum(ratio, 1e-9)) / self.pyramid.log_scale)
        return np.clip(lvl, 0, self.pyramid.n_levels - 1).astype(np.int64)

    # ----------------------------------------------------------------- covisibility
    def shared_counts(self, kf_id: int) -> dict[int, int]:
        """How many live points ``kf_id`` shares with each other keyframe."""
        kf = self.keyframes[kf_id]
        pts = kf.point_ids[kf.point_ids >= 0]
        n = self._obs_n
        if pts.size == 0 or n == 0:
            return {}
        sel = self.obs_alive[:n] & self.point_mask(pts)[self.obs_pt[:n]]
        sel &= self.obs_kf[:n] != kf_id
        ks, cnt = np.unique(self.obs_kf[:n][sel], return_counts=True)
        return {int(k): int(c) for k, c in zip(ks, cnt, strict=True) if int(k) in self.keyframes}

    def update_connections(self, kf_id: int) -> None:
        """Re-weight ``kf_id``'s covisibility edges (≥ 15 shared points, else its best one)
        and, for a new keyframe, set its spanning-tree parent to the strongest neighbour."""
        counts = self.shared_counts(kf_id)
        old = self.covis.get(kf_id, {})
        for other in old:
            self.covis.get(other, {}).pop(kf_id, None)
        edges = {k: c for k, c in counts.items() if c >= COVIS_MIN_SHARED}
        if not edges and counts:
            best = max(counts, key=counts.__getitem__)
            edges = {best: counts[best]}
        self.covis[kf_id] = edges
        for other, w in edges.items():
            self.covis.setdefault(other, {})[kf_id] = w
        if kf_id not in self.parent and edges and kf_id != self.root:
            self.parent[kf_id] = max(edges, key=edges.__getitem__)

    def covisible(self, kf_id: int, n: int | None = None, min_weight: int = 0) -> list[int]:
        """Neighbours of ``kf_id`` by decreasing weight (the best ``n``)."""
        nb = [(w, k) for k, w in self.covis.get(kf_id, {}).items() if w >= min_weight]
        nb.sort(reverse=True)
        ids = [k for _, k in nb]
        return ids if n is None else ids[:n]

    # ----------------------------------------------------------------- culling
    def cull_recent_points(self, current_kf: int) -> int:
        """ORB-SLAM's recent-point culling: found/visible < 0.25, or after two keyframes seen
        with ≤ 3 observation units (i.e. by one stereo keyframe only). Returns #culled."""
        n = self._n
        ids = np.arange(n)
        alive = self.alive[:n]
        kf_age = current_kf - self.first_kf[:n]
        recent = alive & (kf_age <= 3)
        found_ratio = self.found[:n] / np.maximum(self.visible[:n], 1)
        bad = recent & ((found_ratio < 0.25) | ((kf_age >= 2) & (self.n_obs[:n] <= 3)))
        bad_ids = ids[bad]
        self.erase_points(bad_ids)
        return int(bad_ids.size)
