"""Fuzz: stereo sequence URIs (``vslam.io.sequences.parse_uri`` / ``open_sequence``): random and
structured schemes, locations (missing, empty folders, files, half-made EuRoC/KITTI layouts,
garbage bags), query strings, fragments, unicode, huge numbers.

Property: a parsed spec / an opened sequence, or a VslamError, never another exception.
Synthetic sequences are only opened (never iterated) and kept short, so no frame is rendered.
"""

from __future__ import annotations

from pathlib import Path

from hypothesis import event, given, settings
from hypothesis import strategies as st

from tests.support.fuzz import call_reader, examples, fresh_dir
from vslam.errors import SequenceError, VslamError
from vslam.io.sequences import SequenceSpec, open_sequence, parse_uri
from vslam.io.synthetic.sequence import COMMON_KEYS, PATH_KEYS

SCHEMES = ["euroc", "kitti", "bag", "synthetic", "tum", "http", "c", "", "EUROC", "file"]
LOCATIONS = ["missing", "empty_dir", "file", "mav0_empty", "kitti_root", "bag_garbage",
             "ros2_dir", "lemniscate", "straight", "square-loop", "nosuch", "", "~", "."]
NUMBERS = ["0", "-1", "1e309", "nan", "inf", "1e-320", "99999999999999999999", "0.5", "2",
           "0x10", "1_0", "", "١٢", "abc", "3.0", "-0"]
KEYS = sorted({*COMMON_KEYS, *(k for keys in PATH_KEYS.values() for k in keys), "left",
               "right", "gt", "calib", "tol", "gt_frame", "bogus", "", "é"})


def _make(root: Path, loc: str) -> str:
    """Create what a location names under ``root``; the location text of the URI."""
    p = root / "x"
    if loc == "empty_dir":
        p.mkdir()
    elif loc == "file":
        p.write_text("hello\n")
    elif loc == "mav0_empty":
        (p / "mav0" / "cam0").mkdir(parents=True)
    elif loc == "kitti_root":
        (p / "sequences" / "00" / "image_0").mkdir(parents=True)
        (p / "sequences" / "00" / "calib.txt").write_text("P0: 1 2 3\n")
    elif loc == "bag_garbage":
        p = root / "x.bag"
        p.write_bytes(b"#ROSBAG V2.0\n\x00\x01garbage")
    elif loc == "ros2_dir":
        p.mkdir()
        (p / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 99}\n")
    elif loc in ("lemniscate", "straight", "square-loop", "nosuch", "", "~", "."):
        return loc
    return str(p)


GOOD_VALUES = ["0", "1", "2", "0.5", "3.0", "12", "100"]


@st.composite
def uri_case(draw: st.DrawFn) -> tuple[str, str, list[tuple[str, str]], str | None, str]:
    """(scheme, location kind, query pairs, fragment, raw suffix) of one URI, mostly nearly
    valid: a known scheme with a fitting location and known keys, one part odd."""
    scheme = draw(st.one_of(st.sampled_from(SCHEMES), st.text(max_size=6))
                  if draw(st.integers(0, 9)) == 0 else st.sampled_from(SCHEMES[:4]))
    fitting = {"synthetic": ["lemniscate", "straight", "square-loop"], "euroc": ["mav0_empty"],
               "kitti": ["kitti_root"], "bag": ["bag_garbage", "ros2_dir"]}.get(scheme, [])
    loc = draw(st.sampled_from(fitting) if fitting and draw(st.booleans())
               else st.sampled_from(LOCATIONS))
    odd = draw(st.integers(0, 3)) == 0
    key = st.one_of(st.sampled_from(KEYS), st.text(max_size=5)) if odd else st.sampled_from(KEYS)
    val = (st.one_of(st.sampled_from(NUMBERS), st.text(max_size=6)) if odd
           else st.sampled_from(GOOD_VALUES))
    pairs = draw(st.lists(st.tuples(key, val), max_size=4, unique_by=lambda kv: kv[0]))
    frag = draw(st.one_of(st.none(), st.sampled_from(["00", "90", "", "#", "a?b"]),
                          st.text(max_size=5)))
    raw = draw(st.sampled_from(["?", "&", "=", "?=&&", "%", "%zz", " "]) if odd
               else st.just(""))
    return scheme, loc, pairs, frag, raw


