"""vslam.slam.backend.map_format: the map file's table, header reader and cross-reference checks,
driven directly (``MapFileReader``, ``check_arrays``, ``check_expected``).

Truth: the layout the module documents (every array in ``SPEC`` with that dtype and shape, the
header's counts its lengths, offsets from 0 to the group's count), the camera and pyramid the
maps were built with (the pyramid's factors 1.2^k computed here), and one refusal per damaged
field, each a one-line :class:`MapFileError` (a VslamError) naming the file and that field.
The end-to-end round trip and the refusals ``load_map`` already covers (truncated, foreign,
other version, wrong header types, flipped bytes, counts, ids out of range, camera, settings,
vocabulary) are in tests/slam/backend/test_map_io.py and not repeated.
"""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pytest

from tests.support.slam_keyframes import CAM, hand_map
from vslam.errors import FormatError, VslamError
from vslam.slam.backend.map import Map
from vslam.slam.backend.map_format import (
    FORMAT,
    OFFSET_TARGET,
    SPEC,
    VERSION,
    MapFileError,
    MapFileReader,
    check_arrays,
    check_expected,
    vocabulary_id,
)
from vslam.slam.backend.map_io import MapMeta, save_map
from vslam.slam.places.vocabulary import Vocabulary


def _map(map_id: int, first_id: int) -> Map:
    """Three keyframes 0.15 m apart over random points, connected by shared points."""
    return hand_map(map_id, first_id, seed=map_id)


@pytest.fixture(scope="module")
def vocab() -> Vocabulary:
    return Vocabulary.default()


@pytest.fixture()
def mapfile(tmp_path: Path, vocab: Vocabulary) -> Path:
    """A two-map file with bags of words (keyframes 0–2 in map 0, 100–102 in map 1)."""
    maps = [_map(0, 0), _map(1, 100)]
    meta = MapMeta(CAM, "abc123", active_map=1, vocabulary=vocabulary_id(vocab),
                   place_order=(0, 1, 2, 100, 101, 102), extra={"uri": "test"})
    path = tmp_path / "m.vmap"
    save_map(path, maps, meta, vocabulary=vocab)
    return path


def _arrays(path: Path) -> tuple[MapFileReader, dict[str, np.ndarray]]:
    """The reader and every array of SPEC, read and checked against the header's counts."""
    r = MapFileReader(path)
    try:
        return r, {name: np.array(r.array(name)) for name in SPEC}
    finally:
        r.close()


def _refusal(path: Path, field: str, err: MapFileError) -> None:
    """One line: '<file>: <field>: expected …', a FormatError and a VslamError."""
    msg = str(err)
    assert isinstance(err, FormatError) and isinstance(err, VslamError)
    assert "\n" not in msg and msg.startswith(f"{path}: {field}: expected "), msg


