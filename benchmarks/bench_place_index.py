"""Place-index query micro-benchmark: DBoW2 L1 scores of one keyframe against 100…3000 indexed
keyframes, with bag-of-words vectors from real ORB descriptors. Prints figures; nothing is asserted.

    .venv/bin/python benchmarks/bench_place_index.py [--sizes 100,300,1000,3000] [--queries 200]
        [--cache PATH.npz] [--vocab PATH]
        [--train-k 10 --train-levels 5 [--save-vocab PATH]]

Descriptors: the project's ORB extractor (1000 features) on the left and right images of
synthetic sequences (seeds the shipped vocabulary was not trained on) and of the KITTI clip in
../shared/data when present. Keyframe ``j`` is image ``j mod n_images`` with a random 80 % of
its features kept, so larger maps revisit places like a long run does. Each query is a held-out
image (never indexed), timed through ``PlaceIndex.scores`` (what loop closing and relocalisation
call) and ``PlaceIndex.query(exclude=…, top=10)``. "entries" is the number of inverted-file
entries a query reads (``PlaceIndex.entries_touched``). Wall figures on a shared 2-core machine are
pessimistic; the CPU column is process CPU time (single-threaded numpy).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vslam.slam.places.place_index import PlaceIndex
from vslam.slam.places.vocabulary import BowVector, Vocabulary, descriptors_from_sequences

ROOT = Path(__file__).resolve().parents[1]
KITTI = ROOT.parent / "shared" / "data" / "kitti_clip"
SYNTHETIC = [
    "synthetic:lemniscate?laps=1&rate=2&seed=0",
    "synthetic:square-loop?laps=1&rate=2&seed=4&preset=repetitive",
    "synthetic:lemniscate?laps=1&rate=2&seed=5&preset=sparse",
]


def load_descriptors(cache: Path, max_frames: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(descriptors (N,32), image id (N,), source names), extracted once and cached."""
    if cache.is_file():
        with np.load(cache, allow_pickle=False) as z:
            return z["desc"], z["ids"], [str(s) for s in z["sources"]]
    sources = list(SYNTHETIC)
    if (KITTI / "sequences" / "90").is_dir():
        sources.append(f"kitti:{KITTI}#90")
    descs, ids, offset = [], [], 0
    for uri in sources:
        t0 = time.perf_counter()
        d, i = descriptors_from_sequences([uri], max_frames_per_source=max_frames, use_right=True)
        print(
            f"  {uri}: {i.max() + 1} images, {len(d)} descriptors, "
            f"{time.perf_counter() - t0:.1f} s",
            flush=True,
        )
        descs.append(d)
        ids.append(i + offset)
        offset += int(i.max()) + 1
    desc, img = np.concatenate(descs), np.concatenate(ids)
    tmp = cache.with_name(f".{cache.name}.{os.getpid()}.npz")
    np.savez(tmp, desc=desc, ids=img, sources=np.array(sources))
    os.replace(tmp, cache)
    return desc, img, sources


def percentile_ms(t: list[float], q: float) -> float:
    """Percentile of seconds, in ms."""
    return float(np.percentile(np.asarray(t) * 1e3, q))


