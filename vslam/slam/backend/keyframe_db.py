"""The keyframe database for relocalisation (ORB-SLAM's KeyFrameDatabase): a bag-of-words
index of the live keyframes, queried by tracking when it is lost. Local mapping adds each
processed keyframe and removes culled ones."""

from __future__ import annotations

import logging
import time

import numpy as np
from numpy.typing import NDArray

from vslam.slam.backend.map import KeyFrame, Map

__all__ = ["KeyframeDatabase"]

log = logging.getLogger(__name__)


class KeyframeDatabase:
    """Bag-of-words index of the live keyframes for relocalisation (ORB-SLAM's
    KeyFrameDatabase): candidates are keyframes sharing words with the query, scored and
    grouped by covisibility."""

    def __init__(self, vocabulary: object) -> None:
        from vslam.slam.places.place_index import PlaceIndex
        from vslam.slam.places.vocabulary import Vocabulary

        assert isinstance(vocabulary, Vocabulary)
        self.vocab = vocabulary
        self.index = PlaceIndex(vocabulary.n_words)
        self.query_ms: list[float] = []

    @classmethod
    def default(cls) -> KeyframeDatabase | None:
        """A database over the package's default vocabulary, or None when it cannot load."""
        try:
            from vslam.slam.places.vocabulary import Vocabulary

            return cls(Vocabulary.default())
        except Exception as err:  # no vocabulary: relocalisation falls back to brute force
            log.warning("no vocabulary for relocalisation (%s): brute-force candidates", err)
            return None

    def __len__(self) -> int:
        """Keyframes indexed."""
        return len(self.index)

    def add(self, kf: KeyFrame, bow: object | None = None) -> None:
        """Index a keyframe's words (``bow`` from :meth:`words`, computed when omitted)."""
        self.index.add(kf.id, bow if bow is not None else self.words(kf))  # type: ignore[arg-type]

    def words(self, kf: KeyFrame) -> object:
        """The keyframe's bag of words (no index state: callable outside the map lock)."""
        return self.vocab.keyframe_bow(kf)

    def remove(self, kf_id: int) -> None:
        """Forget a culled keyframe."""
        self.index.remove(kf_id)

    def candidates(
        self, mp: Map, descriptors: NDArray[np.uint8], top: int = 5, n_group: int = 10
    ) -> list[int]:
        """Keyframes of ``mp`` to try relocalising against, best first (DBoW2/ORB-SLAM rules:
        common words ≥ 0.8 × the best, group score = own + covisible candidates' scores,
        groups ≥ 0.75 × the best group, each group represented by its best keyframe), then
        the kept groups' other members by score, ``top`` in all."""
        t0 = time.perf_counter()
        try:
            if len(self.index) == 0 or len(descriptors) == 0:
                return []
            bow, _ = self.vocab.transform(descriptors)
            score, common = self.index.scores(bow)
            row_kf, alive = self.index.row_keyframes()
            ids = np.fromiter(mp.keyframes, np.int64, mp.n_keyframes)
            ok = alive & np.isin(row_kf, ids) & (common > 0)
            if not ok.any():
                return []
            ok &= common >= 0.8 * common[ok].max()
            rows = np.flatnonzero(ok)
            cand = dict(zip(row_kf[rows].tolist(), score[rows].tolist(), strict=True))
            groups: dict[int, float] = {}
            group_of: dict[int, list[int]] = {}  # candidate -> its group's members
            for c in cand:
                members = [c, *[n for n in mp.covisible(c, n_group) if n in cand]]
                acc = float(sum(cand[m] for m in members))
                best = max(members, key=cand.__getitem__)
                groups[best] = max(groups.get(best, 0.0), acc)
                group_of[c] = members
            best_acc = max(groups.values())
            kept = {k for k, a in groups.items() if a >= 0.75 * best_acc}
            keep = sorted(((groups[k], k) for k in kept), reverse=True)
            out = [k for _, k in keep[:top]]
            # repetitive texture flattens the scores: fill up with the best other members of
            # the kept groups (never from a dropped group, which failed the 0.75 rule)
            chosen = set(out)
            members = {m for c in cand if max(group_of[c], key=cand.__getitem__) in kept
                       for m in group_of[c]}
            rest = sorted(members - chosen, key=lambda k: (-cand[k], k))
            return (out + rest)[:top]
        finally:
            self.query_ms.append((time.perf_counter() - t0) * 1e3)
