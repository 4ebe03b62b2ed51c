"""Saving and loading an Atlas (one or more :class:`Map`) as one map file: a versioned ``.npz``
of flat arrays and a JSON header, no pickle (layout and checks: :mod:`.map_format`).

:func:`save_map` writes maps, their keyframes (features, pose, bag of words), points,
observations, covisibility graph and spanning tree with :class:`MapMeta` (camera, settings
hash, vocabulary, active map, the place index's order); :func:`load_map` reads them back equal
to the bit, after checking the file and what the caller expects (camera, settings,
vocabulary). Culled keyframes are not part of a map (as in ORB-SLAM3's saved atlas); only
their count is kept.
"""

from __future__ import annotations

import io
import json
import logging
import os
import secrets
import threading
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vslam.camera import StereoCamera
from vslam.errors import InputFileError, VslamError
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.backend.map_format import (
    FEATURES,
    FORMAT,
    SPEC,
    VERSION,
    Arr,
    MapFileError,
    MapFileReader,
    check_arrays,
    check_expected,
    vocabulary_id,
)
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.settings import Settings, settings_hash

if TYPE_CHECKING:
    from vslam.slam.backend.keyframe_db import KeyframeDatabase
    from vslam.slam.places.vocabulary import Vocabulary

__all__ = [
    "FORMAT",
    "VERSION",
    "MapFileError",
    "MapMeta",
    "index_keyframes",
    "load_map",
    "place_order",
    "save_map",
    "vocabulary_id",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MapMeta:
    """What a map file says about its maps: the camera and settings they were built with, the
    vocabulary their bags of words use, the active map and the place index's row order."""

    camera: StereoCamera
    settings_hash: str
    active_map: int = 0
    #: :func:`vocabulary_id` of the vocabulary the stored bags of words come from (None: none).
    vocabulary: str | None = None
    #: Keyframe ids in the place index's row order (:func:`place_order`).
    place_order: tuple[int, ...] = ()
    #: Free JSON-serialisable notes (e.g. the sequence the map was built on).
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def of(
        cls,
        camera: StereoCamera,
        settings: Settings,
        database: KeyframeDatabase | None = None,
        active_map: int = 0,
        extra: Mapping[str, Any] | None = None,
    ) -> MapMeta:
        """The meta of maps built with ``camera`` and ``settings`` and indexed in ``database``
        (its vocabulary and row order; None: no place index)."""
        return cls(
            camera,
            settings_hash(settings),
            active_map,
            None if database is None else vocabulary_id(database.vocab),
            () if database is None else place_order(database),
            dict(extra or {}),
        )


def place_order(database: KeyframeDatabase) -> tuple[int, ...]:
    """The keyframe ids a keyframe database indexes, in its row order (for :class:`MapMeta`)."""
    row_kf, alive = database.index.row_keyframes()
    return tuple(int(k) for k in row_kf[alive])


def index_keyframes(database: KeyframeDatabase, maps: Sequence[Map], order: Iterable[int]) -> int:
    """Add the keyframes ``order`` names (ids of ``maps``) to ``database`` in that order, with
    their stored bags of words where loaded; returns how many were added."""
    by_id = {k: kf for mp in maps for k, kf in mp.keyframes.items()}
    n = 0
    for k in order:
        kf = by_id.get(int(k))
        if kf is not None:
            database.add(kf)
            n += 1
    return n


# ----------------------------------------------------------------------------- saving
def _offsets(counts: list[int]) -> Arr:
    """Offset array (n+1,) of consecutive groups of ``counts`` entries."""
    return np.concatenate([[0], np.cumsum(np.asarray(counts, np.int64))]).astype(np.int64)


def _keyframe_arrays(kfs: list[KeyFrame], vocab: Vocabulary | None) -> dict[str, Arr]:
    """The ``kf_*``, ``ft_*`` and ``bow_*`` arrays of the keyframes, in order."""
    out: dict[str, Arr] = {
        "kf_id": np.array([k.id for k in kfs], np.int64),
        "kf_frame_index": np.array([k.frame_index for k in kfs], np.int64),
        "kf_timestamp": np.array([k.timestamp for k in kfs], np.float64),
        "kf_T_cw": np.array([k.T_cw for k in kfs], np.float64).reshape(-1, 4, 4),
    }
    out["kf_feat_off"] = _offsets([k.xy.shape[0] for k in kfs])
    for attr, name in FEATURES.items():
        dt, tail, _ = SPEC[name]
        parts = [np.asarray(getattr(k, attr)).reshape(-1, *tail) for k in kfs]
        out[name] = np.concatenate(parts).astype(dt) if parts else np.zeros((0, *tail), dt)
    bows = [vocab.keyframe_bow(k) if vocab is not None else None for k in kfs]
    out["kf_has_bow"] = np.array([b is not None for b in bows], bool)
    words = [b.words for b in bows if b is not None]
    weights = [b.weights for b in bows if b is not None]
    out["kf_bow_off"] = _offsets([0 if b is None else len(b.words) for b in bows])
    out["bow_word"] = np.concatenate(words).astype(np.int32) if words else np.zeros(0, np.int32)
    out["bow_weight"] = np.concatenate(weights).astype(np.float64) if weights else np.zeros(0)
    return out


def _graph_arrays(mp: Map) -> dict[str, list[int]]:
    """One map's covisibility graph (keys in graph order, directed entries) and spanning tree
    (edges in insertion order) as flat int lists."""
    cov = [(a, b, w) for a, nbs in mp.covis.items() for b, w in nbs.items()]
    tree = list(mp.parent.items())
    return {
        "cov_key": list(mp.covis),
        "cov_a": [c[0] for c in cov],
        "cov_b": [c[1] for c in cov],
        "cov_w": [c[2] for c in cov],
        "par_child": [c for c, _ in tree],
        "par_parent": [p for _, p in tree],
    }


def _atlas_arrays(maps: Sequence[Map], vocab: Vocabulary | None) -> dict[str, Arr]:
    """Every array of the file for ``maps`` (at least one, in order), as :data:`SPEC` says."""
    kfs = [kf for mp in maps for kf in mp.keyframes.values()]
    out = _keyframe_arrays(kfs, vocab)
    graphs = [_graph_arrays(mp) for mp in maps]
    for name in graphs[0]:
        out[name] = np.array([v for g in graphs for v in g[name]], np.int64)
    cols = [mp.columns() for mp in maps]
    for group, i in (("pt", 0), ("obs", 1)):
        for col in cols[0][i]:
            name = col if group == "obs" else f"pt_{col}"
            dt, tail, _ = SPEC[name]
            out[name] = np.concatenate([c[i][col] for c in cols]).astype(dt).reshape(-1, *tail)
    out["map_id"] = np.array([mp.map_id for mp in maps], np.int64)
    out["map_root"] = np.array([-1 if mp.root is None else mp.root for mp in maps], np.int64)
    out["map_culled"] = np.array([mp.n_culled_keyframes for mp in maps], np.int64)
    out["map_kf_off"] = _offsets([mp.n_keyframes for mp in maps])
    out["map_pt_off"] = _offsets([mp.n_point_slots for mp in maps])
    out["map_obs_off"] = _offsets([mp.n_obs_rows for mp in maps])
    out["map_ckey_off"] = _offsets([len(g["cov_key"]) for g in graphs])
    out["map_cov_off"] = _offsets([len(g["cov_a"]) for g in graphs])
    out["map_par_off"] = _offsets([len(g["par_child"]) for g in graphs])
    return out


def _shared_pyramid(maps: Sequence[Map], path: Path) -> Pyramid:
    """The scale pyramid all ``maps`` share (MapFileError when they differ or none is given)."""
    if not maps:
        raise MapFileError(f"{path}: maps: at least one map to save, got none")
    pyr = maps[0].pyramid
    for mp in maps[1:]:
        if (mp.pyramid.scale_factor, mp.pyramid.n_levels) != (pyr.scale_factor, pyr.n_levels):
            raise MapFileError(f"{path}: maps: one scale pyramid, map {mp.map_id} has another")
    return pyr


def _header(maps: Sequence[Map], pyr: Pyramid, meta: MapMeta, vocab: Vocabulary | None,
            arrays: dict[str, Arr]) -> dict[str, Any]:
    """The JSON header: identity, camera, settings, vocabulary, maps and array counts."""
    counts = {
        "maps": len(maps),
        **{g: int(arrays[name].shape[0]) for g, name in (
            ("keyframes", "kf_id"), ("features", "ft_xy"), ("bow", "bow_word"),
            ("points", "pt_pos"), ("obs", "obs_kf"), ("covis_keys", "cov_key"),
            ("covis", "cov_a"), ("parents", "par_child"))},
    }
    return {
        "format": FORMAT,
        "version": VERSION,
        "camera": {f.name: getattr(meta.camera, f.name) for f in fields(meta.camera)},
        "pyramid": {"scale_factor": float(pyr.scale_factor), "n_levels": int(pyr.n_levels)},
        "settings_hash": meta.settings_hash,
        "vocabulary": None if meta.vocabulary is None else {
            "id": meta.vocabulary, "n_words": None if vocab is None else vocab.n_words},
        "active_map": int(meta.active_map),
        "maps": [{"id": mp.map_id, "n_keyframes": mp.n_keyframes, "n_points": mp.n_points}
                 for mp in maps],
        "place_order": [int(k) for k in meta.place_order],
        "counts": counts,
        "extra": dict(meta.extra),
    }


def _write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` via a temp file next to ``path`` and a rename: never a half-written map."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def save_map(
    path: str | os.PathLike[str],
    maps: Sequence[Map],
    meta: MapMeta,
    vocabulary: Vocabulary | None = None,
) -> int:
    """Write ``maps`` (the Atlas) and ``meta`` to one map file; returns its size in bytes.

    With ``vocabulary`` each keyframe's bag of words is stored too (``meta.vocabulary`` is
    then its :func:`vocabulary_id`); call under the map lock (nothing may change meanwhile)."""
    p = Path(path)
    if p.is_dir():
        raise MapFileError(f"{p}: is a folder, expected a map file path to write")
    if vocabulary is not None and meta.vocabulary != vocabulary_id(vocabulary):
        raise MapFileError(f"{p}: vocabulary: meta names {meta.vocabulary}, "
                           f"the vocabulary given is {vocabulary_id(vocabulary)}")
    if meta.active_map not in [mp.map_id for mp in maps]:
        raise MapFileError(f"{p}: active_map: {meta.active_map} is not one of the maps")
    pyr = _shared_pyramid(maps, p)
    arrays = _atlas_arrays(maps, vocabulary)
    header = json.dumps(_header(maps, pyr, meta, vocabulary, arrays), sort_keys=True).encode()
    buf = io.BytesIO()
    np.savez_compressed(buf, header=np.frombuffer(header, np.uint8), **arrays)
    data = buf.getvalue()
    _write_bytes_atomic(p, data)
    log.info("%s: saved %d maps, %d keyframes, %d bytes", p, len(maps), len(arrays["kf_id"]),
             len(data))
    return len(data)


def _keyframe(a: dict[str, Arr], i: int, map_id: int, vocab: Vocabulary | None) -> KeyFrame:
    """Keyframe row ``i`` with its features (copies) and, given the vocabulary, its BoW."""
    f0, f1 = a["kf_feat_off"][i], a["kf_feat_off"][i + 1]
    feats = {attr: a[name][f0:f1].copy() for attr, name in FEATURES.items()}
    kf = KeyFrame(
        id=int(a["kf_id"][i]),
        frame_index=int(a["kf_frame_index"][i]),
        timestamp=float(a["kf_timestamp"][i]),
        T_cw=a["kf_T_cw"][i].copy(),
        map_id=map_id,
        **feats,
    )
    if vocab is not None and a["kf_has_bow"][i]:
        from vslam.slam.places.vocabulary import BowVector

        b0, b1 = a["kf_bow_off"][i], a["kf_bow_off"][i + 1]
        kf.bow_cache = (vocab, BowVector(a["bow_word"][b0:b1].copy(),
                                         a["bow_weight"][b0:b1].copy()))
    return kf


def _build_map(a: dict[str, Arr], m: int, pyramid: Pyramid, lock: threading.RLock,
               vocab: Vocabulary | None) -> Map:
    """Map ``m`` of the file: keyframes, point and observation tables, graph and tree."""
    def sl(off: str) -> slice:
        return slice(int(a[off][m]), int(a[off][m + 1]))

    mp = Map(pyramid, map_id=int(a["map_id"][m]), capacity=1, lock=lock)
    kfs = (_keyframe(a, i, mp.map_id, vocab) for i in range(a["map_kf_off"][m],
                                                              a["map_kf_off"][m + 1]))
    mp.keyframes = {kf.id: kf for kf in kfs}
    points, obs = mp.columns()
    pt, ob = sl("map_pt_off"), sl("map_obs_off")
    mp.set_columns({c: a[f"pt_{c}"][pt] for c in points}, {c: a[c][ob] for c in obs})
    mp.covis = {int(k): {} for k in a["cov_key"][sl("map_ckey_off")]}
    cov = sl("map_cov_off")
    for x, y, w in zip(*(a[n][cov].tolist() for n in ("cov_a", "cov_b", "cov_w")), strict=True):
        mp.covis.setdefault(x, {})[y] = w
    par = sl("map_par_off")
    mp.parent = dict(zip(a["par_child"][par].tolist(), a["par_parent"][par].tolist(),
                         strict=True))
    root = int(a["map_root"][m])
    mp.root = None if root < 0 else root
    mp.n_culled_keyframes = int(a["map_culled"][m])
    return mp


def load_map(
    path: str | os.PathLike[str],
    *,
    expect_camera: StereoCamera | None = None,
    expect_settings_hash: str | None = None,
    vocabulary: Vocabulary | None = None,
    lock: threading.RLock | None = None,
) -> tuple[list[Map], MapMeta]:
    """Read a map file written by :func:`save_map`: (maps in file order, meta).

    Everything is checked; a file that is not a vslam map, another version, truncated or
    inconsistent, or built for another camera (``expect_camera``), settings
    (``expect_settings_hash``) or ``vocabulary`` raises :class:`MapFileError` naming the file
    and the field. With ``vocabulary`` the stored bags of words are attached to the keyframes
    (no recomputation when they are indexed). All maps share ``lock`` (a new one if None)."""
    p = Path(path)
    if not p.is_file():
        raise InputFileError(f"{p}: map file not found (expected a vslam map file)")
    r = MapFileReader(p)
    try:
        cam, pyr = r.camera(), r.pyramid()
        check_expected(r, cam, expect_camera, expect_settings_hash, vocabulary)
        a = {name: r.array(name) for name in SPEC}
    finally:
        r.close()
    check_arrays(r, a)
    shared = lock if lock is not None else threading.RLock()
    try:
        maps = [_build_map(a, m, pyr, shared, vocabulary) for m in range(a["map_id"].size)]
    except VslamError as err:  # a BoW vector out of order
        raise r.error("bow_word", f"sorted unique word ids per keyframe ({err})") from err
    head = r.header
    voc = head["vocabulary"]
    meta = MapMeta(
        camera=cam,
        settings_hash=str(head["settings_hash"]),
        active_map=int(head["active_map"]),
        vocabulary=None if voc is None else str(voc.get("id")),
        place_order=tuple(head["place_order"]),
        extra=dict(head["extra"]),
    )
    log.info("%s: loaded %d maps, %d keyframes", p, len(maps), a["kf_id"].size)
    return maps, meta