def main() -> None:
    """Build indices of several sizes from real-descriptor BoW vectors and time queries."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--sizes", default="100,300,1000,3000")
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--max-frames", type=int, default=40, help="frames per source (default 40)")
    ap.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="descriptor cache (default /tmp/bench_place_index_desc_<max-frames>.npz)",
    )
    ap.add_argument("--vocab", type=Path, default=None, help="vocabulary .npz (default: shipped)")
    ap.add_argument(
        "--train-k",
        type=int,
        default=None,
        help="instead, train a k^levels vocabulary on the benchmark descriptors",
    )
    ap.add_argument("--train-levels", type=int, default=5)
    ap.add_argument("--save-vocab", type=Path, default=None, help="write the vocabulary used")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]

    print("# place index query benchmark")
    cache = args.cache or Path(f"/tmp/bench_place_index_desc_{args.max_frames}.npz")
    desc, img, sources = load_descriptors(cache, args.max_frames)
    n_img = int(img.max()) + 1
    print(f"  {n_img} images, {len(desc)} ORB descriptors from {len(sources)} sources")
    rng = np.random.default_rng(args.seed)
    order = np.argsort(img, kind="stable")
    bounds = np.searchsorted(img[order], np.arange(n_img + 1))
    per_img = [desc[order[bounds[i] : bounds[i + 1]]] for i in range(n_img)]
    held_out = set(rng.choice(n_img, size=min(args.queries, n_img // 5), replace=False).tolist())
    pool = [i for i in range(n_img) if i not in held_out]
    if args.train_k is not None:
        train = ~np.isin(img, np.fromiter(held_out, np.int64))
        t0 = time.perf_counter()
        vocab = Vocabulary.train(
            desc[train],
            k=args.train_k,
            levels=args.train_levels,
            seed=args.seed,
            image_ids=img[train],
        )
        print(
            f"  trained {vocab} on the {len(pool)} indexed images in "
            f"{time.perf_counter() - t0:.0f} s (not on the query images)"
        )
    else:
        vocab = Vocabulary.load(args.vocab) if args.vocab else Vocabulary.default()
    if args.save_vocab is not None:
        vocab.save(args.save_vocab)
    print(f"  vocabulary: k={vocab.k}, levels={vocab.levels}, n_words={vocab.n_words}")
    queries = [vocab.transform(per_img[i])[0] for i in sorted(held_out)]

    def keyframe(j: int) -> BowVector:
        d = per_img[pool[j % len(pool)]]
        keep = rng.random(len(d)) < 0.8
        return vocab.transform(d[keep])[0]

    t0 = time.perf_counter()
    bows = [keyframe(j) for j in range(max(sizes))]
    print(
        f"  {len(bows)} keyframe vectors in {time.perf_counter() - t0:.1f} s; words per "
        f"keyframe median {np.median([len(b) for b in bows]):.0f}; "
        f"{len(queries)} held-out queries, words median "
        f"{np.median([len(q) for q in queries]):.0f}"
    )
    print(
        f"  load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} "
        f"{os.getloadavg()[2]:.2f} on {os.cpu_count()} cores"
    )
    print(
        f"{'keyframes':>9s} {'pending':>8s} {'postings/word':>14s} {'entries p50':>11s} "
        f"{'scores p50':>10s} {'p95':>7s} {'CPU p50':>8s} {'query p50':>9s} {'p95':>7s}  (ms)"
    )
    for n in sizes:
        index = PlaceIndex(vocab.n_words)
        for j in range(n):
            index.add(j, bows[j])
        for j in range(0, n, 50):  # a few culled keyframes, as in a run
            index.remove(j)
        entries = [index.entries_touched(q) for q in queries]
        for q in queries[:5]:  # warm the scratch buffers
            index.scores(q)
        t_sc, c_sc, t_q = [], [], []
        for q in queries:
            t1, c1 = time.perf_counter(), time.process_time()
            index.scores(q)
            t_sc.append(time.perf_counter() - t1)
            c_sc.append(time.process_time() - c1)
        ex = set(range(n - 10, n))
        for q in queries:
            t1 = time.perf_counter()
            index.query(q, exclude=ex, top=10)
            t_q.append(time.perf_counter() - t1)
        n_post = sum(len(index.bow(k)) for k in range(n) if k in index)
        print(
            f"{n:9d} {index.pending_entries:8d} {n_post / vocab.n_words:14.1f} "
            f"{np.median(entries):11.0f} {percentile_ms(t_sc, 50):10.3f} "
            f"{percentile_ms(t_sc, 95):7.3f} {percentile_ms(c_sc, 50):8.3f} "
            f"{percentile_ms(t_q, 50):9.3f} {percentile_ms(t_q, 95):7.3f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