#: Sizes far past what a synthetic sequence may hold (billions of poses, 36 M INS samples):
#: refused before anything is allocated.
HUGE = [[("laps", "1000"), ("speed", "0.01")], [("duration", "36000"), ("rate", "200")],
        [("duration", "36000"), ("ins_rate", "1000")], [("distance", "99999"), ("speed", "0.01")]]


def _synthetic_small(scheme: str, pairs: list[tuple[str, str]], huge: int | None
                     ) -> list[tuple[str, str]]:
    """For synthetic URIs: drop the options that size the sequence and pin a short duration
    (opening builds the whole path and INS arrays), or set one of the :data:`HUGE` sizes."""
    if scheme != "synthetic":
        return pairs
    sizing = {"duration", "laps", "distance", "side", "speed", "rate", "ins_rate", "preset"}
    kept = [(k, v) for k, v in pairs if k not in sizing]
    return kept + (HUGE[huge] if huge is not None else [("duration", "1"), ("rate", "5")])


@settings(max_examples=examples("uri"))
@given(uri_case(), st.booleans(), st.one_of(st.none(), st.integers(0, len(HUGE) - 1)))
def test_fuzz_sequence_uri(case: tuple[str, str, list[tuple[str, str]], str | None, str],
                           bare: bool, huge: int | None) -> None:
    """parse_uri and open_sequence on one generated URI: a spec/sequence or a VslamError; a
    synthetic sequence of a huge size is refused."""
    scheme, loc, pairs, frag, raw = case
    with fresh_dir() as d:
        location = _make(d, loc)
        pairs = _synthetic_small(scheme, pairs, huge)
        query = "&".join(f"{k}={v}" for k, v in pairs)
        uri = ("" if bare else f"{scheme}:") + location + (f"?{query}" if query else "") + raw
        if frag is not None:
            uri += f"#{frag}"
        spec = call_reader(lambda: parse_uri(uri), f"parse_uri({uri!r})")
        if isinstance(spec, VslamError):
            event("parse -> error")
            return
        assert isinstance(spec, SequenceSpec) and spec.location, uri
        sized = spec.params.get("duration") == "1" or huge is not None
        if spec.scheme == "synthetic" and not sized:
            event("synthetic unsized: not opened")
            return
        seq = call_reader(lambda: open_sequence(uri), f"open_sequence({uri!r})")
        event(f"{spec.scheme} open -> {'error' if isinstance(seq, VslamError) else 'value'}")
        if spec.scheme == "synthetic" and huge is not None:
            assert isinstance(seq, VslamError), f"huge synthetic sequence opened: {uri!r}"
        if not isinstance(seq, VslamError):
            try:
                assert len(seq) >= 0 and seq.camera.width > 0, uri
            finally:
                seq.close()


def test_regression_inputs_the_fuzzing_found() -> None:
    """``~user`` naming no user (once a RuntimeError) and sizes of billions of poses (once
    allocated before any check) are one SequenceError."""
    for uri in ("~&", "~nosuchuser_vslam/x", "kitti:~nosuchuser_vslam/x#00"):
        result = call_reader(lambda: open_sequence(uri), uri)  # noqa: B023 - called at once
        assert isinstance(result, VslamError), result
        assert "does not exist" in str(result) or "not found" in str(result), result
    for pairs in HUGE:
        uri = "synthetic:lemniscate?" + "&".join(f"{k}={v}" for k, v in pairs)
        if ("distance", "99999") in pairs:
            uri = uri.replace("lemniscate", "straight")
        result = call_reader(lambda: open_sequence(uri), uri)  # noqa: B023 - called at once
        assert isinstance(result, SequenceError) and "2000000" in str(result), result
