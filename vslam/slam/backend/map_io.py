"""The map file: an Atlas (one or more :class:`Map`) saved to one versioned ``.npz``, no pickle.

Layout (format ``vslam-map``, version 1; ``README.md`` "Map files" has the user's view):

* ``header``: UTF-8 JSON as a uint8 array — ``format``, ``version``, ``camera`` (fx, fy, cx,
  cy, baseline, width, height), ``pyramid`` (scale_factor, n_levels), ``settings_hash``
  (:func:`vslam.slam.settings.settings_hash`), ``vocabulary`` (:func:`vocabulary_id`, n_words,
  or null), ``active_map``, ``maps`` (id, root, culled keyframes of each), ``place_order`` (the
  place index's keyframes in row order), ``counts`` (the length of every array group) and
  ``extra`` (free JSON, e.g. the sequence the map was built on).
* flat arrays, one group per concept, ragged lists as offset arrays (``*_off``, length n+1):
  maps (``map_*``, offsets into keyframes, points, observations, covisibility, spanning tree),
  keyframes (``kf_*``: id, frame index, timestamp, ``T_cw``, offsets into features and BoW
  entries), features (``ft_*``: xy, octave, angle, descriptor, u_right, depth, point id),
  bag-of-words entries (``bow_*``), map points (``pt_*``, every allocated id, dead ones
  included, so keyframes' point ids stay valid), observations (``obs_*``, every row),
  covisibility (``cov_key`` in graph order, ``cov_a``/``cov_b``/``cov_w`` directed entries)
  and the spanning tree (``par_child``/``par_parent`` in insertion order).

Culled keyframes are not part of a map (as in ORB-SLAM3's saved atlas); only their count is
kept. :func:`load_map` checks everything it reads and refuses a file that is not a vslam map,
of another version, truncated, self-contradictory, or built for another camera, settings or
vocabulary with :class:`MapFileError` naming the file and the field.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import secrets
import threading
import zipfile
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.errors import FormatError, InputFileError, VslamError
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Pyramid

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

#: The header's ``format`` value and the version this module writes and reads.
FORMAT = "vslam-map"
VERSION = 1

Arr = NDArray[Any]

#: Every array of the file: name -> (dtype, trailing shape, the ``counts`` entry giving its
#: length; ``+1`` marks an offset array of that many entries plus one).
_SPEC: dict[str, tuple[str, tuple[int, ...], str]] = {
    "map_id": ("i8", (), "maps"),
    "map_root": ("i8", (), "maps"),
    "map_culled": ("i8", (), "maps"),
    **{f"map_{g}_off": ("i8", (), "maps+1") for g in ("kf", "pt", "obs", "ckey", "cov", "par")},
    "kf_id": ("i8", (), "keyframes"),
    "kf_frame_index": ("i8", (), "keyframes"),
    "kf_timestamp": ("f8", (), "keyframes"),
    "kf_T_cw": ("f8", (4, 4), "keyframes"),
    "kf_has_bow": ("?", (), "keyframes"),
    "kf_feat_off": ("i8", (), "keyframes+1"),
    "kf_bow_off": ("i8", (), "keyframes+1"),
    "ft_xy": ("f8", (2,), "features"),
    "ft_octave": ("i4", (), "features"),
    "ft_angle": ("f4", (), "features"),
    "ft_desc": ("u1", (32,), "features"),
    "ft_u_right": ("f8", (), "features"),
    "ft_depth": ("f8", (), "features"),
    "ft_point": ("i8", (), "features"),
    "bow_word": ("i4", (), "bow"),
    "bow_weight": ("f8", (), "bow"),
    "pt_pos": ("f8", (3,), "points"),
    "pt_desc": ("u1", (32,), "points"),
    "pt_normal_sum": ("f8", (3,), "points"),
    "pt_max_dist": ("f8", (), "points"),
    "pt_min_dist": ("f8", (), "points"),
    **{f"pt_{c}": ("i8", (), "points") for c in ("n_obs", "visible", "found", "first_kf")},
    "pt_ref_kf": ("i8", (), "points"),
    "pt_alive": ("?", (), "points"),
    **{f"obs_{c}": ("i8", (), "obs") for c in ("kf", "pt", "feat", "w", "oct")},
    "obs_alive": ("?", (), "obs"),
    "cov_key": ("i8", (), "covis_keys"),
    **{f"cov_{c}": ("i8", (), "covis") for c in ("a", "b", "w")},
    "par_child": ("i8", (), "parents"),
    "par_parent": ("i8", (), "parents"),
}

#: Offset arrays and the group their offsets index.
_OFFSET_TARGET = {
    "map_kf_off": "keyframes",
    "map_pt_off": "points",
    "map_obs_off": "obs",
    "map_ckey_off": "covis_keys",
    "map_cov_off": "covis",
    "map_par_off": "parents",
    "kf_feat_off": "features",
    "kf_bow_off": "bow",
}

#: KeyFrame feature fields and their ``ft_*`` arrays.
_FEATURES = {
    "xy": "ft_xy",
    "octave": "ft_octave",
    "angle": "ft_angle",
    "descriptors": "ft_desc",
    "u_right": "ft_u_right",
    "depth": "ft_depth",
    "point_ids": "ft_point",
}


class MapFileError(FormatError):
    """A map file is not a vslam map, is damaged, or does not fit the camera/settings."""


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


def vocabulary_id(vocab: Vocabulary) -> str:
    """16-hex-digit sha256 of a vocabulary's tree and weights: which vocabulary BoWs are in."""
    h = hashlib.sha256(f"k={vocab.k},levels={vocab.levels};".encode())
    for a in (vocab.node_desc, vocab.children, vocab.node_word, vocab.idf):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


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
def _keyframe_arrays(kfs: list[KeyFrame], vocab: Vocabulary | None) -> dict[str, Arr]:
    """The ``kf_*``, ``ft_*`` and ``bow_*`` arrays of the keyframes, in order."""
    out: dict[str, Arr] = {
        "kf_id": np.array([k.id for k in kfs], np.int64),
        "kf_frame_index": np.array([k.frame_index for k in kfs], np.int64),
        "kf_timestamp": np.array([k.timestamp for k in kfs], np.float64),
        "kf_T_cw": np.array([k.T_cw for k in kfs], np.float64).reshape(-1, 4, 4),
    }
    n_feat = np.array([k.xy.shape[0] for k in kfs], np.int64)
    out["kf_feat_off"] = np.concatenate([[0], np.cumsum(n_feat)]).astype(np.int64)
    for attr, name in _FEATURES.items():
        dt, tail, _ = _SPEC[name]
        parts = [np.asarray(getattr(k, attr)).reshape(-1, *tail) for k in kfs]
        out[name] = np.concatenate(parts).astype(dt) if parts else np.zeros((0, *tail), dt)
    bows = [vocab.keyframe_bow(k) if vocab is not None else None for k in kfs]
    out["kf_has_bow"] = np.array([b is not None for b in bows], bool)
    words = [b.words for b in bows if b is not None]
    weights = [b.weights for b in bows if b is not None]
    n_bow = np.array([0 if b is None else len(b.words) for b in bows], np.int64)
    out["kf_bow_off"] = np.concatenate([[0], np.cumsum(n_bow)]).astype(np.int64)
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


