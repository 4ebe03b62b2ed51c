"""Place index: Hamming kernels, vocabulary training/lookup, TF-IDF, inverted-file scores."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from vslam.cli.main import main
from vslam.errors import FormatError, InputFileError
from vslam.slam.places.place_index import PlaceIndex
from vslam.slam.places.vocabulary import (
    BowVector,
    PlaceIndexError,
    Vocabulary,
    bow_score,
    descriptors_from_sequences,
    hamming_matrix,
    hamming_pairs,
)


def naive_hamming(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> NDArray[np.int64]:
    return np.unpackbits(a[:, None, :] ^ b[None, :, :], axis=2).sum(axis=2)


def clustered_descriptors(
    rng: np.random.Generator, n_centres: int, per: int, flips: int
) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """Descriptors scattered around random centres by ``flips`` bit flips, with labels."""
    centres = np.unpackbits(rng.integers(0, 256, (n_centres, 32), dtype=np.uint8), axis=1)
    labels = np.repeat(np.arange(n_centres), per)
    bits = centres[labels].copy()
    cols = np.argsort(rng.random(bits.shape), axis=1)[:, :flips]
    np.put_along_axis(bits, cols, 1 - np.take_along_axis(bits, cols, axis=1), axis=1)
    return np.packbits(bits, axis=1), labels


def dense(b: BowVector, n: int) -> NDArray[np.float64]:
    v = np.zeros(n)
    v[b.words] = b.weights
    return v


@pytest.fixture(scope="module")
def vocab() -> Vocabulary:
    rng = np.random.default_rng(0)
    desc, labels = clustered_descriptors(rng, 60, 40, 8)
    return Vocabulary.train(desc, k=6, levels=3, seed=1, image_ids=labels % 20)


def test_hamming_kernels_match_bit_counting() -> None:
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (30, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (20, 32), dtype=np.uint8)
    ref = naive_hamming(a, b)
    np.testing.assert_array_equal(hamming_matrix(a, b), ref)
    np.testing.assert_array_equal(hamming_pairs(a[:20], b), np.diag(ref[:20]))


def test_vocabulary_words_follow_the_clusters(vocab: Vocabulary) -> None:
    rng = np.random.default_rng(0)
    desc, labels = clustered_descriptors(rng, 60, 40, 8)
    assert vocab.n_words <= 6**3
    words, nodes = vocab.lookup(desc, node_level=1)
    # Words do not mix clusters (a word's descriptors come from one cluster), and every cluster
    # has its own majority word. (A cluster may be split over a few words: 216 words > 60.)
    word_purity = [
        np.bincount(labels[words == w]).max() / (words == w).sum() for w in np.unique(words)
    ]
    assert np.mean(word_purity) > 0.98
    majority = {int(np.bincount(words[labels == c]).argmax()) for c in range(60)}
    assert len(majority) == 60
    # Node ids at level 1 are children of the root; the word's leaf lies under that node.
    assert set(nodes.tolist()) <= set(vocab.children[0][vocab.children[0] >= 0].tolist())
    # Greedy descent matches an independent step-by-step descent for a few descriptors.
    for d, w in zip(desc[:25], words[:25], strict=True):
        node = 0
        while (vocab.children[node] >= 0).any():
            ch = vocab.children[node][vocab.children[node] >= 0]
            node = int(ch[np.argmin(naive_hamming(d[None], vocab.node_desc[ch])[0])])
        assert vocab.node_word[node] == w


def test_bow_is_l1_normalised_tfidf(vocab: Vocabulary) -> None:
    rng = np.random.default_rng(2)
    desc, _ = clustered_descriptors(rng, 10, 30, 8)
    bow, nodes = vocab.transform(desc)
    assert nodes.shape == (300,)
    assert bow.weights.sum() == pytest.approx(1.0)
    assert (bow.weights > 0).all() and (np.diff(bow.words) > 0).all()
    # Independent TF-IDF: tf = n_w / n, weight = tf * idf, L1-normalised.
    words, _ = vocab.lookup(desc)
    counts = np.bincount(words, minlength=vocab.n_words)
    w = counts / len(words) * vocab.idf
    w /= w.sum()
    np.testing.assert_allclose(dense(bow, vocab.n_words), w, atol=1e-12)


def test_l1_score_definition(vocab: Vocabulary) -> None:
    rng = np.random.default_rng(3)
    a, _ = clustered_descriptors(rng, 10, 30, 8)
    b, _ = clustered_descriptors(rng, 10, 30, 8)
    va, vb = vocab.transform(a)[0], vocab.transform(b)[0]
    expect = 1.0 - 0.5 * np.abs(dense(va, vocab.n_words) - dense(vb, vocab.n_words)).sum()
    assert bow_score(va, vb) == pytest.approx(expect)
    assert bow_score(va, va) == pytest.approx(1.0)
    assert bow_score(va, vb) == pytest.approx(bow_score(vb, va))


def test_place_index_scores_equal_pairwise_scores(vocab: Vocabulary) -> None:
    rng = np.random.default_rng(4)
    bows = [vocab.transform(clustered_descriptors(rng, 8, 20, 10)[0])[0] for _ in range(40)]
    index = PlaceIndex(vocab.n_words, merge_fraction=0.1)
    for i, b in enumerate(bows):
        index.add(100 + i, b)
    index.remove(105)
    q = bows[7]
    res = index.query(q, exclude={107})
    got = dict(res)
    assert 105 not in got and 107 not in got
    for i, b in enumerate(bows):
        if 100 + i in got:
            assert got[100 + i] == pytest.approx(bow_score(q, b))
    assert [s for _, s in res] == sorted((s for _, s in res), reverse=True)
    top = index.query(q, top=3)
    assert [k for k, _ in top] == [k for k, _ in index.query(q)[:3]]
    assert top[0] == (107, pytest.approx(1.0))
    assert all(s >= 0.2 for _, s in index.query(q, min_score=0.2))


def test_scores_are_the_same_across_merges_of_the_inverted_file() -> None:
    """Enough keyframes that pending entries are merged several times (>= 20,000 entries):
    every row's score and shared-word count equal the pairwise definitions, whether the row is
    merged or pending, and removed keyframes vanish at the merge."""
    vocab = Vocabulary.default()
    rng = np.random.default_rng(11)
    leaf = vocab.node_desc[vocab.node_word >= 0]
    bows = []
    for _ in range(120):
        d = leaf[rng.integers(0, len(leaf), 400)]
        bows.append(vocab.transform(d)[0])
    index = PlaceIndex(vocab.n_words)
    for i, b in enumerate(bows):
        index.add(i, b)
        if i == 30:
            index.remove(3)
    assert index.merged_entries > 20_000 and index.pending_entries > 0  # both parts in use
    q = vocab.transform(leaf[rng.integers(0, len(leaf), 400)])[0]
    score, common = index.scores(q)
    ids, alive = index.row_keyframes()
    for r, k in enumerate(ids.tolist()):
        if not alive[r]:
            continue
        assert score[r] == pytest.approx(bow_score(q, bows[k]), abs=1e-12)
        assert common[r] == len(np.intersect1d(q.words, bows[k].words))
    assert 3 not in dict(index.query(q))


def random_bow(rng: np.random.Generator, n_words: int, n: int, p: NDArray[np.float64]) -> BowVector:
    """``n`` distinct words drawn with probabilities ``p`` (a few frequent words, as in real
    images), random positive weights normalised to sum 1."""
    words = np.sort(rng.choice(n_words, size=n, replace=False, p=p)).astype(np.int32)
    w = rng.random(n) + 1e-3
    return BowVector(words, w / w.sum())


def brute_force(
    q: BowVector, kfs: dict[int, BowVector], n_words: int
) -> dict[int, tuple[float, int]]:
    """Per keyframe (sum of min of the dense weight vectors, shared-word count), computed on
    dense vectors independently of the inverted file."""
    dq = dense(q, n_words)
    out = {}
    for k, b in kfs.items():
        db = dense(b, n_words)
        out[k] = (float(np.minimum(dq, db).sum()), int(((dq > 0) & (db > 0)).sum()))
    return out


def check_against_brute_force(
    index: PlaceIndex, q: BowVector, kfs: dict[int, BowVector], n_words: int
) -> None:
    """Every live keyframe's score and shared-word count equal the dense reference; dead rows
    never surface in query(); query() orders and filters like a sort of the reference."""
    ref = brute_force(q, kfs, n_words)
    score, common = index.scores(q)
    ids, alive = index.row_keyframes()
    assert sorted(ids[alive].tolist()) == sorted(kfs)
    for r in np.flatnonzero(alive).tolist():
        s_ref, c_ref = ref[int(ids[r])]
        assert score[r] == pytest.approx(s_ref, rel=0, abs=1e-12)
        assert common[r] == c_ref
    # Each stored entry of a query word is read once and counted once, dead rows included.
    assert index.entries_touched(q) == int(common.sum())
    exclude = set(list(kfs)[:3])
    got = index.query(q, exclude=exclude, min_score=0.05, top=7, min_common_words=3)
    want = sorted(
        ((k, s) for k, (s, c) in ref.items() if k not in exclude and c >= 3 and s >= 0.05),
        key=lambda kv: -kv[1],
    )[:7]
    assert [k for k, _ in got] == [k for k, _ in want]  # random weights: no ties
    np.testing.assert_allclose([s for _, s in got], [s for _, s in want], rtol=0, atol=1e-12)


def test_scores_equal_a_dense_brute_force_through_adds_removes_and_merges() -> None:
    """Random bag-of-words vectors (Zipf-like word frequencies, so some postings are long) go
    through adds, removals, re-adds of the same id and several merges of the pending part;
    after each phase every score and shared-word count equals the dense reference."""
    rng = np.random.default_rng(21)
    n_words = 3000
    p = 1.0 / np.arange(1, n_words + 1) ** 0.8
    p = rng.permutation(p / p.sum())
    index = PlaceIndex(n_words)
    queries = [random_bow(rng, n_words, 250, p) for _ in range(3)]
    empty = BowVector(np.zeros(0, np.int32), np.zeros(0))
    queries.append(empty)
    score, common = index.scores(queries[0])
    assert score.shape == common.shape == (0,) and index.query(queries[0]) == []
    kfs: dict[int, BowVector] = {999: empty}  # a keyframe without words scores 0
    index.add(999, empty)
    merges, saw_pending = 0, False
    for step in range(260):
        kf = int(rng.integers(0, 220))  # ids repeat: re-adding replaces the old vector
        kfs[kf] = random_bow(rng, n_words, int(rng.integers(1, 400)), p)
        pending_before = index.pending_entries
        index.add(kf, kfs[kf])
        merges += index.pending_entries < pending_before
        if step % 7 == 3:  # remove a live keyframe (merged or still pending)
            gone = int(rng.choice(list(kfs)))
            index.remove(gone)
            del kfs[gone]
        if step % 40 == 39:
            saw_pending |= index.pending_entries > 0 and index.merged_entries > 0
            for q in queries:
                check_against_brute_force(index, q, kfs, n_words)
    assert merges >= 2 and saw_pending  # both parts and the merge were exercised
    own = next(k for k, b in kfs.items() if len(b))
    for q in [*queries, kfs[own]]:
        check_against_brute_force(index, q, kfs, n_words)
    assert dict(index.query(kfs[own]))[own] == pytest.approx(1.0, abs=1e-12)
    assert index.query(queries[-1]) == []  # no shared word, nothing returned


def test_merge_drops_removed_keyframes_and_keeps_every_live_entry() -> None:
    """The pending part is merged once it exceeds 20,000 entries: with 300 words per keyframe
    that is at the 67th add. Each merge leaves exactly the live keyframes' entries (removed
    ones, pending or merged, are dropped) and scores still equal the dense reference."""
    rng = np.random.default_rng(22)
    n_words = 1000
    p = np.full(n_words, 1.0 / n_words)
    index = PlaceIndex(n_words)
    kfs: dict[int, BowVector] = {}
    q = random_bow(rng, n_words, 300, p)

    def add(ids: range) -> None:
        for k in ids:
            kfs[k] = random_bow(rng, n_words, 300, p)
            index.add(k, kfs[k])

    def remove(ids: tuple[int, ...]) -> None:
        for k in ids:
            index.remove(k)
            del kfs[k]

    add(range(60))
    assert (index.merged_entries, index.pending_entries) == (0, 18_000)
    remove((0, 5, 59))  # removed while pending
    check_against_brute_force(index, q, kfs, n_words)
    add(range(60, 67))  # the 67th add makes 20,100 pending entries: merge
    assert (index.merged_entries, index.pending_entries) == (64 * 300, 0)
    check_against_brute_force(index, q, kfs, n_words)
    remove((10, 20))  # removed after the merge
    add(range(100, 166))
    assert index.pending_entries == 66 * 300 and index.merged_entries == 64 * 300
    check_against_brute_force(index, q, kfs, n_words)
    add(range(166, 167))  # second merge
    assert (index.merged_entries, index.pending_entries) == (129 * 300, 0)
    assert index.merged_entries == sum(len(b) for b in kfs.values())
    check_against_brute_force(index, q, kfs, n_words)
    _, common = index.scores(q)
    ids, alive = index.row_keyframes()
    assert not alive[np.isin(ids, [0, 5, 59, 10, 20])].any()
    assert (common[~alive] == 0).all()  # their entries are gone, not just hidden


def test_vocabulary_save_load_roundtrip(vocab: Vocabulary, tmp_path: Path) -> None:
    path = tmp_path / "v.npz"
    vocab.save(path)
    other = Vocabulary.load(path)
    rng = np.random.default_rng(5)
    d = rng.integers(0, 256, (100, 32), dtype=np.uint8)
    np.testing.assert_array_equal(vocab.lookup(d)[0], other.lookup(d)[0])
    np.testing.assert_array_equal(vocab.idf, other.idf)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(FormatError, match=r"bad\.npz"):
        Vocabulary.load(tmp_path / "bad.npz")
    with pytest.raises(InputFileError, match=r"missing\.npz"):
        Vocabulary.load(tmp_path / "missing.npz")


def test_default_vocabulary_ships_and_is_small() -> None:
    path = Path(__file__).resolve().parents[3] / "vslam" / "data" / "vocab_default.npz"
    assert path.stat().st_size < 2 * 1024 * 1024
    v = Vocabulary.default()
    assert 20_000 <= v.n_words <= 8**5  # k = 8, 5 levels (vslam/data/README.md)
    assert np.all(v.idf >= 0)


def test_bad_descriptors_raise() -> None:
    with pytest.raises(PlaceIndexError, match=r"\(N,32\) uint8"):
        Vocabulary.train(np.zeros((50, 31), np.uint8))
    with pytest.raises(PlaceIndexError, match="k >= 2"):
        Vocabulary.train(np.zeros((50, 32), np.uint8), k=1)
    with pytest.raises(PlaceIndexError, match="sorted"):
        BowVector(np.array([3, 1], np.int32), np.array([0.5, 0.5]))


def test_cli_vocab_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["vocab", "info", str(tmp_path / "none.npz")]) == 2
    assert "none.npz" in capsys.readouterr().err
    assert main(["vocab", "train", "nosuch:x", "--out", str(tmp_path / "v.npz")]) == 2
    assert "nosuch" in capsys.readouterr().err
    assert main(["vocab", "train", "nosuch:x", "--out", str(tmp_path / "v.npz"), "--k", "1"]) == 2
    assert "--k" in capsys.readouterr().err


# ------------------------------------------------------------------ real images (KITTI clip)
KITTI = "kitti:{root}/kitti_clip#90"


@pytest.mark.shared
def test_cli_trains_a_vocabulary_on_kitti(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "v.npz"
    uri = KITTI.format(root=shared_data)
    rc = main(
        [
            "vocab",
            "train",
            uri,
            "--out",
            str(out),
            "--max-frames-per-source",
            "6",
            "--k",
            "6",
            "--levels",
            "3",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    assert '"words"' in capsys.readouterr().out
    v = Vocabulary.load(out)
    assert 100 < v.n_words <= 216


def rank_revisits(
    vocab: Vocabulary,
    extract: Callable[[NDArray[np.uint8]], NDArray[np.uint8]],
    keyframes: dict[int, NDArray[np.uint8]],
    queries: list[tuple[int, NDArray[np.uint8]]],
    unrelated: Callable[[int], list[int]],
) -> tuple[float, float]:
    """(fraction of queries whose own keyframe ranks first, median over queries of best
    unrelated keyframe score / own keyframe score)."""
    index = PlaceIndex(vocab.n_words)
    for kf, img in keyframes.items():
        index.add(kf, vocab.transform(extract(img))[0])
    hits, ratios = 0, []
    for kf, img in queries:
        res = index.query(vocab.transform(extract(img))[0])
        scores = dict(res)
        hits += res[0][0] == kf
        ratios.append(max(scores.get(j, 0.0) for j in unrelated(kf)) / scores[kf])
    return hits / len(queries), float(np.median(ratios))


def test_synthetic_revisited_views_rank_first() -> None:
    """Keyframes every 4.8 m along one lap of the synthetic lemniscate (world seed 0, which the
    default vocabulary was not trained on); each is revisited by a view 0.5 m aside and 6 deg
    turned, with other sensor noise. The own keyframe must rank first and keyframes more than
    8 m away must score clearly lower."""
    from scipy.spatial.transform import Rotation

    from vslam.io.synthetic import SyntheticWorld, lemniscate, preset
    from vslam.slam.places.vocabulary import _extractor

    path = lemniscate(laps=1.0, rate=1.0)
    world = SyntheticWorld(preset("default", seed=0), path_xy=path.xy)
    T = path.camera_matrices(world.mount)
    kfs = list(range(0, len(T), 16))
    turn = Rotation.from_euler("y", 6.0, degrees=True).as_matrix()
    queries = []
    for i in kfs:
        Q = T[i].copy()
        Q[:3, :3] = Q[:3, :3] @ turn
        Q[:3, 3] += Q[:3, :3] @ np.array([0.3, 0.0, 0.4])
        queries.append((i, world.render(Q, index=1000 + i)[0]))
    keyframes = {i: world.render(T[i], index=i)[0] for i in kfs}
    pos = T[:, :3, 3]
    extract, close = _extractor((world.camera.height, world.camera.width), 1000)
    top1, ratio = rank_revisits(
        Vocabulary.default(),
        extract,
        keyframes,
        queries,
        lambda i: [j for j in kfs if np.linalg.norm(pos[j] - pos[i]) > 8.0],
    )
    close()
    assert top1 >= 0.85
    assert ratio < 0.9


@pytest.mark.shared
def test_kitti_revisited_views_rank_first(shared_data: Path) -> None:
    """Real images (KITTI clip, no revisit in it): keyframes are the left images of frames 0,
    10, ..., 50; queries the right image of the same frame (0.54 m aside, other sensor) and the
    next two left images (1.2-2.4 m on). With the default (synthetic) vocabulary the own
    keyframe ranks first and keyframes >= 20 frames (24 m) away score lower."""
    from vslam.io import open_sequence
    from vslam.slam.places.vocabulary import _extractor

    with open_sequence(KITTI.format(root=shared_data)) as seq:
        frames = list(seq)
    db = list(range(0, 51, 10))
    queries = []
    for i in db:
        for img in (frames[i].right, frames[min(i + 1, 50)].left, frames[min(i + 2, 50)].left):
            queries.append((i, img))
    extract, close = _extractor(frames[0].left.shape, 1000)
    top1, ratio = rank_revisits(
        Vocabulary.default(),
        extract,
        {i: frames[i].left for i in db},
        queries,
        lambda i: [j for j in db if abs(j - i) >= 20],
    )
    close()
    assert top1 >= 0.8
    assert ratio < 0.9


def test_descriptors_from_sequences_rejects_bad_stride() -> None:
    with pytest.raises(PlaceIndexError, match="stride"):
        descriptors_from_sequences(["kitti:x"], stride=0)


def test_keyframe_bow_is_computed_once_per_vocabulary(vocab: Vocabulary) -> None:
    from types import SimpleNamespace

    rng = np.random.default_rng(5)
    desc, _ = clustered_descriptors(rng, 10, 30, 8)
    kf = SimpleNamespace(descriptors=desc, bow_cache=None)
    first = vocab.keyframe_bow(kf)
    ref = vocab.transform(desc)[0]
    np.testing.assert_array_equal(first.words, ref.words)
    np.testing.assert_allclose(first.weights, ref.weights)
    assert vocab.keyframe_bow(kf) is first  # cached on the keyframe
    other = Vocabulary.default()
    theirs = other.keyframe_bow(kf)  # another vocabulary: recomputed, not the cached one
    np.testing.assert_array_equal(theirs.words, other.transform(desc)[0].words)
    assert kf.bow_cache[0] is other
