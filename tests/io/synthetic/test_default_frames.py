"""The default world is unchanged by the work-site options: its first frames hash as before.

The hashes were computed at commit aa5af81 (before rough terrain, calibration errors and light
were added) with::

    python - <<'X'
    import hashlib
    from vslam.io.sequences import open_sequence
    s = open_sequence(URI)
    f = s.frame(i); print(hashlib.sha256(f.left.tobytes() + f.right.tobytes()).hexdigest())
    X
"""

from __future__ import annotations

import hashlib

import pytest

from vslam.io.sequences import open_sequence

BEFORE = {
    ("synthetic:lemniscate?laps=0.2", 0):
        "f86b4188bf129a8e5d18f8385bb6b9f16bac0018816fc50e4f3ed576903ecb08",
    ("synthetic:lemniscate?laps=0.2", 7):
        "b71ce467adeb48ba1287760fc10d912a7ef3fb986d151351a2bb42c202f09b51",
    ("synthetic:lemniscate?laps=0.2", 40):
        "82aa05700275d99b2cf6910b11953577b8018e5f9370641502186dde9b734c9d",
    ("synthetic:lemniscate?laps=0.2&blur=0.5&seed=3", 0):
        "7b5975509b894477e8d57322446416004129d124f518a353ce293c9d67c1f863",
    ("synthetic:lemniscate?laps=0.2&blur=0.5&seed=3", 40):
        "bdb8b2c6a72c718b720d1be2d572c45e374e8a06cda87ccf52e0531ee3c209ca",
}


@pytest.mark.parametrize(("uri", "index"), sorted(BEFORE))
def test_default_preset_frames_hash_as_before(uri: str, index: int) -> None:
    with open_sequence(uri) as seq:
        f = seq.frame(index)  # type: ignore[attr-defined]
        h = hashlib.sha256(f.left.tobytes() + f.right.tobytes()).hexdigest()
    assert h == BEFORE[(uri, index)]


def test_explicit_default_preset_same_as_bare() -> None:
    a = open_sequence("synthetic:lemniscate?laps=0.2&preset=default")
    b = open_sequence("synthetic:lemniscate?laps=0.2")
    assert a.camera == b.camera == a.true_camera  # type: ignore[attr-defined]
    assert (a.ground_truth.positions == b.ground_truth.positions).all()  # type: ignore[union-attr]