def _rewrite(path: Path, arrays: dict[str, np.ndarray] | None = None,
             header: dict | None = None) -> None:
    """Rewrite the file with some arrays and/or the header replaced (still a valid npz)."""
    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    if header is not None:
        out["header"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    out.update(arrays or {})
    buf = io.BytesIO()
    np.savez_compressed(buf, **out)
    path.write_bytes(buf.getvalue())


def _header(path: Path) -> dict:
    """The file's JSON header."""
    with np.load(path, allow_pickle=False) as z:
        return json.loads(z["header"].tobytes())


def test_the_file_holds_exactly_the_documented_arrays(mapfile: Path) -> None:
    """Every member but the header is in SPEC, with SPEC's dtype and trailing shape, and its
    length is the header's count (plus one for offset arrays, which run 0 … count)."""
    with np.load(mapfile, allow_pickle=False) as z:
        members = {k: z[k] for k in z.files}
        head = json.loads(members.pop("header").tobytes())
    assert set(members) == set(SPEC)
    counts = head["counts"]
    for name, (dt, tail, group) in SPEC.items():
        a = members[name]
        n = counts[group.removesuffix("+1")] + group.endswith("+1")
        assert a.dtype == np.dtype(dt) and a.shape == (n, *tail), name
    for name, target in OFFSET_TARGET.items():
        off = members[name]
        assert off[0] == 0 and off[-1] == counts[target] and np.all(np.diff(off) >= 0), name
    assert (head["format"], head["version"]) == (FORMAT, VERSION) == ("vslam-map", 1)
    assert counts["maps"] == 2 and counts["keyframes"] == 6


def test_reader_gives_back_the_camera_pyramid_and_header(mapfile: Path) -> None:
    """The header's camera equals the one saved; the pyramid is rebuilt as 1.2^k, k < 8
    (ORB-SLAM's defaults), its variances the squares and their inverses."""
    r = MapFileReader(mapfile)
    try:
        assert r.camera() == CAM
        pyr = r.pyramid()
        s = 1.2 ** np.arange(8)
        assert (pyr.scale_factor, pyr.n_levels) == (1.2, 8)
        np.testing.assert_allclose(pyr.scale_factors, s, rtol=1e-15)
        np.testing.assert_allclose(pyr.level_sigma2, s**2, rtol=1e-15)
        np.testing.assert_allclose(pyr.inv_level_sigma2, 1 / s**2, rtol=1e-15)
        assert r.header["settings_hash"] == "abc123" and r.header["active_map"] == 1
        assert r.header["place_order"] == [0, 1, 2, 100, 101, 102]
        assert r.header["extra"] == {"uri": "test"}
        assert [m["id"] for m in r.header["maps"]] == [0, 1]
    finally:
        r.close()


def test_a_bad_camera_or_pyramid_in_the_header_is_refused(mapfile: Path) -> None:
    """A camera StereoCamera refuses (zero baseline) or a pyramid with a factor ≤ 1, no
    levels or a missing key: MapFileError naming ``camera`` / ``pyramid``."""
    head = _header(mapfile)
    for key, bad in (("camera", {**head["camera"], "baseline": 0.0}),
                     ("pyramid", {"scale_factor": 1.0, "n_levels": 8}),
                     ("pyramid", {"scale_factor": 1.2, "n_levels": 0}),
                     ("pyramid", {"scale_factor": 1.2})):
        _rewrite(mapfile, header={**head, key: bad})
        r = MapFileReader(mapfile)
        try:
            with pytest.raises(MapFileError) as info:
                r.camera() if key == "camera" else r.pyramid()
            _refusal(mapfile, key, info.value)
        finally:
            r.close()


def test_an_array_of_another_dtype_or_a_missing_one_is_refused(mapfile: Path) -> None:
    """pt_pos stored as float32, or kf_timestamp absent: the array is named."""
    _, a = _arrays(mapfile)
    _rewrite(mapfile, {"pt_pos": a["pt_pos"].astype(np.float32)})
    r = MapFileReader(mapfile)
    with pytest.raises(MapFileError) as info:
        r.array("pt_pos")
    _refusal(mapfile, "pt_pos", info.value)
    assert "float64" in str(info.value) and "float32" in str(info.value)
    r.close()
    with np.load(mapfile, allow_pickle=False) as z:
        rest = {k: z[k] for k in z.files if k != "kf_timestamp"}
    buf = io.BytesIO()
    np.savez_compressed(buf, **rest)
    mapfile.write_bytes(buf.getvalue())
    r = MapFileReader(mapfile)
    with pytest.raises(MapFileError, match="missing") as info:
        r.array("kf_timestamp")
    r.close()
    _refusal(mapfile, "kf_timestamp", info.value)


@pytest.mark.parametrize("damage", ["not_from_zero", "decreasing", "wrong_end"])
def test_offsets_must_run_from_zero_to_the_count(mapfile: Path, damage: str) -> None:
    """An offset array not starting at 0, going back, or ending short of its group's count
    is refused by name (the lengths themselves still agree with the header)."""
    _, a = _arrays(mapfile)
    off = a["kf_feat_off"].copy()
    if damage == "not_from_zero":
        off[0] = 1
    elif damage == "decreasing":
        off[2] = off[1] - 1
    else:
        off[-1] -= 1
    _rewrite(mapfile, {"kf_feat_off": off})
    r = MapFileReader(mapfile)
    with pytest.raises(MapFileError) as info:
        r.array("kf_feat_off")
    r.close()
    _refusal(mapfile, "kf_feat_off", info.value)
    assert "features in the header" in str(info.value)


def test_a_consistent_file_passes_every_check(mapfile: Path) -> None:
    """The premise of the damage tests below: the arrays as saved pass check_arrays."""
    r, a = _arrays(mapfile)
    check_arrays(r, a)


def _damaged(a: dict[str, np.ndarray], name: str, how: str) -> dict[str, np.ndarray]:
    """A copy of the arrays with one field damaged (see the cases of the test below)."""
    b = {k: v.copy() for k, v in a.items()}
    kf1 = a["kf_id"][a["map_kf_off"][1]]  # the first keyframe of map 1
    if how == "other_map":  # a keyframe id of the other map
        b[name][0] = kf1
    elif how == "unknown":
        b[name][0] = 999
    elif how == "zero":
        b[name][0] = 0
    elif how == "too_big":
        b[name][0] = 10**6
    elif how == "nan":
        b[name][0] = np.nan
    elif how == "bottom_row":
        b[name][0, 3] = [0.0, 0.0, 1.0, 1.0]
    elif how == "duplicate":
        b[name][1] = b[name][0]
    return b


@pytest.mark.parametrize(("name", "how"), [
    ("map_root", "other_map"),     # map 0's root is a keyframe of map 1
    ("map_id", "duplicate"),
    ("kf_T_cw", "bottom_row"),     # not a rigid transform
    ("obs_kf", "other_map"),       # a live observation by a keyframe of the other map
    ("obs_feat", "too_big"),       # a feature the keyframe does not have
    ("cov_key", "unknown"),
    ("cov_b", "other_map"),        # a covisibility edge across maps
    ("cov_w", "zero"),             # weights are shared-point counts, > 0
    ("par_child", "other_map"),
    ("bow_word", "too_big"),       # beyond the vocabulary's words
    ("pt_pos", "nan"),             # point 0 is live
])
def test_each_broken_cross_reference_is_refused_by_name(mapfile: Path, name: str, how: str
                                                        ) -> None:
    """One damaged field of otherwise consistent arrays: check_arrays names that field."""
    r, a = _arrays(mapfile)
    assert a["pt_alive"][0] and a["obs_alive"][0]  # the damaged rows are live ones
    with pytest.raises(MapFileError) as info:
        check_arrays(r, _damaged(a, name, how))
    _refusal(mapfile, "maps" if name == "map_id" else name, info.value)


def test_dead_points_and_observations_are_not_checked(mapfile: Path) -> None:
    """A dead point may hold anything (its slot keeps ids valid), and a dead observation may
    name any keyframe: only live entries are cross-checked."""
    r, a = _arrays(mapfile)
    b = {k: v.copy() for k, v in a.items()}
    b["pt_alive"][0] = False
    b["pt_pos"][0] = np.nan
    b["obs_alive"][0] = False
    b["obs_kf"][0] = 999
    check_arrays(r, b)


def test_place_order_naming_an_unknown_keyframe_is_refused(mapfile: Path) -> None:
    """The header's place order may only name keyframes of the file."""
    head = _header(mapfile)
    _rewrite(mapfile, header={**head, "place_order": [0, 1, 555]})
    r, a = _arrays(mapfile)
    with pytest.raises(MapFileError) as info:
        check_arrays(r, a)
    _refusal(mapfile, "place_order", info.value)


def test_check_expected_compares_camera_settings_and_vocabulary(mapfile: Path,
                                                               vocab: Vocabulary) -> None:
    """Nothing expected, or the same camera/settings/vocabulary: passes; each difference is
    one error naming the field and both values."""
    r = MapFileReader(mapfile)
    try:
        cam = r.camera()
        check_expected(r, cam, None, None, None)
        check_expected(r, cam, CAM, "abc123", vocab)
        other_cam = dataclasses.replace(CAM, cy=CAM.cy + 0.5)
        with pytest.raises(MapFileError) as info:
            check_expected(r, cam, other_cam, None, None)
        _refusal(mapfile, "camera.cy", info.value)
        assert str(other_cam.cy) in str(info.value) and str(CAM.cy) in str(info.value)
        with pytest.raises(MapFileError) as info:
            check_expected(r, cam, None, "zzz999", None)
        _refusal(mapfile, "settings_hash", info.value)
        assert "zzz999" in str(info.value) and "abc123" in str(info.value)
        other = Vocabulary(vocab.node_desc, vocab.children, vocab.node_level, vocab.node_word,
                           vocab.idf + 1.0, vocab.k, vocab.levels)
        with pytest.raises(MapFileError) as info:
            check_expected(r, cam, None, None, other)
        _refusal(mapfile, "vocabulary", info.value)
        # a camera within the 1e-9 relative tolerance is the same camera
        check_expected(r, cam, dataclasses.replace(CAM, fx=CAM.fx * (1 + 1e-12)), None, None)
    finally:
        r.close()


def test_vocabulary_id_names_the_tree_and_weights(vocab: Vocabulary) -> None:
    """16 hex digits; equal for an identical copy, different when any part changes."""
    vid = vocabulary_id(vocab)
    assert len(vid) == 16 and int(vid, 16) >= 0
    copy = Vocabulary(vocab.node_desc.copy(), vocab.children.copy(), vocab.node_level.copy(),
                      vocab.node_word.copy(), vocab.idf.copy(), vocab.k, vocab.levels)
    assert vocabulary_id(copy) == vid
    desc = vocab.node_desc.copy()
    desc[1, 0] ^= 1
    idf = vocab.idf.copy()
    idf[0] += 1e-9
    for changed in (
        Vocabulary(desc, vocab.children, vocab.node_level, vocab.node_word, vocab.idf,
                   vocab.k, vocab.levels),
        Vocabulary(vocab.node_desc, vocab.children, vocab.node_level, vocab.node_word, idf,
                   vocab.k, vocab.levels),
        Vocabulary(vocab.node_desc, vocab.children, vocab.node_level, vocab.node_word,
                   vocab.idf, vocab.k, vocab.levels + 1),
    ):
        assert vocabulary_id(changed) != vid


def test_a_header_that_is_not_an_object_is_refused(mapfile: Path) -> None:
    """A JSON list, or a header stored as int32 instead of bytes: refused as ``header``."""
    _rewrite(mapfile, {"header": np.frombuffer(b"[1, 2]", np.uint8)})
    with pytest.raises(MapFileError) as info:
        MapFileReader(mapfile)
    _refusal(mapfile, "header", info.value)
    _rewrite(mapfile, {"header": np.arange(4, dtype=np.int32)})
    with pytest.raises(MapFileError) as info:
        MapFileReader(mapfile)
    _refusal(mapfile, "header", info.value)
