"""vslam.slam.backend.keyframe_db: relocalisation candidates by ORB-SLAM's rules, on keyframes
whose bags of words are set by hand.

A one-level vocabulary of 8 words (the words' own descriptors as the features, IDF 1) makes
every bag of words and every DBoW2 L1 score (the sum of the minimum weights) hand-computable.
Query: words 0–3 once each (weights ¼). Keyframes: A = words 0–3 (score 1.0, 4 common words);
B = 0, 1, 2, 3, 3 (weights .2 .2 .2 .4: score .85, 4 common); C = 0–7 (⅛ each: score .5, 4
common); D = word 0 only (1 common word < 0.8·4); E = words 4, 5 (none in common).
The ORB-SLAM rules (KeyFrameDatabase::DetectRelocalizationCandidates) then give the expected
lists below by hand. Relocalisation through a full system is in tests/slam/backend/
test_local_mapping.py, the place index's loaded copy in test_map_io.py.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from vslam.slam.backend.keyframe_db import KeyframeDatabase
from vslam.slam.backend.map import KeyFrame, Map
from vslam.slam.frontend.frame import Pyramid
from vslam.slam.places.vocabulary import BowVector, Vocabulary
from vslam.slam.settings import Settings

W = 8
_RNG = np.random.default_rng(0)
#: The words' descriptors: random, so any two differ in ~128 of 256 bits.
WORDS = _RNG.integers(0, 256, (W, 32), dtype=np.uint8)


def _vocab() -> Vocabulary:
    """Root with W leaf children; leaf i is word i; IDF 1 (plain term frequencies)."""
    node_desc = np.vstack([np.zeros((1, 32), np.uint8), WORDS])
    children = np.full((W + 1, W), -1, np.int32)
    children[0] = np.arange(1, W + 1)
    node_word = np.concatenate([[-1], np.arange(W)]).astype(np.int32)
    return Vocabulary(node_desc, children, np.array([0] + [1] * W, np.int16), node_word,
                      np.ones(W), W, 1)


def _kf(kf_id: int, words: list[int]) -> KeyFrame:
    """A keyframe whose features are exactly the descriptors of ``words``."""
    n = len(words)
    return KeyFrame(id=kf_id, frame_index=kf_id, timestamp=float(kf_id), T_cw=np.eye(4),
                    xy=np.zeros((n, 2)), octave=np.zeros(n, np.int32),
                    angle=np.zeros(n, np.float32), descriptors=WORDS[words].copy(),
                    u_right=np.full(n, -1.0), depth=np.full(n, -1.0),
                    point_ids=np.full(n, -1, np.int64))


A, B, C, D, E = 1, 2, 3, 4, 5
KF_WORDS = {A: [0, 1, 2, 3], B: [0, 1, 2, 3, 3], C: list(range(8)), D: [0], E: [4, 5]}
QUERY = WORDS[[0, 1, 2, 3]]


def _setup(covis: tuple[tuple[int, int], ...] = ()) -> tuple[KeyframeDatabase, Map]:
    """Database and map of keyframes A–E, with the given covisibility edges (weight 30)."""
    db = KeyframeDatabase(_vocab())
    mp = Map(Pyramid.from_settings(Settings()), capacity=4)
    for k, words in KF_WORDS.items():
        kf = _kf(k, words)
        mp.add_keyframe(kf)
        db.add(kf)
    for a, b in covis:
        mp.covis[a][b] = mp.covis[b][a] = 30
    return db, mp


def test_hand_vocabulary_gives_the_hand_scores() -> None:
    """The premise: the bags of words and L1 scores are the ones the docstring computes."""
    db, _ = _setup()
    bow, _ = db.vocab.transform(QUERY)
    np.testing.assert_array_equal(bow.words, [0, 1, 2, 3])
    np.testing.assert_allclose(bow.weights, 0.25)
    score, common = db.index.scores(bow)
    rows, _ = db.index.row_keyframes()
    got = dict(zip(rows.tolist(), zip(score.tolist(), common.tolist(), strict=True),
                   strict=True))
    want = {A: (1.0, 4), B: (0.85, 4), C: (0.5, 4), D: (0.25, 1), E: (0.0, 0)}
    for k, (s, c) in want.items():
        assert got[k][0] == pytest.approx(s, abs=1e-12) and got[k][1] == c, k


def test_groups_below_three_quarters_of_the_best_are_dropped() -> None:
    """No covisibility: each keyframe is its own group; best 1.0, so A (1.0) and B (.85) stay,
    C (.5 < .75) goes, D has too few common words (1 < 0.8·4), E none: [A, B]."""
    db, mp = _setup()
    assert db.candidates(mp, QUERY) == [A, B]
    assert db.candidates(mp, QUERY, top=1) == [A]


def test_a_group_is_represented_by_its_best_keyframe() -> None:
    """B–C covisible: B's group scores .85 + .5 = 1.35 (best keyframe B), A's alone 1.0 <
    .75·1.35, so B comes first and A is not a candidate."""
    db, mp = _setup(covis=((B, C),))
    got = db.candidates(mp, QUERY)
    assert got[0] == B and A not in got
    assert set(got) <= {B, C}
    # A–C covisible instead: A's group 1.5 (represented by A), B alone .85 < 1.125
    db, mp = _setup(covis=((A, C),))
    got = db.candidates(mp, QUERY)
    assert got[0] == A and B not in got and set(got) <= {A, C}


def test_only_live_keyframes_of_the_map_are_candidates() -> None:
    """A removed keyframe, or one of another map, is never returned, and does not set the
    common-word bar either: with A out of the map, B (4 words) is the best again."""
    db, mp = _setup()
    db.remove(A)
    assert db.candidates(mp, QUERY) == [B]
    db, mp = _setup()
    del mp.keyframes[A]  # indexed, but in another map
    assert db.candidates(mp, QUERY) == [B]
    # a keyframe of another map sharing more words does not raise the 0.8 bar: query words
    # 0–4, X (other map) shares 5, D2 (this map) 3 ≥ 0.8·3 but < 0.8·5
    db = KeyframeDatabase(_vocab())
    mp = Map(Pyramid.from_settings(Settings()), capacity=4)
    x, d2 = _kf(10, [0, 1, 2, 3, 4]), _kf(11, [0, 1, 2])
    db.add(x)
    db.add(d2)
    mp.add_keyframe(d2)
    assert db.candidates(mp, WORDS[[0, 1, 2, 3, 4]]) == [11]


def test_nothing_to_query_gives_no_candidates() -> None:
    """An empty database, no descriptors, or words no keyframe has: []. Every query is timed."""
    empty = KeyframeDatabase(_vocab())
    _, mp = _setup()
    assert empty.candidates(mp, QUERY) == [] and len(empty) == 0
    db, mp = _setup()
    assert db.candidates(mp, np.zeros((0, 32), np.uint8)) == []
    assert db.candidates(mp, WORDS[[6, 7]]) == [C]  # only C has words 6, 7
    db.remove(C)
    assert db.candidates(mp, WORDS[[6, 7]]) == []
    assert len(db.query_ms) == 3 and len(empty.query_ms) == 1
    assert all(t >= 0.0 for t in db.query_ms)


def test_add_uses_the_given_bag_of_words_and_words_caches_it() -> None:
    """``add(kf, bow)`` indexes ``bow`` as given; ``words(kf)`` is the vocabulary's transform
    of the keyframe's descriptors, kept on the keyframe."""
    db = KeyframeDatabase(_vocab())
    kf = _kf(7, [1, 1, 2])
    bow = db.words(kf)
    np.testing.assert_array_equal(bow.words, [1, 2])
    np.testing.assert_allclose(bow.weights, [2 / 3, 1 / 3])
    assert kf.bow_cache is not None and kf.bow_cache[1] is bow and db.words(kf) is bow
    other = BowVector(np.array([5], np.int32), np.array([1.0]))
    db.add(kf, other)
    assert len(db) == 1 and 7 in db.index and db.index.bow(7) is other
    db.remove(7)
    assert len(db) == 0