def _offsets(counts: list[int]) -> Arr:
    """Offset array (n+1,) of consecutive groups of ``counts`` entries."""
    return np.concatenate([[0], np.cumsum(np.asarray(counts, np.int64))]).astype(np.int64)


def _atlas_arrays(maps: Sequence[Map], vocab: Vocabulary | None) -> dict[str, Arr]:
    """Every array of the file for ``maps`` (at least one, in order), as :data:`_SPEC` says."""
    kfs = [kf for mp in maps for kf in mp.keyframes.values()]
    out = _keyframe_arrays(kfs, vocab)
    graphs = [_graph_arrays(mp) for mp in maps]
    for name in graphs[0]:
        out[name] = np.array([v for g in graphs for v in g[name]], np.int64)
    cols = [mp.columns() for mp in maps]
    for group, i in (("pt", 0), ("obs", 1)):
        for col in cols[0][i]:
            name = col if group == "obs" else f"pt_{col}"
            dt, tail, _ = _SPEC[name]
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
        "vocabulary": None if vocab is None else {"id": meta.vocabulary,
                                                  "n_words": vocab.n_words},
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


# ----------------------------------------------------------------------------- loading
_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


class _Reader:
    """Reads and checks one map file's header and arrays; every refusal names file and field."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self.z = np.load(path, allow_pickle=False)
        except _READ_ERRORS as err:
            raise self.error("file", f"a vslam map (.npz) file, could not read it ({err})") from err
        if not isinstance(self.z, np.lib.npyio.NpzFile):
            raise self.error("file", "a vslam map (.npz archive), got a single .npy array")
        self.header = self._read_header()
        self.counts: dict[str, int] = self.header["counts"]

    def error(self, name: str, expected: str) -> MapFileError:
        """The one-line error for field ``name``."""
        return MapFileError(f"{self.path}: {name}: expected {expected}")

    def _read_header(self) -> dict[str, Any]:
        """The JSON header, its format and version checked first."""
        if "header" not in self.z.files:
            raise self.error("header", "a JSON header array (this is not a vslam map file)")
        raw = self._raw("header")
        try:
            head = json.loads(raw.tobytes().decode("utf-8")) if raw.dtype == np.uint8 else None
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise self.error("header", f"UTF-8 JSON ({err})") from err
        if not isinstance(head, dict):
            raise self.error("header", "a JSON object stored as uint8 bytes")
        if head.get("format") != FORMAT:
            raise self.error("format", f"{FORMAT!r}, got {head.get('format')!r}")
        if head.get("version") != VERSION:
            raise self.error("version", f"{VERSION} (this vslam reads version {VERSION} map "
                                        f"files), got {head.get('version')!r}")
        for key in ("camera", "pyramid", "settings_hash", "active_map", "maps", "counts"):
            if key not in head:
                raise self.error(key, "a header entry (missing)")
        cnt = head["counts"]
        groups = {g.removesuffix("+1") for _, _, g in _SPEC.values()}
        if not isinstance(cnt, dict) or any(
            not isinstance(cnt.get(g), int) or cnt[g] < 0 for g in groups
        ):
            raise self.error("counts", f"a count ≥ 0 for each of {sorted(groups)}")
        return head

    def _raw(self, name: str) -> Arr:
        """Array ``name`` as stored (damage inside the archive named by the array)."""
        try:
            return np.asarray(self.z[name])
        except _READ_ERRORS as err:
            raise self.error(name, f"a readable array, the file is damaged ({err})") from err

    def array(self, name: str) -> Arr:
        """Array ``name`` with the dtype and shape the header's counts say it must have."""
        dt, tail, group = _SPEC[name]
        n = self.counts[group.removesuffix("+1")] + (1 if group.endswith("+1") else 0)
        if name not in self.z.files:
            raise self.error(name, f"an array of {n} entries (missing)")
        a = self._raw(name)
        if a.dtype != np.dtype(dt) or a.shape != (n, *tail):
            raise self.error(name, f"{np.dtype(dt)} of shape {(n, *tail)} as the header "
                                   f"counts say, got {a.dtype} of shape {a.shape}")
        if name in _OFFSET_TARGET:
            end = self.counts[_OFFSET_TARGET[name]]
            if a[0] != 0 or a[-1] != end or np.any(np.diff(a) < 0):
                raise self.error(name, f"offsets from 0, non-decreasing, ending at {end} "
                                       f"({_OFFSET_TARGET[name]} in the header)")
        return a

    def close(self) -> None:
        """Release the archive."""
        self.z.close()

    def camera(self) -> StereoCamera:
        """The header's camera."""
        cam = self.header["camera"]
        names = [f.name for f in fields(StereoCamera)]
        try:
            return StereoCamera(**{n: cam[n] for n in names})
        except (KeyError, TypeError, ValueError) as err:
            raise self.error("camera", f"{', '.join(names)} of a valid camera ({err})") from err

    def pyramid(self) -> Pyramid:
        """The header's scale pyramid (rebuilt as :meth:`Pyramid.from_settings` does)."""
        pyr = self.header["pyramid"]
        try:
            sf, n = float(pyr["scale_factor"]), int(pyr["n_levels"])
        except (KeyError, TypeError, ValueError) as err:
            raise self.error("pyramid", f"scale_factor and n_levels ({err})") from err
        if not (sf > 1.0 and n >= 1):
            raise self.error("pyramid", f"scale_factor > 1 and n_levels ≥ 1, got {sf}, {n}")
        s = sf ** np.arange(n, dtype=np.float64)
        return Pyramid(sf, n, s, s**2, 1.0 / s**2)


