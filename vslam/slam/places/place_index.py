"""A DBoW2-like place index: an inverted file over keyframes' bag-of-words vectors, scored
with DBoW2's L1 score ``s = 1 - |v/|v| - w/|w||_1 / 2`` (vectors from
:class:`vslam.slam.places.vocabulary.Vocabulary`). Batched numpy: no Python loop over
keyframes on the query path.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from vslam.slam.places.vocabulary import BowVector, PlaceIndexError

__all__ = ["PlaceIndex"]


class PlaceIndex:
    """Inverted file over keyframe bag-of-words vectors with DBoW2's L1 score.

    Entries live in two word-sorted CSC parts (per word a contiguous block of (row, weight)):
    a large merged part and a small pending part that ``add`` inserts into (work proportional
    to the pending part); the pending part is folded into the merged one by a linear merge once
    it outgrows ``merge_fraction`` of it. A query reads, in each part, only the blocks of its
    own words and sums ``min(q_w, v_w)`` per row with ``bincount``: the cost is the number of
    entries touched plus a few passes over the query's words, with no loop over keyframes.
    """

    def __init__(self, n_words: int, merge_fraction: float = 0.05) -> None:
        """An empty index for a vocabulary of ``n_words`` words."""
        self.n_words = int(n_words)
        self._merge_fraction = merge_fraction
        self._rows_kf: list[int] = []
        self._kf_row: dict[int, int] = {}
        self._alive = np.zeros(0, dtype=bool)
        self._bows: dict[int, BowVector] = {}
        # Merged and pending parts, each sorted by word: word w's entries are
        # row[ptr[w]:ptr[w + 1]] and val[ptr[w]:ptr[w + 1]].
        self._ptr = np.zeros(self.n_words + 1, dtype=np.int64)
        self._row = np.zeros(0, dtype=np.int32)
        self._val = np.zeros(0, dtype=np.float64)
        self._pptr = np.zeros(self.n_words + 1, dtype=np.int64)
        self._prow = np.zeros(0, dtype=np.int32)
        self._pval = np.zeros(0, dtype=np.float64)
        self._ar = np.arange(4096, dtype=np.int64)  # 0, 1, 2, ... reused by every query

    def __len__(self) -> int:
        """Number of keyframes in the index."""
        return len(self._kf_row)

    def __contains__(self, kf_id: object) -> bool:
        """Whether a keyframe id is indexed."""
        return kf_id in self._kf_row

    def bow(self, kf_id: int) -> BowVector:
        """The stored vector of a keyframe."""
        return self._bows[kf_id]

    @property
    def merged_entries(self) -> int:
        """Entries in the merged part (removed keyframes' entries included until a merge)."""
        return len(self._row)

    @property
    def pending_entries(self) -> int:
        """Entries added since the last merge."""
        return len(self._prow)

    def entries_touched(self, bow: BowVector) -> int:
        """Inverted-file entries a query with ``bow`` reads (both parts): its cost measure."""
        qw = bow.words.astype(np.int64)
        m = self._ptr[qw + 1] - self._ptr[qw]
        p = self._pptr[qw + 1] - self._pptr[qw]
        return int(m.sum() + p.sum())

    def add(self, kf_id: int, bow: BowVector) -> None:
        """Index a keyframe's bag of words (replacing an earlier entry for the same id)."""
        if kf_id in self._kf_row:
            self.remove(kf_id)
        if len(bow.words) and (bow.words.min() < 0 or bow.words.max() >= self.n_words):
            raise PlaceIndexError(f"keyframe {kf_id}: word ids must be in 0..{self.n_words - 1}")
        row = len(self._rows_kf)
        self._rows_kf.append(kf_id)
        self._kf_row[kf_id] = row
        self._alive = np.append(self._alive, True)
        self._bows[kf_id] = bow
        w = bow.words.astype(np.int64)
        if len(w):
            # Each new entry goes after the pending entries of its word (words are unique and
            # sorted, so np.insert keeps them in order); the block starts shift accordingly.
            at = self._pptr[w + 1]
            self._prow = np.insert(self._prow, at, row)
            self._pval = np.insert(self._pval, at, bow.weights.astype(np.float64))
            step = np.zeros(self.n_words + 1, dtype=np.int64)
            step[w + 1] = 1
            self._pptr += np.cumsum(step)
        if len(self._prow) > max(20_000, self._merge_fraction * len(self._row)):
            self._merge()

    def remove(self, kf_id: int) -> None:
        """Forget a keyframe (culled); its entries are dropped at the next merge."""
        row = self._kf_row.pop(kf_id, None)
        if row is None:
            return
        self._alive[row] = False
        del self._bows[kf_id]

    def _merge(self) -> None:
        """Fold the pending part into the merged one and drop removed rows (linear, no sort).

        Word w's block becomes its merged entries followed by its pending ones, so the pending
        entries of w are inserted before merged position ``ptr[w + 1]`` and the block starts
        add up: ``ptr + pptr``.
        """
        ptr, row, val = self._drop_dead(self._ptr, self._row, self._val)
        pptr, prow, pval = self._drop_dead(self._pptr, self._prow, self._pval)
        at = np.repeat(ptr[1:], np.diff(pptr))
        self._ptr = ptr + pptr
        self._row = np.insert(row, at, prow)
        self._val = np.insert(val, at, pval)
        self._pptr = np.zeros(self.n_words + 1, dtype=np.int64)
        self._prow = np.zeros(0, dtype=np.int32)
        self._pval = np.zeros(0, dtype=np.float64)

    def _drop_dead(
        self, ptr: NDArray[np.int64], row: NDArray[np.int32], val: NDArray[np.float64]
    ) -> tuple[NDArray[np.int64], NDArray[np.int32], NDArray[np.float64]]:
        """One part without the entries of removed rows (block starts shifted accordingly)."""
        keep = self._alive[row]
        if keep.all():
            return ptr, row, val
        dead_word = np.searchsorted(ptr, np.flatnonzero(~keep), side="right") - 1
        shift = np.concatenate([[0], np.cumsum(np.bincount(dead_word, minlength=self.n_words))])
        return ptr - shift, row[keep], val[keep]

    def _arange(self, n: int) -> NDArray[np.int64]:
        """A view ``0..n-1`` of a reused buffer (no fresh arange per query)."""
        if len(self._ar) < n:
            self._ar = np.arange(max(n, 2 * len(self._ar)), dtype=np.int64)
        return self._ar[:n]

    def row_keyframes(self) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """(keyframe id (R,), alive (R,)) of each row, the index space of :meth:`scores`."""
        return np.array(self._rows_kf, dtype=np.int64), self._alive.copy()

    def _part_scores(
        self,
        ptr: NDArray[np.int64],
        row: NDArray[np.int32],
        val: NDArray[np.float64],
        qw: NDArray[np.int64],
        qv: NDArray[np.float64],
        n_rows: int,
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]] | None:
        """(sum of min weights, shared words) per row from one part, or None if none shared.

        The query's word blocks are gathered in one pass: entry k of the gathered list is at
        ``start(word) + (k - offset(word))``, a repeat of per-word constants plus 0..n-1.
        """
        starts = ptr[qw]
        lens = ptr[qw + 1] - starts
        ends = np.cumsum(lens)
        total = int(ends[-1]) if len(ends) else 0
        if total == 0:
            return None
        pos = np.repeat(starts - (ends - lens), lens)
        pos += self._arange(total)
        mins = np.take(val, pos)
        np.minimum(mins, np.repeat(qv, lens), out=mins)
        rows = np.take(row, pos)
        return (
            np.bincount(rows, weights=mins, minlength=n_rows),
            np.bincount(rows, minlength=n_rows),
        )

    def scores(self, bow: BowVector) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        """(L1 score, shared-word count) of the query against every row (dead rows included).

        Score of row r: ``sum over shared words w of min(q_w, v_w)`` (DBoW2's L1 score of
        L1-normalised vectors), accumulated in ascending word order. A row's entries are all in
        one part, so adding the two parts' sums adds exact zeros.
        """
        n_rows = len(self._rows_kf)
        qw = bow.words.astype(np.int64)
        qv = bow.weights.astype(np.float64)
        score = np.zeros(n_rows, dtype=np.float64)
        common = np.zeros(n_rows, dtype=np.int32)
        for ptr, row, val in (
            (self._ptr, self._row, self._val),
            (self._pptr, self._prow, self._pval),
        ):
            part = self._part_scores(ptr, row, val, qw, qv, n_rows) if len(row) else None
            if part is not None:
                score += part[0]
                common += part[1].astype(np.int32)
        return score, common

    def query(
        self,
        bow: BowVector,
        exclude: Iterable[int] = (),
        min_score: float = 0.0,
        top: int | None = None,
        min_common_words: int = 1,
    ) -> list[tuple[int, float]]:
        """Keyframes sharing words with ``bow``, best L1 score first: ``[(kf_id, score)]``.

        ``exclude`` (e.g. the current keyframe and its covisible ones) is skipped; only
        keyframes with at least ``min_common_words`` shared words and ``score >= min_score``
        are returned, at most ``top`` of them.
        """
        if not self._kf_row:
            return []
        score, common = self.scores(bow)
        ok = self._alive & (common >= max(min_common_words, 1)) & (score >= min_score)
        ex_rows = [self._kf_row[e] for e in exclude if e in self._kf_row]
        ok[ex_rows] = False
        rows = np.flatnonzero(ok)
        if top is not None and len(rows) > top:
            part = np.argpartition(-score[rows], top - 1)[:top]
            rows = rows[part]
        rows = rows[np.argsort(-score[rows], kind="stable")]
        # tolist() converts in C: a float() of each numpy scalar would cost ~1 us per result
        rows_kf = self._rows_kf
        return list(zip([rows_kf[r] for r in rows.tolist()], score[rows].tolist(), strict=True))