def test_default_database_uses_the_package_vocabulary(monkeypatch: pytest.MonkeyPatch,
                                                      caplog: pytest.LogCaptureFixture) -> None:
    """``default()`` indexes over the shipped vocabulary; without one it warns and gives None
    (relocalisation then falls back to brute force)."""
    db = KeyframeDatabase.default()
    assert db is not None and db.index.n_words == Vocabulary.default().n_words
    assert len(db) == 0

    def missing() -> Vocabulary:
        raise OSError("vocab_default.npz: no such file")

    monkeypatch.setattr(Vocabulary, "default", staticmethod(missing))
    with caplog.at_level(logging.WARNING, logger="vslam.slam.backend.keyframe_db"):
        assert KeyframeDatabase.default() is None
    assert "no vocabulary for relocalisation" in caplog.text and "no such file" in caplog.text


def test_fill_up_takes_the_kept_groups_members_by_score_and_never_a_dropped_group() -> None:
    """A–B and B–C covisible: A's group {A, B} 1.85 and B's {B, A, C} 2.35 are both
    represented by A (kept); C's {C, B} 1.35 (best B) < 0.75·2.35 is dropped as a group, but B
    and C are members of a kept group, so the fill-up lists B (.85) before C (.5). With D–E
    covisible too, nothing changes: D and E are not candidates (too few common words)."""
    db, mp = _setup(covis=((A, B), (B, C)))
    assert db.candidates(mp, QUERY) == [A, B, C]
    assert db.candidates(mp, QUERY, top=2) == [A, B]
    db, mp = _setup(covis=((A, B), (B, C), (D, E)))
    assert db.candidates(mp, QUERY) == [A, B, C]


def test_fill_up_skips_members_of_dropped_groups_only() -> None:
    """No covisibility: A (1.0) and B (.85) are kept groups, C (.5 < .75) a dropped one; the
    fill-up has no kept group's other member to add, so C stays out: [A, B]."""
    db, mp = _setup()
    assert db.candidates(mp, QUERY, top=5) == [A, B]
