"""The map file (vslam.slam.backend.map_io): an Atlas saved and loaded back is the same Atlas.

Truth is the map itself: a map built by the SLAM system on a short synthetic sequence (plus a
hand-built second map with a culled keyframe) must come back with every keyframe pose, feature,
point, observation row, covisibility weight and spanning-tree edge equal to the bit, and a
place index rebuilt from the file must answer queries with the same candidates as the one
local mapping built. Hostile files (truncated, foreign, of another format or version, a header
that disagrees with its arrays, another camera or settings) are refused by one MapFileError
each, naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pytest

from tests.support.slam_keyframes import CAM, hand_map, observing_keyframe
from vslam.errors import InputFileError, VslamError
from vslam.slam.backend.keyframe_db import KeyframeDatabase
from vslam.slam.backend.local_mapping import LocalMappingOptions
from vslam.slam.backend.map import Map
from vslam.slam.backend.map_io import (
    MapFileError,
    MapMeta,
    index_keyframes,
    load_map,
    place_order,
    save_map,
    vocabulary_id,
)
from vslam.slam.places.vocabulary import Vocabulary
from vslam.slam.settings import Settings, settings_hash

URI = "synthetic:lemniscate?laps=0.05&width=320&height=240"


def _hand_map(map_id: int, first_id: int) -> Map:
    """Four keyframes along x over random points, connected, the third one culled."""
    mp = hand_map(map_id, first_id, n_keyframes=4, n_points=80, seed=3)
    assert mp.erase_keyframe(first_id + 2)
    return mp


@pytest.fixture(scope="module")
def atlas() -> tuple[object, list[Map], MapMeta, KeyframeDatabase]:
    """(Slam after a run, its map + a hand-built second map, their meta, its place index)."""
    from vslam.io import open_sequence
    from vslam.slam.system import Slam

    seq = open_sequence(URI)
    settings = Settings()
    slam = Slam(settings, seq.camera, mapping_options=LocalMappingOptions(threaded=False))
    for frame in seq:
        slam.track(frame)
    slam.close()
    db = slam.mapper.database
    assert db is not None and slam.map.n_keyframes >= 5
    second = _hand_map(map_id=slam.map.map_id + 1, first_id=1000)
    meta = MapMeta.of(seq.camera, settings, db, active_map=slam.map.map_id, extra={"uri": URI})
    assert meta.settings_hash == settings_hash(settings)
    assert meta.vocabulary == vocabulary_id(db.vocab) and meta.place_order == place_order(db)
    return slam, [slam.map, second], meta, db


def _assert_same_map(a: Map, b: Map) -> None:
    """Every stored part of two maps equal exactly, dict orders included."""
    assert (a.map_id, a.root, a.n_culled_keyframes) == (b.map_id, b.root, b.n_culled_keyframes)
    assert list(a.keyframes) == list(b.keyframes)
    for k, ka in a.keyframes.items():
        kb = b.keyframes[k]
        assert (ka.frame_index, ka.timestamp, ka.map_id, kb.bad) == (
            kb.frame_index, kb.timestamp, kb.map_id, False)
        for name in ("T_cw", "xy", "octave", "angle", "descriptors", "u_right", "depth",
                     "point_ids"):
            va, vb = getattr(ka, name), getattr(kb, name)
            assert va.dtype == vb.dtype and np.array_equal(va, vb), (k, name)
    for ca, cb in zip(a.columns(), b.columns(), strict=True):
        assert list(ca) == list(cb)
        for name in ca:
            assert ca[name].dtype == cb[name].dtype and np.array_equal(ca[name], cb[name]), name
    assert [(k, list(v.items())) for k, v in a.covis.items()] == [
        (k, list(v.items())) for k, v in b.covis.items()]
    assert a.spanning_tree() == b.spanning_tree()
    assert a.covisibility_edges() == b.covisibility_edges()
    assert (a.n_points, a.n_keyframes) == (b.n_points, b.n_keyframes)
    for k in a.keyframes:  # the loaded observation table answers as the original one
        assert a.shared_counts(k) == b.shared_counts(k)


@pytest.mark.slow
def test_round_trip_is_exact(atlas, tmp_path: Path) -> None:
    slam, maps, meta, db = atlas
    path = tmp_path / "atlas.vmap"
    size = save_map(path, maps, meta, vocabulary=db.vocab)
    assert size == path.stat().st_size
    loaded, meta2 = load_map(path, expect_camera=slam.camera,
                             expect_settings_hash=meta.settings_hash, vocabulary=db.vocab)
    assert meta2 == meta
    assert [m.map_id for m in loaded] == [m.map_id for m in maps]
    for a, b in zip(maps, loaded, strict=True):
        _assert_same_map(a, b)
    assert loaded[0].lock is loaded[1].lock  # one lock over the Atlas, as the tracker's maps
    # the culled keyframe of the hand map is gone, its children re-parented as before
    assert 1002 not in loaded[1].keyframes and loaded[1].n_culled_keyframes == 1
    # the stored bags of words are the vocabulary's transform of the stored descriptors
    for kf in loaded[0].keyframes.values():
        assert kf.bow_cache is not None and kf.bow_cache[0] is db.vocab
        want = db.vocab.transform(kf.descriptors)[0]
        assert np.array_equal(kf.bow_cache[1].words, want.words)
        np.testing.assert_array_equal(kf.bow_cache[1].weights, want.weights)


@pytest.mark.slow
def test_loaded_place_index_gives_the_same_candidates(atlas, tmp_path: Path) -> None:
    slam, maps, meta, db = atlas
    path = tmp_path / "atlas.vmap"
    save_map(path, maps, meta, vocabulary=db.vocab)
    loaded, meta2 = load_map(path, vocabulary=db.vocab)
    db2 = KeyframeDatabase(db.vocab)
    assert index_keyframes(db2, loaded, meta2.place_order) == len(db) == len(meta.place_order)
    assert place_order(db2) == place_order(db)
    rng = np.random.default_rng(0)
    queries = [slam.last_frame.descriptors]
    for kf in maps[0].keyframes.values():  # each keyframe's view, a third of its features lost
        keep = rng.random(len(kf.descriptors)) > 1 / 3
        queries.append(kf.descriptors[keep])
    n_found = 0
    for desc in queries:
        want = db.candidates(maps[0], desc)
        assert db2.candidates(loaded[0], desc) == want
        bow = db.vocab.transform(desc)[0]
        assert db2.index.query(bow) == db.index.query(bow)
        n_found += bool(want)
    assert n_found == len(queries)  # every query found candidates: the comparison is not empty


# ----------------------------------------------------------------------------- hostile files
@pytest.fixture()
def small_file(tmp_path: Path) -> tuple[Path, MapMeta]:
    """A two-map file of hand-built maps (fast: no SLAM run)."""
    maps = [_hand_map(0, 0), _hand_map(1, 100)]
    meta = MapMeta(CAM, settings_hash(Settings()), active_map=1)
    path = tmp_path / "small.vmap"
    save_map(path, maps, meta)
    return path, meta


def _refused(path: Path, field: str, **kw: object) -> MapFileError:
    """Loading ``path`` raises one MapFileError line naming the file and ``field``."""
    with pytest.raises(MapFileError) as info:
        load_map(path, **kw)
    msg = str(info.value)
    assert isinstance(info.value, VslamError) and isinstance(info.value, ValueError)
    assert "\n" not in msg and msg.startswith(f"{path}: {field}: expected "), msg
    return info.value


def _rewrite(path: Path, change: dict[str, object] | None = None, header: dict | None = None
             ) -> None:
    """Rewrite a map file's arrays (``change``) and/or its JSON header (a valid npz)."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    if header is not None:
        arrays["header"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    arrays.update(change or {})
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    path.write_bytes(buf.getvalue())


def _header(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return json.loads(z["header"].tobytes())


def test_small_file_round_trip(small_file) -> None:
    path, meta = small_file
    maps, meta2 = load_map(path, expect_camera=CAM, expect_settings_hash=meta.settings_hash)
    assert meta2 == meta
    for a, b in zip([_hand_map(0, 0), _hand_map(1, 100)], maps, strict=True):
        _assert_same_map(a, b)



def _grow(mp: Map, kf_id: int) -> None:
    """Local mapping's edits on a map: a new keyframe observing old and new points, its
    connections, a culled keyframe and dropped points."""
    rng = np.random.default_rng(9)
    pts = rng.uniform([-3, -2, 5], [3, 2, 12], (40, 3))
    T = np.eye(4)
    T[0, 3] = 0.6
    kf, vis = observing_keyframe(kf_id, T, T, pts, rng, 0.3, CAM)
    kf.map_id = mp.map_id
    mp.add_keyframe(kf)
    old = mp.point_ids()[:25]
    mp.add_observations(kf, np.arange(min(25, len(vis))), old[: min(25, len(vis))])
    new = np.arange(25, len(vis))
    mp.create_points(kf, new, pts[vis[new]])
    mp.update_connections(kf_id)
    mp.erase_keyframe(kf_id - 3)
    mp.erase_points(mp.point_ids()[::7])


def test_a_loaded_map_grows_as_the_original(small_file) -> None:
    """Mapping goes on in a loaded map exactly as in the map it was saved from."""
    path, _ = small_file
    loaded, _ = load_map(path)
    original = _hand_map(1, 100)
    for mp in (original, loaded[1]):
        _grow(mp, 104)
    _assert_same_map(original, loaded[1])
    assert original.n_culled_keyframes == 2 and 104 in loaded[1].keyframes

def test_truncated_files_are_refused(small_file, tmp_path: Path) -> None:
    path, _ = small_file
    data = path.read_bytes()
    for cut in (0, 1, 100, len(data) // 2, len(data) - 1):
        bad = tmp_path / f"cut{cut}.vmap"
        bad.write_bytes(data[:cut])
        _refused(bad, "file")


def test_foreign_files_are_refused(tmp_path: Path) -> None:
    npz = tmp_path / "foreign.npz"
    np.savez(npz, a=np.arange(3))
    _refused(npz, "header")
    npy = tmp_path / "array.npy"
    np.save(npy, np.arange(3))
    _refused(npy, "file")
    text = tmp_path / "notes.txt"
    text.write_text("not a map\n")
    _refused(text, "file")
    with pytest.raises(InputFileError, match="map file not found"):
        load_map(tmp_path / "missing.vmap")


def test_other_format_or_version_is_refused(small_file) -> None:
    path, _ = small_file
    head = _header(path)
    _rewrite(path, header={**head, "format": "orbslam3-atlas"})
    _refused(path, "format")
    _rewrite(path, header={**head, "version": 2})
    _refused(path, "version")
    _rewrite(path, change={"header": np.frombuffer(b"\xff{", np.uint8)})
    _refused(path, "header")



def test_header_of_wrong_types_is_refused(small_file) -> None:
    path, _ = small_file
    head = _header(path)
    for key, bad in (("maps", "two"), ("place_order", ["a"]), ("active_map", True),
                     ("camera", {"fx": 1.0}), ("counts", {"maps": -1})):
        _rewrite(path, header={**head, key: bad})
        _refused(path, key)


def test_damaged_bytes_are_refused(small_file) -> None:
    """A byte flipped inside the compressed arrays: the archive's checksum catches it."""
    path, _ = small_file
    data = bytearray(path.read_bytes())
    with np.load(path, allow_pickle=False) as z:
        assert "pt_pos" in z.files
    at = data.find(b"pt_pos.npy") + 200  # inside that member's compressed data
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(MapFileError) as info:
        load_map(path)
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)

def test_header_disagreeing_with_arrays_is_refused(small_file) -> None:
    path, _ = small_file
    head = _header(path)
    counts = head["counts"]
    _rewrite(path, header={**head, "counts": {**counts, "keyframes": counts["keyframes"] + 1}})
    _refused(path, "map_kf_off")  # the first array whose length the header contradicts
    _rewrite(path, header={**head, "counts": {**counts, "points": counts["points"] - 1}})
    _refused(path, "map_pt_off")
    _rewrite(path, header={**head, "active_map": 7})
    _refused(path, "active_map")


def test_arrays_pointing_nowhere_are_refused(small_file) -> None:
    path, _ = small_file
    with np.load(path, allow_pickle=False) as z:
        orig = {k: z[k] for k in z.files}
    cases = {
        "obs_pt": lambda a: a + len(orig["pt_pos"]),
        "ft_point": lambda a: np.where(a >= 0, a + 10_000, a),
        "par_parent": lambda a: a + 555,
        "kf_T_cw": lambda a: a * np.nan,
        "kf_id": lambda a: np.zeros_like(a),
    }
    for name, bad in cases.items():
        _rewrite(path, change={**orig, name: bad(orig[name])})
        _refused(path, name)


def test_another_camera_or_settings_is_refused(small_file) -> None:
    path, meta = small_file
    _refused(path, "camera.fx", expect_camera=dataclasses.replace(CAM, fx=CAM.fx * 1.01))
    _refused(path, "camera.width", expect_camera=dataclasses.replace(CAM, width=640))
    other = settings_hash(dataclasses.replace(Settings(), n_features=999))
    assert other != meta.settings_hash
    err = _refused(path, "settings_hash", expect_settings_hash=other)
    assert meta.settings_hash in str(err) and other in str(err)


def test_another_vocabulary_is_refused(tmp_path: Path) -> None:
    """BoWs saved with one vocabulary are not attached under another."""
    vocab = Vocabulary.default()
    mp = _hand_map(0, 0)
    path = tmp_path / "v.vmap"
    meta = MapMeta(CAM, "x", vocabulary=vocabulary_id(vocab))
    save_map(path, [mp], meta, vocabulary=vocab)
    other = Vocabulary(vocab.node_desc, vocab.children, vocab.node_level, vocab.node_word,
                       vocab.idf * 2.0, vocab.k, vocab.levels)
    _refused(path, "vocabulary", vocabulary=other)
    loaded, _ = load_map(path, vocabulary=vocab)
    assert all(kf.bow_cache[0] is vocab for kf in loaded[0].keyframes.values())


def test_save_refuses_what_it_cannot_describe(tmp_path: Path) -> None:
    mp = _hand_map(0, 0)
    with pytest.raises(MapFileError, match="active_map"):
        save_map(tmp_path / "a.vmap", [mp], MapMeta(CAM, "x", active_map=3))
    with pytest.raises(MapFileError, match="maps"):
        save_map(tmp_path / "b.vmap", [], MapMeta(CAM, "x"))
    assert not list(tmp_path.iterdir())  # nothing half-written

