"""The map file's layout and its checks: the array table, the header, and a reader that refuses
anything that is not a consistent vslam map (written and read by :mod:`vslam.slam.backend.map_io`).

Layout (format ``vslam-map``, version 1; the README's "Map files" has the user's view):

* ``header``: UTF-8 JSON as a uint8 array — ``format``, ``version``, ``camera`` (fx, fy, cx,
  cy, baseline, width, height), ``pyramid`` (scale_factor, n_levels), ``settings_hash``
  (:func:`vslam.slam.settings.settings_hash`), ``vocabulary`` (:func:`vocabulary_id`, n_words,
  or null), ``active_map``, ``maps`` (id, keyframe and point counts of each, in file order),
  ``place_order`` (the place index's keyframes in row order), ``counts`` (the length of every
  array group, :data:`SPEC`) and ``extra`` (free JSON, e.g. the sequence the map was built on).
* flat arrays, one group per concept, ragged lists as offset arrays (``*_off``, length n+1):
  maps (``map_*``, offsets into keyframes, points, observations, covisibility, spanning tree),
  keyframes (``kf_*``: id, frame index, timestamp, ``T_cw``, offsets into features and BoW
  entries), features (``ft_*``: xy, octave, angle, descriptor, u_right, depth, point id),
  bag-of-words entries (``bow_*``), map points (``pt_*``, every allocated id, dead ones
  included, so keyframes' point ids stay valid), observations (``obs_*``, every row; point ids
  are per map), covisibility (``cov_key`` in graph order, ``cov_a``/``cov_b``/``cov_w``
  directed entries) and the spanning tree (``par_child``/``par_parent`` in insertion order).

The reader refuses a file that is not a vslam map, of another version, truncated or damaged,
self-contradictory (an array's length against the header's counts, an id pointing nowhere), or
built for another camera, settings or vocabulary, with :class:`MapFileError` naming the file
and the field.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
import zlib
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vslam.camera import StereoCamera
from vslam.errors import FormatError
from vslam.slam.frontend.frame import Pyramid

if TYPE_CHECKING:
    from vslam.slam.places.vocabulary import Vocabulary

__all__ = [
    "FEATURES",
    "FORMAT",
    "OFFSET_TARGET",
    "SPEC",
    "VERSION",
    "MapFileError",
    "MapFileReader",
    "check_arrays",
    "check_expected",
    "vocabulary_id",
]

#: The header's ``format`` value and the version this module writes and reads.
FORMAT = "vslam-map"
VERSION = 1

Arr = NDArray[Any]

#: Every array of the file: name -> (dtype, trailing shape, the ``counts`` entry giving its
#: length; ``+1`` marks an offset array of that many entries plus one).
SPEC: dict[str, tuple[str, tuple[int, ...], str]] = {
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
OFFSET_TARGET = {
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
FEATURES = {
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


def vocabulary_id(vocab: Vocabulary) -> str:
    """16-hex-digit sha256 of a vocabulary's tree and weights: which vocabulary BoWs are in."""
    h = hashlib.sha256(f"k={vocab.k},levels={vocab.levels};".encode())
    for a in (vocab.node_desc, vocab.children, vocab.node_word, vocab.idf):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)

#: Header entries: (key, accepted JSON types, what is expected).
_HEADER_TYPES: tuple[tuple[str, type | tuple[type, ...], str], ...] = (
    ("camera", dict, "an object fx, fy, cx, cy, baseline, width, height"),
    ("pyramid", dict, "an object scale_factor, n_levels"),
    ("settings_hash", str, "a settings hash string"),
    ("vocabulary", (dict, type(None)), "an object id, n_words or null"),
    ("active_map", int, "the id of the active map"),
    ("maps", list, "a list of one object per map"),
    ("place_order", list, "a list of keyframe ids"),
    ("counts", dict, "an object of array lengths"),
    ("extra", dict, "an object of notes"),
)


