"""A DBoW2-like ORB vocabulary: binary vocabulary tree and TF-IDF bag-of-words.

``Vocabulary.train`` clusters ORB descriptors hierarchically (k-majority: k-medians on bits,
Hamming distance, k-means++ seeding), as DBoW2 does; ``transform`` turns a keyframe's
descriptors into an L1-normalised TF-IDF vector and the per-feature node ids at a chosen level
(DBoW2's direct index, used to restrict matching); vectors are compared with DBoW2's L1 score
``s = 1 - |v/|v| - w/|w||_1 / 2`` (the inverted file is :mod:`vslam.slam.places.place_index`).
Everything is batched numpy: no Python loop over features on the lookup path.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vslam.errors import FormatError, InputFileError, VslamError
from vslam.slam.frontend.descriptors import hamming_pairs, popcount_words

__all__ = [
    "BowVector",
    "PlaceIndexError",
    "Vocabulary",
    "bow_score",
    "descriptors_from_sequences",
    "hamming_matrix",
    "hamming_pairs",
]

log = logging.getLogger(__name__)

_FORMAT_VERSION = 1


class PlaceIndexError(VslamError, ValueError):
    """Descriptors, vocabulary parameters or bag-of-words vectors are not what was expected."""


def _check_descriptors(desc: NDArray[np.uint8], name: str = "descriptors") -> NDArray[np.uint8]:
    """The (N,32) uint8 array ORB produces, or a one-line error naming ``name``."""
    d = np.asarray(desc)
    if d.dtype != np.uint8 or d.ndim != 2 or d.shape[1] != 32:
        raise PlaceIndexError(
            f"{name} must be (N,32) uint8 ORB descriptors, got {d.dtype} {d.shape}"
        )
    return d


def _bits(desc: NDArray[np.uint8]) -> NDArray[np.float32]:
    """(N,256) float32 0/1 bit matrix of (N,32) descriptors."""
    return np.unpackbits(desc, axis=1).astype(np.float32)


def hamming_matrix(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> NDArray[np.int32]:
    """(Na,Nb) Hamming distances: ``|a| + |b| - 2 a.b`` on bit vectors, one BLAS product."""
    ba, bb = _bits(a), _bits(b)
    d = ba.sum(1)[:, None] + bb.sum(1)[None, :] - 2.0 * (ba @ bb.T)
    return np.rint(d).astype(np.int32)


@dataclass(frozen=True, slots=True)
class BowVector:
    """Sparse bag-of-words vector: sorted unique word ids and their L1-normalised weights."""

    words: NDArray[np.int32] = field(repr=False)
    weights: NDArray[np.float64] = field(repr=False)

    def __post_init__(self) -> None:
        if self.words.shape != self.weights.shape or self.words.ndim != 1:
            raise PlaceIndexError("bag of words: words and weights must be equal-length 1-D")
        if len(self.words) > 1 and not np.all(np.diff(self.words) > 0):
            raise PlaceIndexError("bag of words: word ids must be sorted and unique")

    def __len__(self) -> int:
        """Number of distinct words."""
        return len(self.words)


def bow_score(a: BowVector, b: BowVector) -> float:
    """DBoW2's L1 score of two normalised vectors: ``1 - |a - b|_1 / 2`` = sum of minima."""
    _, ia, ib = np.intersect1d(a.words, b.words, assume_unique=True, return_indices=True)
    return float(np.minimum(a.weights[ia], b.weights[ib]).sum())


_CHUNK = 32768  # rows per block when unpacking bits: bounds training memory to ~35 MB


def _dist_to(desc: NDArray[np.uint8], centre: NDArray[np.uint8]) -> NDArray[np.float64]:
    """Hamming distances (n,) of packed descriptors to one packed centre."""
    return hamming_pairs(desc, centre[None, :]).astype(np.float64)