def _check_camera(r: _Reader, cam: StereoCamera, expect: StereoCamera) -> None:
    """Refuse a map built for another camera, naming the first field that differs."""
    for f in fields(StereoCamera):
        got, want = getattr(cam, f.name), getattr(expect, f.name)
        if not np.isclose(got, want, rtol=1e-9, atol=0.0):
            raise r.error(f"camera.{f.name}", f"{want} (this run's camera), the map was built "
                                              f"with {got}")


def _check_expected(r: _Reader, cam: StereoCamera, expect_camera: StereoCamera | None,
                    expect_settings_hash: str | None, vocab: Vocabulary | None) -> None:
    """The caller's camera, settings and vocabulary against the header's."""
    if expect_camera is not None:
        _check_camera(r, cam, expect_camera)
    got = r.header["settings_hash"]
    if expect_settings_hash is not None and got != expect_settings_hash:
        raise r.error("settings_hash", f"{expect_settings_hash} (this run's settings), the map "
                                       f"was built with settings {got}")
    voc = r.header.get("vocabulary")
    if vocab is not None and voc is not None and voc.get("id") != vocabulary_id(vocab):
        raise r.error("vocabulary", f"{vocabulary_id(vocab)} (this run's vocabulary), the "
                                    f"map's bags of words are from {voc.get('id')}")