class MapFileReader:
    """Reads and checks one map file's header and arrays; every refusal names file and field."""

    def __init__(self, path: Path) -> None:
        self.path = path
        if not zipfile.is_zipfile(path):  # numpy would guess a pickle: say what it is not
            raise self.error("file", "a vslam map (.npz, a zip archive); this file is not one, "
                                     "or one cut short")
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
        for key, types, what in _HEADER_TYPES:
            if not isinstance(head.get(key), types) or isinstance(head.get(key), bool):
                raise self.error(key, f"{what} in the header, got {head.get(key)!r:.60}")
        if not all(isinstance(k, int) for k in head["place_order"]):
            raise self.error("place_order", "a list of keyframe ids in the header")
        cnt = head["counts"]
        groups = {g.removesuffix("+1") for _, _, g in SPEC.values()}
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
        dt, tail, group = SPEC[name]
        n = self.counts[group.removesuffix("+1")] + (1 if group.endswith("+1") else 0)
        if name not in self.z.files:
            raise self.error(name, f"an array of {n} entries (missing)")
        a = self._raw(name)
        if a.dtype != np.dtype(dt) or a.shape != (n, *tail):
            raise self.error(name, f"{np.dtype(dt)} of shape {(n, *tail)} as the header "
                                   f"counts say, got {a.dtype} of shape {a.shape}")
        if name in OFFSET_TARGET:
            end = self.counts[OFFSET_TARGET[name]]
            if a[0] != 0 or a[-1] != end or np.any(np.diff(a) < 0):
                raise self.error(name, f"offsets from 0, non-decreasing, ending at {end} "
                                       f"({OFFSET_TARGET[name]} in the header)")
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


def _check_camera(r: MapFileReader, cam: StereoCamera, expect: StereoCamera) -> None:
    """Refuse a map built for another camera, naming the first field that differs."""
    for f in fields(StereoCamera):
        got, want = getattr(cam, f.name), getattr(expect, f.name)
        if not np.isclose(got, want, rtol=1e-9, atol=0.0):
            raise r.error(f"camera.{f.name}", f"{want} (this run's camera), the map was built "
                                              f"with {got}")


def check_expected(r: MapFileReader, cam: StereoCamera, expect_camera: StereoCamera | None,
                    expect_settings_hash: str | None, vocab: Vocabulary | None) -> None:
    """The caller's camera, settings and vocabulary against the header's."""
    if expect_camera is not None:
        _check_camera(r, cam, expect_camera)
    got = r.header["settings_hash"]
    if expect_settings_hash is not None and got != expect_settings_hash:
        raise r.error("settings_hash", f"{expect_settings_hash} (this run's settings), the map "
                                       f"was built with settings {got}")
    voc = r.header["vocabulary"]
    if vocab is not None and voc is not None and voc.get("id") != vocabulary_id(vocab):
        raise r.error("vocabulary", f"{vocabulary_id(vocab)} (this run's vocabulary), the "
                                    f"map's bags of words are from {voc.get('id')}")


def _require(r: MapFileReader, ok: bool | np.bool_, name: str, expected: str) -> None:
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


def _check_maps(r: MapFileReader, a: dict[str, Arr]) -> None:
    """Map ids, keyframe ids and poses, roots and the active map."""
    head = r.header
    ids = [m.get("id") if isinstance(m, dict) else None for m in head["maps"]]
    _require(r, ids == a["map_id"].tolist(), "maps",
             f"one entry per map with the ids of map_id {a['map_id'].tolist()}, got {ids}")
    _require(r, np.unique(a["map_id"]).size == a["map_id"].size, "map_id", "unique map ids")
    _require(r, head["active_map"] in a["map_id"].tolist(), "active_map",
             f"one of the map ids {a['map_id'].tolist()}, got {head['active_map']!r}")
    _require(r, np.unique(a["kf_id"]).size == a["kf_id"].size and bool(np.all(a["kf_id"] >= 0)),
             "kf_id", "unique keyframe ids ≥ 0 over all maps")
    T = a["kf_T_cw"]
    _require(r, bool(np.isfinite(T).all() and np.allclose(T[:, 3], [0, 0, 0, 1])), "kf_T_cw",
             "finite 4×4 rigid transforms")
    _check_rigid(r, T, a["kf_id"])
    kf_map = _group_of(a["map_kf_off"])
    n_kf = np.diff(a["map_kf_off"])
    root = a["map_root"]
    has = _in_map(a["kf_id"], kf_map, root, np.arange(root.size))
    _require(r, bool(np.all(np.where(n_kf > 0, has, root == -1))), "map_root",
             "a keyframe of its map (-1 only for a map without keyframes)")
    place = np.asarray(head["place_order"], np.int64)
    _require(r, bool(np.isin(place, a["kf_id"]).all()), "place_order",
             "keyframe ids of the file")


