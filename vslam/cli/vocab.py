"""``vslam vocab``: train a place-recognition vocabulary from sequences, or describe one.

vslam vocab train SOURCES... --out vocab.npz [--k 10 --levels 4 --max-frames-per-source N]
vslam vocab info vocab.npz
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

from vslam.errors import SettingsError

__all__ = ["register", "run_info", "run_train"]

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``vocab train`` and ``vocab info``."""
    p = subparsers.add_parser(
        "vocab",
        help="train or inspect a bag-of-words vocabulary (place recognition)",
        description="Bag-of-words vocabulary for loop closing and relocalisation.",
    )
    sub = p.add_subparsers(dest="vocab_command", metavar="ACTION")
    sub.required = True
    t = sub.add_parser(
        "train",
        help="train a vocabulary tree on ORB descriptors of sequences",
        description="Extract ORB features from every sequence (any URI vslam run accepts) and "
        "cluster them into a k-ary vocabulary tree with TF-IDF weights.",
    )
    t.add_argument("sources", nargs="+", metavar="SOURCE", help="sequence URIs or paths")
    t.add_argument("--out", required=True, help="output .npz file")
    t.add_argument("--k", type=int, default=10, help="branching factor (default 10)")
    t.add_argument("--levels", type=int, default=4, help="tree depth (default 4: <= k^4 words)")
    t.add_argument(
        "--max-frames-per-source",
        type=int,
        default=None,
        metavar="N",
        help="use at most N frames of each source",
    )
    t.add_argument("--stride", type=int, default=1, help="use every STRIDE-th frame (default 1)")
    t.add_argument(
        "--n-features", type=int, default=1000, help="ORB features per image (default 1000)"
    )
    t.add_argument("--right", action="store_true", help="also use the right images")
    t.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    t.set_defaults(func=run_train)
    i = sub.add_parser("info", help="print a vocabulary's size as JSON")
    i.add_argument("vocab", help="vocabulary .npz")
    i.set_defaults(func=run_info)


def run_train(args: argparse.Namespace) -> int:
    """Collect descriptors, train, save; print a one-line JSON summary."""
    from vslam.slam.places.vocabulary import Vocabulary, descriptors_from_sequences

    for name, val, lo in (
        ("--k", args.k, 2),
        ("--levels", args.levels, 1),
        ("--stride", args.stride, 1),
        ("--n-features", args.n_features, 1),
    ):
        if val < lo:
            raise SettingsError(f"vocab train: {name} must be >= {lo}, got {val}")
    if args.max_frames_per_source is not None and args.max_frames_per_source < 1:
        raise SettingsError(
            f"vocab train: --max-frames-per-source must be >= 1, got {args.max_frames_per_source}"
        )
    if args.k**args.levels > 2_000_000:
        raise SettingsError(
            f"vocab train: k^levels = {args.k**args.levels} words is too many (limit 2,000,000)"
        )
    t0 = time.perf_counter()
    desc, ids = descriptors_from_sequences(
        args.sources,
        max_frames_per_source=args.max_frames_per_source,
        stride=args.stride,
        n_features=args.n_features,
        use_right=args.right,
    )
    t1 = time.perf_counter()
    vocab = Vocabulary.train(desc, k=args.k, levels=args.levels, seed=args.seed, image_ids=ids)
    vocab.save(args.out)
    summary = {
        "out": str(args.out),
        "k": vocab.k,
        "levels": vocab.levels,
        "words": vocab.n_words,
        "descriptors": len(desc),
        "images": len(set(ids.tolist())),
        "extract_s": round(t1 - t0, 2),
        "train_s": round(time.perf_counter() - t1, 2),
    }
    sys.stdout.write(json.dumps(summary) + "\n")
    return 0


def run_info(args: argparse.Namespace) -> int:
    """Print k, levels and word count of a vocabulary file."""
    from vslam.slam.places.vocabulary import Vocabulary

    vocab = Vocabulary.load(args.vocab)
    info = {
        "vocab": str(args.vocab),
        "k": vocab.k,
        "levels": vocab.levels,
        "words": vocab.n_words,
        "nodes": len(vocab.node_desc),
    }
    sys.stdout.write(json.dumps(info) + "\n")
    return 0