def _require(r: _Reader, ok: bool | np.bool_, name: str, expected: str) -> None:
    """MapFileError for ``name`` unless ``ok``."""
    if not ok:
        raise r.error(name, expected)


def _in_map(ids: Arr, id_map: Arr, values: Arr, value_map: Arr) -> NDArray[np.bool_]:
    """Whether each ``values[i]`` is a keyframe id of map ``value_map[i]`` (ids of map j are
    ``ids[id_map == j]``), vectorised over (map, id) keys."""
    big = np.int64(max(int(ids.max(initial=0)), int(values.max(initial=0))) + 1)
    return (values >= 0) & np.isin(value_map * big + values, id_map * big + ids)


def _group_of(off: Arr) -> Arr:
    """Group index of every entry of the groups an offset array delimits."""
    return np.repeat(np.arange(off.size - 1, dtype=np.int64), np.diff(off))


def _check_maps(r: _Reader, a: dict[str, Arr]) -> None:
    """Map ids, keyframe ids and poses, roots and the active map."""
    head = r.header
    _require(r, len(head["maps"]) == a["map_id"].size, "maps",
             f"{a['map_id'].size} map entries as the counts say")
    _require(r, np.unique(a["map_id"]).size == a["map_id"].size, "map_id", "unique map ids")
    _require(r, head["active_map"] in a["map_id"].tolist(), "active_map",
             f"one of the map ids {a['map_id'].tolist()}, got {head['active_map']!r}")
    _require(r, np.unique(a["kf_id"]).size == a["kf_id"].size and bool(np.all(a["kf_id"] >= 0)),
             "kf_id", "unique keyframe ids ≥ 0 over all maps")
    T = a["kf_T_cw"]
    _require(r, bool(np.isfinite(T).all() and np.allclose(T[:, 3], [0, 0, 0, 1])), "kf_T_cw",
             "finite 4×4 rigid transforms")
    kf_map = _group_of(a["map_kf_off"])
    n_kf = np.diff(a["map_kf_off"])
    root = a["map_root"]
    has = _in_map(a["kf_id"], kf_map, root, np.arange(root.size))
    _require(r, bool(np.all(np.where(n_kf > 0, has, root == -1))), "map_root",
             "a keyframe of its map (-1 only for a map without keyframes)")
    place = np.asarray(head.get("place_order", []), np.int64)
    _require(r, bool(np.isin(place, a["kf_id"]).all()), "place_order",
             "keyframe ids of the file")