#: Largest |RᵀR − I| entry and |det R − 1| of a saved keyframe rotation: float64 poses
#: composed even millions of times stay near 1e-12; a scale of 1 + 1e-6 moves a point at
#: 100 m by 0.1 mm, while a similarity (a scaled rotation) is far outside.
RIGID_TOL = 1e-6


def _check_rigid(r: MapFileReader, T: Arr, kf_id: Arr) -> None:
    """MapFileError naming the first keyframe whose rotation is not orthonormal with det +1."""
    R = T[:, :3, :3]
    off = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2), initial=0.0)
    det = np.linalg.det(R) if len(R) else np.zeros(0)
    bad = np.flatnonzero((off > RIGID_TOL) | (np.abs(det - 1.0) > RIGID_TOL))
    if bad.size:
        i = int(bad[0])
        raise r.error("kf_T_cw", f"rigid transforms (an orthonormal rotation with det +1, "
                                 f"within {RIGID_TOL:g}); keyframe {int(kf_id[i])} has "
                                 f"|RᵀR − I| {off[i]:.3g} and det {det[i]:.6g}"
                                 + (f" ({bad.size} such keyframes)" if bad.size > 1 else ""))


def _check_points(r: MapFileReader, a: dict[str, Arr]) -> None:
    """Observations and keyframe features point at points, keyframes and features that exist."""
    kf_map = _group_of(a["map_kf_off"])
    slots = np.diff(a["map_pt_off"])
    obs_map = _group_of(a["map_obs_off"])
    ok = (a["obs_pt"] >= 0) & (a["obs_pt"] < slots[obs_map])
    _require(r, bool(ok.all()), "obs_pt", "point ids within their map's points")
    live = a["obs_alive"]
    ok = _in_map(a["kf_id"], kf_map, a["obs_kf"][live], obs_map[live])
    _require(r, bool(ok.all()), "obs_kf", "live observations by keyframes of their map")
    order = np.argsort(a["kf_id"])
    kf_row = order[np.searchsorted(a["kf_id"][order], a["obs_kf"][live])]
    n_feat = np.diff(a["kf_feat_off"])
    feat = a["obs_feat"][live]
    _require(r, bool(np.all((feat >= 0) & (feat < n_feat[kf_row]))), "obs_feat",
             "feature indices within the observing keyframe's features")
    ft_slots = slots[kf_map][_group_of(a["kf_feat_off"])]
    _require(r, bool(np.all((a["ft_point"] >= -1) & (a["ft_point"] < ft_slots))), "ft_point",
             "-1 or point ids within the keyframe's map")
    _require(r, bool(np.isfinite(a["pt_pos"][a["pt_alive"]]).all()), "pt_pos",
             "finite positions of live points")


def _check_graphs(r: MapFileReader, a: dict[str, Arr]) -> None:
    """Covisibility and spanning-tree entries name keyframes of their own map."""
    kf_map = _group_of(a["map_kf_off"])
    for names, off in ((("cov_key",), "map_ckey_off"), (("cov_a", "cov_b"), "map_cov_off"),
                       (("par_child", "par_parent"), "map_par_off")):
        grp = _group_of(a[off])
        for name in names:
            _require(r, bool(_in_map(a["kf_id"], kf_map, a[name], grp).all()), name,
                     "keyframe ids of the entry's map")
    _require(r, bool(np.all(a["cov_w"] > 0)), "cov_w", "positive covisibility weights")
    voc = r.header["vocabulary"]
    if voc is not None and a["bow_word"].size:
        n_words = voc.get("n_words")
        ok = isinstance(n_words, int) and a["bow_word"].min() >= 0 and a["bow_word"].max() < n_words
        _require(r, bool(ok), "bow_word", f"word ids within the vocabulary's {n_words} words")


def check_arrays(r: MapFileReader, a: dict[str, Arr]) -> None:
    """Every cross-reference of the arrays ``a`` read by ``r`` (MapFileError on the first bad)."""
    for check in (_check_maps, _check_points, _check_graphs):
        check(r, a)
