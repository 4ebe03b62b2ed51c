"""The ORB vocabulary on trees small enough to work out by hand: descent to a word (a word's
own descriptor maps to itself, a leaf above the last level keeps its features), the node at a
chosen level, TF-IDF with a zero-idf word, IDF from training images counted by hand, the
k-majority centre, the L1 score on a hand-computed pair, the constructor's and file reader's
checks, and descriptors gathered from a generated KITTI folder.

(``test_place_index.py`` covers training on clustered data, the TF-IDF of a trained tree, the
score's definition, save/load round trips and the keyframe cache.)"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from vslam.errors import FormatError
from vslam.slam.places.vocabulary import (
    BowVector,
    PlaceIndexError,
    Vocabulary,
    bow_score,
    descriptors_from_sequences,
)


def packed(first_ones: int, last_ones: int = 0) -> NDArray[np.uint8]:
    """A 256-bit descriptor with its first ``first_ones`` and last ``last_ones`` bits set."""
    bits = np.zeros(256, np.uint8)
    bits[:first_ones] = 1
    if last_ones:
        bits[-last_ones:] = 1
    return np.packbits(bits)


#: Leaf descriptors of the hand tree (k = 2, two levels): L3 = 0 bits set, L4 = first 32,
#: L5 = all 256, L6 = last 224 (first 32 clear). Inner nodes: N1 = zeros, N2 = ones.
L3, L4, L5, L6 = packed(0), packed(32), packed(256), packed(0, 224)


def hand_tree(idf: tuple[float, ...] = (math.log(2), 0.0, math.log(4), math.log(4 / 3))
              ) -> Vocabulary:
    """Root 0 -> {1, 2}; 1 -> {3, 4}; 2 -> {5, 6}; leaves 3..6 are words 0..3."""
    node_desc = np.vstack([packed(0), packed(0), packed(256), L3, L4, L5, L6])
    children = np.array([[1, 2], [3, 4], [5, 6], [-1, -1], [-1, -1], [-1, -1], [-1, -1]],
                        np.int32)
    level = np.array([0, 1, 1, 2, 2, 2, 2], np.int16)
    word = np.array([-1, -1, -1, 0, 1, 2, 3], np.int32)
    return Vocabulary(node_desc, children, level, word, np.array(idf), 2, 2)


def flip(d: NDArray[np.uint8], cols: list[int]) -> NDArray[np.uint8]:
    bits = np.unpackbits(d)
    bits[cols] ^= 1
    return np.packbits(bits)


def test_hand_tree_lookup_descends_to_the_nearest_child_at_each_level() -> None:
    """Each leaf's descriptor maps to its own word; with a few bits flipped it still does
    (distances worked out from the bit counts); node ids at level 1 are the parents, at level
    2 the leaves, at level 0 the root."""
    v = hand_tree()
    desc = np.vstack([L3, L4, L5, L6, flip(L4, [0, 1, 200]), flip(L6, [5, 6, 7, 8, 250])])
    words, at1 = v.lookup(desc, node_level=1)
    # flip(L4): 30 of the first 32 bits set plus bit 200 (31 bits) -> N1 (31 away; N2 225),
    # then L4 (3 away) over L3 (31); flip(L6): bits 5..8 set, bit 250 cleared (227 bits) ->
    # N2 (29 away; N1 227), then L6 (5 away) over L5 (29).
    np.testing.assert_array_equal(words, [0, 1, 2, 3, 1, 3])
    np.testing.assert_array_equal(at1, [1, 1, 2, 2, 1, 2])
    np.testing.assert_array_equal(v.lookup(desc, node_level=2)[1], [3, 4, 5, 6, 4, 6])
    np.testing.assert_array_equal(v.lookup(desc, node_level=0)[1], np.zeros(6))
    assert v.n_words == 4


def test_a_leaf_above_the_last_level_keeps_its_features() -> None:
    """Node 2 has no children: descriptors near it stop there and get its word."""
    node_desc = np.vstack([packed(0), packed(0), packed(256), L3, L4])
    children = np.array([[1, 2], [3, 4], [-1, -1], [-1, -1], [-1, -1]], np.int32)
    v = Vocabulary(node_desc, children, np.array([0, 1, 1, 2, 2], np.int16),
                   np.array([-1, -1, 0, 1, 2], np.int32), np.ones(3), 2, 2)
    words, at2 = v.lookup(np.vstack([L5, L6, L4]), node_level=2)
    np.testing.assert_array_equal(words, [0, 0, 2])
    np.testing.assert_array_equal(at2, [2, 2, 4])


def test_transform_weights_by_hand_and_drops_zero_idf_words() -> None:
    """[L3, L3, L4, L5, L5, L5] with idf (ln 2, 0, ln 4, ·): tf·idf = (2/6·ln 2, 0, 3/6·ln 4),
    the zero-weight word is left out and the rest sum to 1; no descriptors: an empty vector."""
    v = hand_tree()
    bow, nodes = v.transform(np.vstack([L3, L3, L4, L5, L5, L5]), node_level=1)
    w0, w2 = 2 / 6 * math.log(2), 3 / 6 * math.log(4)
    np.testing.assert_array_equal(bow.words, [0, 2])
    np.testing.assert_allclose(bow.weights, [w0 / (w0 + w2), w2 / (w0 + w2)], rtol=1e-12)
    assert bow.words.dtype == np.int32 and len(bow) == 2
    np.testing.assert_array_equal(nodes, [1, 1, 1, 2, 2, 2])
    empty, nodes0 = v.transform(np.zeros((0, 32), np.uint8))
    assert len(empty) == 0 and nodes0.shape == (0,)


def test_bow_score_on_a_hand_pair() -> None:
    """a = {1: .5, 3: .5}, b = {3: .25, 4: .75}: Σ min = .25 = 1 − |a − b|₁/2 (|a−b|₁ = 1.5);
    disjoint vectors score 0."""
    a = BowVector(np.array([1, 3], np.int32), np.array([0.5, 0.5]))
    b = BowVector(np.array([3, 4], np.int32), np.array([0.25, 0.75]))
    c = BowVector(np.array([7], np.int32), np.array([1.0]))
    assert bow_score(a, b) == pytest.approx(0.25) == pytest.approx(1 - 1.5 / 2)
    assert bow_score(a, c) == 0.0


def _groups(rng: np.random.Generator) -> tuple[NDArray[np.uint8], NDArray[np.int64],
                                                NDArray[np.uint8]]:
    """Three random centres; group A (5 members), B (3), C (2), each member the centre with
    two bits flipped, no bit flipped in more than two members of a group."""
    centres = rng.integers(0, 256, (3, 32), dtype=np.uint8)
    labels = np.array([0] * 5 + [1] * 3 + [2] * 2)
    cols = rng.permutation(256)[: 2 * len(labels)].reshape(-1, 2)  # all flips distinct
    desc = np.vstack([flip(centres[g], list(c)) for g, c in zip(labels, cols, strict=True)])
    return desc, labels, centres


def test_training_idf_counts_images_per_word_by_hand() -> None:
    """k = 3, one level: the three groups become the three words. Images A {0,1,2}, B {0},
    C {1,3} of 4: idf = ln(4/3), ln 4, ln 2. Without image ids each descriptor is an image:
    ln(10/5), ln(10/3), ln(10/2). A's word descriptor is A's centre (the bitwise majority of
    five members that each differ in two private bits), and it maps to its own word."""
    desc, labels, centres = _groups(np.random.default_rng(0))
    image_ids = np.array([0, 0, 1, 2, 2, 0, 0, 0, 1, 3])
    v = Vocabulary.train(desc, k=3, levels=1, seed=0, image_ids=image_ids)
    words, _ = v.lookup(desc)
    word_of = [int(words[labels == g][0]) for g in range(3)]
    for g in range(3):
        assert (words[labels == g] == word_of[g]).all()
    assert sorted(word_of) == [0, 1, 2] and v.n_words == 3
    np.testing.assert_allclose(v.idf[word_of], [math.log(4 / 3), math.log(4), math.log(2)],
                               rtol=1e-12)
    leaf_a = int(np.flatnonzero(v.node_word == word_of[0])[0])
    np.testing.assert_array_equal(v.node_desc[leaf_a], centres[0])
    assert v.lookup(v.node_desc[leaf_a][None])[0][0] == word_of[0]
    v1 = Vocabulary.train(desc, k=3, levels=1, seed=0)
    w1 = v1.lookup(desc)[0]
    np.testing.assert_allclose(
        v1.idf[[int(w1[labels == g][0]) for g in range(3)]],
        [math.log(10 / 5), math.log(10 / 3), math.log(10 / 2)], rtol=1e-12)


def test_training_and_constructor_reject_inconsistent_input() -> None:
    """Fewer descriptors than k, image ids of the wrong length, and flat arrays that do not
    form a tree (idf length, child index out of range) are PlaceIndexErrors; BowVector
    rejects unequal words/weights."""
    d = np.zeros((4, 32), np.uint8)
    with pytest.raises(PlaceIndexError, match="at least k=5"):
        Vocabulary.train(d, k=5)
    with pytest.raises(PlaceIndexError, match="image_ids"):
        Vocabulary.train(d, k=2, image_ids=np.zeros(3, np.int64))
    v = hand_tree()
    with pytest.raises(PlaceIndexError, match="inconsistent"):
        Vocabulary(v.node_desc, v.children, v.node_level, v.node_word, np.ones(3), 2, 2)
    bad_children = v.children.copy()
    bad_children[1, 1] = 7
    with pytest.raises(PlaceIndexError, match="inconsistent"):
        Vocabulary(v.node_desc, bad_children, v.node_level, v.node_word, v.idf, 2, 2)
    with pytest.raises(PlaceIndexError, match="equal-length"):
        BowVector(np.array([1, 2], np.int32), np.array([1.0]))


def test_load_rejects_another_format_version_and_missing_arrays(tmp_path: Path) -> None:
    """A saved tree with its version changed, or an .npz without the tree arrays, is a
    FormatError naming the file; a hand tree saved into a new folder loads back equal."""
    v = hand_tree()
    path = tmp_path / "new" / "sub" / "v.npz"
    v.save(path)
    back = Vocabulary.load(path)
    for name in ("node_desc", "children", "node_level", "node_word", "idf"):
        np.testing.assert_array_equal(getattr(back, name), getattr(v, name))
    with np.load(path) as z:
        arrays = dict(z)
    arrays["version"] = np.array(2)
    np.savez(tmp_path / "v2.npz", **arrays)
    with pytest.raises(FormatError, match=r"v2\.npz.*version 2"):
        Vocabulary.load(tmp_path / "v2.npz")
    np.savez(tmp_path / "other.npz", version=np.array(1), x=np.zeros(3))
    with pytest.raises(FormatError, match=r"other\.npz: not a vocabulary"):
        Vocabulary.load(tmp_path / "other.npz")


def test_descriptors_from_a_generated_kitti_folder(tmp_path: Path) -> None:
    """5 textured 300×250 stereo pairs (8 pyramid levels need >= 240 px), every 2nd frame,
    at most 2 frames, left and right: images 0L, 0R, 2L, 2R get ids 0..3 in that order, each
    with the project extractor's descriptors of that image; a second source continues the
    ids."""
    from vslam.slam.frontend.features import OrbExtractor, OrbParams

    seq = tmp_path / "sequences" / "00"
    rng = np.random.default_rng(1)
    images = {}
    for cam in ("image_0", "image_1"):
        (seq / cam).mkdir(parents=True)
        for i in range(5):
            img = cv2.GaussianBlur(rng.integers(0, 256, (250, 300), dtype=np.uint8), (3, 3), 0)
            cv2.imwrite(str(seq / cam / f"{i:06d}.png"), img)
            images[cam, i] = img
    (seq / "calib.txt").write_text("P0: 100 0 150 0 0 100 125 0 0 0 1 0\n"
                                   "P1: 100 0 150 -30 0 100 125 0 0 0 1 0\n")
    (seq / "times.txt").write_text("".join(f"{0.1 * i}\n" for i in range(5)))
    uri = f"kitti:{tmp_path}#00"
    desc, ids = descriptors_from_sequences([uri], max_frames_per_source=2, stride=2,
                                           n_features=150, use_right=True)
    ex = OrbExtractor(OrbParams(n_features=150), (250, 300))
    try:
        want = [np.asarray(ex.extract(images[c, i]).descriptors, np.uint8)
                for i in (0, 2) for c in ("image_0", "image_1")]
    finally:
        ex.close()
    assert all(len(w) > 20 for w in want)
    np.testing.assert_array_equal(ids, np.repeat(np.arange(4), [len(w) for w in want]))
    np.testing.assert_array_equal(desc, np.vstack(want))
    d2, ids2 = descriptors_from_sequences([uri, uri], max_frames_per_source=1, n_features=150)
    np.testing.assert_array_equal(ids2, np.repeat([0, 1], len(want[0])))
    np.testing.assert_array_equal(d2, np.vstack([want[0], want[0]]))