def _check_points(r: _Reader, a: dict[str, Arr]) -> None:
    """Observations and keyframe features point at points, keyframes and features that exist."""
    kf_map = _group_of(a["map_kf_off"])
    slots = np.diff(a["map_pt_off"])
    obs_map = _group_of(a["map_obs_off"])
    ok = (a["obs_pt"] >= 0) & (a["obs_pt"] < slots[obs_map])
    _require(r, bool(ok.all()), "obs_pt", "point ids within their map's points")
    live = a["obs_alive"]
    ok = _in_map(a["kf_id"], kf_map, a["obs_kf"][live], obs_map[live])
    _require(r, bool(ok.all()), "obs_kf", "live observations by keyframes of their map")
    row_of = {int(k): i for i, k in enumerate(a["kf_id"])}
    kf_row = np.array([row_of[int(k)] for k in a["obs_kf"][live]], np.int64)
    n_feat = np.diff(a["kf_feat_off"])
    feat = a["obs_feat"][live]
    _require(r, bool(np.all((feat >= 0) & (feat < n_feat[kf_row]))), "obs_feat",
             "feature indices within the observing keyframe's features")
    ft_slots = slots[kf_map][_group_of(a["kf_feat_off"])]
    _require(r, bool(np.all((a["ft_point"] >= -1) & (a["ft_point"] < ft_slots))), "ft_point",
             "-1 or point ids within the keyframe's map")
    _require(r, bool(np.isfinite(a["pt_pos"][a["pt_alive"]]).all()), "pt_pos",
             "finite positions of live points")


def _check_graphs(r: _Reader, a: dict[str, Arr]) -> None:
    """Covisibility and spanning-tree entries name keyframes of their own map."""
    kf_map = _group_of(a["map_kf_off"])
    for names, off in ((("cov_key",), "map_ckey_off"), (("cov_a", "cov_b"), "map_cov_off"),
                       (("par_child", "par_parent"), "map_par_off")):
        grp = _group_of(a[off])
        for name in names:
            _require(r, bool(_in_map(a["kf_id"], kf_map, a[name], grp).all()), name,
                     "keyframe ids of the entry's map")
    _require(r, bool(np.all(a["cov_w"] > 0)), "cov_w", "positive covisibility weights")
    voc = r.header.get("vocabulary")
    if voc is not None and a["bow_word"].size:
        n_words = voc.get("n_words") if isinstance(voc, dict) else None
        ok = isinstance(n_words, int) and a["bow_word"].min() >= 0 and a["bow_word"].max() < n_words
        _require(r, bool(ok), "bow_word", f"word ids within the vocabulary's {n_words} words")


def _keyframe(a: dict[str, Arr], i: int, map_id: int, vocab: Vocabulary | None) -> KeyFrame:
    """Keyframe row ``i`` with its features (copies) and, given the vocabulary, its BoW."""
    f0, f1 = a["kf_feat_off"][i], a["kf_feat_off"][i + 1]
    feats = {attr: a[name][f0:f1].copy() for attr, name in _FEATURES.items()}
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
        raise InputFileError(f"{p}: map file not found")
    r = _Reader(p)
    try:
        cam, pyr = r.camera(), r.pyramid()
        _check_expected(r, cam, expect_camera, expect_settings_hash, vocabulary)
        a = {name: r.array(name) for name in _SPEC}
    finally:
        r.close()
    for check in (_check_maps, _check_points, _check_graphs):
        check(r, a)
    shared = lock if lock is not None else threading.RLock()
    try:
        maps = [_build_map(a, m, pyr, shared, vocabulary) for m in range(a["map_id"].size)]
    except VslamError as err:  # a BoW vector out of order
        raise r.error("bow_word", f"sorted unique word ids per keyframe ({err})") from err
    head = r.header
    voc = head.get("vocabulary")
    meta = MapMeta(
        camera=cam,
        settings_hash=str(head["settings_hash"]),
        active_map=int(head["active_map"]),
        vocabulary=voc.get("id") if isinstance(voc, dict) else None,
        place_order=tuple(int(k) for k in head.get("place_order", [])),
        extra=dict(head.get("extra") or {}),
    )
    log.info("%s: loaded %d maps, %d keyframes", p, len(maps), a["kf_id"].size)
    return maps, meta