def _kmeanspp(desc: NDArray[np.uint8], k: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """Indices of k seeds chosen by k-means++ (probability proportional to squared distance)."""
    n = len(desc)
    seeds = [int(rng.integers(n))]
    d_min = _dist_to(desc, desc[seeds[0]])
    for _ in range(1, k):
        p = d_min**2
        total = p.sum()
        if total <= 0:  # all remaining points coincide with a seed
            break
        nxt = int(rng.choice(n, p=p / total))
        seeds.append(nxt)
        d_min = np.minimum(d_min, _dist_to(desc, desc[nxt]))
    return np.array(seeds, dtype=np.int64)


def _kmajority(
    desc: NDArray[np.uint8], k: int, rng: np.random.Generator, max_iter: int
) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """k-majority clustering of packed descriptors: (packed centres (k',32), assignment (n,)).

    Lloyd iterations: assign each descriptor to the nearest centre (XOR + hardware popcount on
    uint64 words; no BLAS, whose thread start-up dominates small products on a loaded machine),
    then give each centre the majority bit of its members. Blocks of ``_CHUNK`` rows keep the
    unpacked bits, and so the memory, bounded.
    """
    n = len(desc)
    if n <= k:  # DBoW2: each descriptor becomes its own cluster
        return desc.copy(), np.arange(n)
    centres = desc[_kmeanspp(desc, k, rng)]
    assign = np.full(n, -1, dtype=np.int64)
    for _ in range(max_iter):
        new = np.empty(n, dtype=np.int64)
        sums = np.zeros((len(centres), 256), dtype=np.int64)
        for s in range(0, n, _CHUNK):
            block = desc[s : s + _CHUNK]
            a = np.argmin(hamming_pairs(block[:, None, :], centres[None, :, :]), axis=1)
            new[s : s + _CHUNK] = a
            cnt = np.bincount(a, minlength=len(centres))
            nz = cnt > 0
            starts = np.concatenate([[0], np.cumsum(cnt)[:-1]])[nz]
            bits = np.unpackbits(block[np.argsort(a, kind="stable")], axis=1)
            sums[nz] += np.add.reduceat(bits, starts, axis=0, dtype=np.int64)
        counts = np.bincount(new, minlength=len(centres))
        keep = counts > 0
        changed = not np.array_equal(new, assign)
        assign = new
        centres = np.packbits((sums[keep] >= 0.5 * counts[keep][:, None]).astype(np.uint8), axis=1)
        if not keep.all():  # an empty cluster vanished: re-index the assignment
            assign = (np.cumsum(keep) - 1)[assign]
        if not changed:
            break
    return centres, assign


class Vocabulary:
    """A k-ary vocabulary tree over ORB descriptors with TF-IDF word weights.

    Stored flat: node descriptors ``(n_nodes,32)``, ``children (n_nodes,k)`` (-1 = none),
    ``node_level (n_nodes,)``, ``node_word (n_nodes,)`` (-1 for inner nodes), ``idf (n_words,)``.
    Node 0 is the root; leaves are the words.
    """

    def __init__(
        self,
        node_desc: NDArray[np.uint8],
        children: NDArray[np.int32],
        node_level: NDArray[np.int16],
        node_word: NDArray[np.int32],
        idf: NDArray[np.float64],
        k: int,
        levels: int,
    ) -> None:
        """Wrap the flat tree arrays (use :meth:`train` or :meth:`load` to make them)."""
        n = len(node_desc)
        ok = (
            node_desc.shape == (n, 32)
            and node_desc.dtype == np.uint8
            and children.shape == (n, k)
            and node_level.shape == (n,)
            and node_word.shape == (n,)
            and n >= 1
            and int(node_word.max(initial=-1)) + 1 == len(idf)
            and int(children.max(initial=-1)) < n
        )
        if not ok:
            raise PlaceIndexError(f"vocabulary arrays are inconsistent (n_nodes={n}, k={k})")
        self.node_desc = node_desc
        self.children = children
        self.node_level = node_level
        self.node_word = node_word
        self.idf = idf
        self.k = int(k)
        self.levels = int(levels)
        self._word_node = np.flatnonzero(node_word >= 0)[np.argsort(node_word[node_word >= 0])]
        self._node_u64 = np.ascontiguousarray(node_desc).view(np.uint64)  # (n_nodes, 4)

    @property
    def n_words(self) -> int:
        """Number of words (leaves)."""
        return len(self.idf)

    def __repr__(self) -> str:
        """Short summary: branching, depth, word count."""
        return f"Vocabulary(k={self.k}, levels={self.levels}, words={self.n_words})"

    # ---------------------------------------------------------------- training
    @classmethod
    def train(
        cls,
        descriptors: NDArray[np.uint8],
        k: int = 10,
        levels: int = 4,
        seed: int = 0,
        image_ids: NDArray[np.int64] | None = None,
        max_iter: int = 10,
    ) -> Vocabulary:
        """Hierarchical k-majority clustering into at most ``k**levels`` words.

        ``image_ids`` (N,) says which image each descriptor came from, for the IDF weights
        ``log(n_images / n_images_with_word)``; without it each descriptor counts as an image.
        """
        desc = _check_descriptors(descriptors)
        if k < 2 or levels < 1:
            raise PlaceIndexError(f"vocabulary needs k >= 2 and levels >= 1, got {k}, {levels}")
        if len(desc) < k:
            raise PlaceIndexError(f"need at least k={k} descriptors to train, got {len(desc)}")
        if image_ids is None:
            image_ids = np.arange(len(desc))
        image_ids = np.asarray(image_ids, dtype=np.int64)
        if image_ids.shape != (len(desc),):
            raise PlaceIndexError(f"image_ids must be ({len(desc)},), got {image_ids.shape}")
        rng = np.random.default_rng(seed)
        node_desc_list: list[NDArray[np.uint8]] = [np.zeros(32, np.uint8)]  # root: unused
        node_level = [0]
        children: list[list[int]] = [[]]
        # Breadth-first: each entry is (node id, member indices).
        frontier: list[tuple[int, NDArray[np.int64]]] = [(0, np.arange(len(desc)))]
        for level in range(1, levels + 1):
            nxt: list[tuple[int, NDArray[np.int64]]] = []
            for node, members in frontier:
                if len(members) <= 1 and node != 0:
                    continue  # a single descriptor stays a leaf at this depth
                centres, assign = _kmajority(desc[members], k, rng, max_iter)
                order = np.argsort(assign, kind="stable")
                bounds = np.searchsorted(assign[order], np.arange(len(centres) + 1))
                for c in range(len(centres)):
                    child = len(node_desc_list)
                    node_desc_list.append(centres[c])
                    node_level.append(level)
                    children.append([])
                    children[node].append(child)
                    nxt.append((child, members[order[bounds[c] : bounds[c + 1]]]))
            frontier = nxt
            log.debug("vocabulary level %d: %d nodes", level, len(frontier))

        n = len(node_desc_list)
        child_arr = np.full((n, k), -1, dtype=np.int32)
        for i, ch in enumerate(children):
            child_arr[i, : len(ch)] = ch
        is_leaf = (child_arr < 0).all(axis=1)
        is_leaf[0] = False
        node_word = np.full(n, -1, dtype=np.int32)
        node_word[is_leaf] = np.arange(int(is_leaf.sum()), dtype=np.int32)
        node_desc = np.array(node_desc_list, dtype=np.uint8)
        vocab = cls(
            node_desc,
            child_arr,
            np.array(node_level, dtype=np.int16),
            node_word,
            np.zeros(int(is_leaf.sum())),
            k,
            levels,
        )

        # IDF from the training images: log(N / n_i), DBoW2's TF-IDF.
        words = np.concatenate(
            [vocab.lookup(desc[s : s + _CHUNK])[0] for s in range(0, len(desc), _CHUNK)]
        )
        n_img = len(np.unique(image_ids))
        pairs = np.unique(np.stack([words.astype(np.int64), image_ids]), axis=1)
        n_i = np.bincount(pairs[0], minlength=vocab.n_words)
        vocab.idf = np.log(n_img / np.maximum(n_i, 1)).astype(np.float64)
        vocab.idf[n_i == 0] = math.log(max(n_img, 1))
        return vocab

    # ---------------------------------------------------------------- lookup
    def lookup(
        self, descriptors: NDArray[np.uint8], node_level: int = 2
    ) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
        """(word id (N,), node id at ``node_level`` (N,)) of each descriptor, one level at a time.

        Each descending step compares every feature with the k children of its current node in
        one batched XOR + popcount (N, k, 32); features at a leaf stay there.
        """
        desc = _check_descriptors(descriptors)
        du = np.ascontiguousarray(desc).view(np.uint64)[:, None, :]  # (N, 1, 4)
        node = np.zeros(len(desc), dtype=np.int32)
        at_level = node
        for level in range(1, self.levels + 1):
            ch = np.take(self.children, node, axis=0)  # (N, k); np.take: 10× a fancy index
            valid = ch >= 0
            if not valid.any():
                break
            d = popcount_words(np.bitwise_xor(du, np.take(self._node_u64, np.maximum(ch, 0), 0)))
            d[~valid] = np.iinfo(np.int32).max
            best = np.take_along_axis(ch, np.argmin(d, axis=1)[:, None], axis=1)[:, 0]
            node = np.where(valid.any(axis=1), best, node).astype(np.int32)
            if level <= node_level:
                at_level = node
        return self.node_word[node], at_level

    def transform(
        self, descriptors: NDArray[np.uint8], node_level: int = 2
    ) -> tuple[BowVector, NDArray[np.int32]]:
        """(L1-normalised TF-IDF bag of words, per-feature node ids at ``node_level``)."""
        words, nodes = self.lookup(descriptors, node_level)
        if len(words) == 0:
            return BowVector(np.zeros(0, np.int32), np.zeros(0)), nodes
        uw, counts = np.unique(words, return_counts=True)
        w = counts / len(words) * self.idf[uw]
        total = w.sum()
        keep = w > 0
        w = w[keep] / total if total > 0 else w[keep]
        return BowVector(uw[keep].astype(np.int32), w), nodes

    def keyframe_bow(self, kf: object) -> BowVector:
        """A keyframe's bag of words over this vocabulary, computed once and kept on the
        keyframe (``bow_cache``): local mapping's place index and loop closing both ask."""
        cache = getattr(kf, "bow_cache", None)
        if cache is not None and cache[0] is self:
            return cache[1]  # type: ignore[no-any-return]
        bow = self.transform(kf.descriptors)[0]  # type: ignore[attr-defined]
        kf.bow_cache = (self, bow)  # type: ignore[attr-defined]
        return bow

    # ---------------------------------------------------------------- files
    def save(self, path: str | Path) -> None:
        """Write the tree to a compressed ``.npz`` (via a temp file, so never half-written)."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez_compressed(
                    fh,
                    version=_FORMAT_VERSION,
                    node_desc=self.node_desc,
                    children=self.children,
                    node_level=self.node_level,
                    node_word=self.node_word,
                    idf=self.idf,
                    k=self.k,
                    levels=self.levels,
                )
            os.chmod(tmp, 0o644)
            os.replace(tmp, p)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @classmethod
    def load(cls, path: str | Path) -> Vocabulary:
        """Read a vocabulary written by :meth:`save`."""
        p = Path(path)
        if not p.is_file():
            raise InputFileError(f"{p}: vocabulary file not found")
        try:
            with np.load(p, allow_pickle=False) as z:
                if int(z["version"]) != _FORMAT_VERSION:
                    raise FormatError(
                        f"{p}: vocabulary format version {int(z['version'])}, "
                        f"expected {_FORMAT_VERSION}"
                    )
                return cls(
                    z["node_desc"],
                    z["children"].astype(np.int32),
                    z["node_level"].astype(np.int16),
                    z["node_word"].astype(np.int32),
                    z["idf"].astype(np.float64),
                    int(z["k"]),
                    int(z["levels"]),
                )
        except (KeyError, ValueError, OSError) as err:
            if isinstance(err, VslamError):
                raise
            raise FormatError(f"{p}: not a vocabulary .npz ({err})") from err

    @classmethod
    def default(cls) -> Vocabulary:
        """The small vocabulary shipped with the package (trained on synthetic sequences)."""
        return cls.load(Path(__file__).resolve().parents[2] / "data" / "vocab_default.npz")


def descriptors_from_sequences(
    uris: Iterable[str],
    max_frames_per_source: int | None = None,
    stride: int = 1,
    n_features: int = 1000,
    use_right: bool = False,
) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """ORB descriptors (N,32) and their image ids (N,) from every ``stride``-th frame of sequences.

    Sequences are opened with :func:`vslam.io.open_sequence`; features come from the project's
    ORB-SLAM-style extractor (``vslam.slam.frontend.features``), or OpenCV's ORB when that is
    absent.
    """
    from vslam.io import open_sequence

    if stride < 1:
        raise PlaceIndexError(f"stride must be >= 1, got {stride}")
    chunks: list[NDArray[np.uint8]] = []
    ids: list[NDArray[np.int64]] = []
    image = 0
    for uri in uris:
        with open_sequence(uri) as seq:
            extract, close = _extractor((seq.camera.height, seq.camera.width), n_features)
            used = 0
            for i, frame in enumerate(seq):
                if i % stride:
                    continue
                if max_frames_per_source is not None and used >= max_frames_per_source:
                    break
                used += 1
                for img in (frame.left, frame.right) if use_right else (frame.left,):
                    d = extract(img)
                    if len(d):
                        chunks.append(d)
                        ids.append(np.full(len(d), image, dtype=np.int64))
                    image += 1
            close()
            log.info("%s: %d frames used", uri, used)
    if not chunks:
        return np.zeros((0, 32), np.uint8), np.zeros(0, np.int64)
    return np.concatenate(chunks), np.concatenate(ids)


def _extractor(
    shape: tuple[int, int], n_features: int
) -> tuple[Callable[[NDArray[np.uint8]], NDArray[np.uint8]], Callable[[], None]]:
    """(image -> (N,32) ORB descriptors for images of ``shape``, release function)."""
    try:
        from vslam.slam.frontend.features import OrbExtractor, OrbParams
    except ImportError:  # pragma: no cover - the project extractor is part of the package
        import cv2

        orb = cv2.ORB_create(nfeatures=n_features)

        def cv_extract(img: NDArray[np.uint8]) -> NDArray[np.uint8]:
            _, d = orb.detectAndCompute(img, None)
            return np.zeros((0, 32), np.uint8) if d is None else d

        return cv_extract, lambda: None
    ex = OrbExtractor(OrbParams(n_features=n_features), shape)
    return (lambda img: np.asarray(ex.extract(img).descriptors, dtype=np.uint8)), ex.close
