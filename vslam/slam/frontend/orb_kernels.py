"""Compiled (numba) kernels of the ORB extractor: intensity-centroid moments and rBRIEF bits.

Each kernel is a per-keypoint loop over a small patch that numpy can only express through large
gathers and temporaries, and that OpenCV only offers behind one Python ``cv2.KeyPoint`` per
feature (``ORB.compute``). They reproduce OpenCV's results bit for bit (the tests compare
against ``cv2.ORB.compute`` and brute-force moments) and release the GIL,
so the two images of a stereo pair run truly in parallel. ``cache=True`` keeps the machine code
on disk next to this file: a warm process loads it instead of compiling.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["BRIEF_PATTERN", "centroid_moments", "rbrief_bits"]

_PATTERN_HEX = (
    "08fd0905040207f4f509f80207f40cf302f3020c01f90106fef6fefcf3f3f5f8f3fdf4f70a040b09f3f8f8f7f507f70c"
    "07070c06fcfbfd00f302f4fdf700f9050cfa0cfffd06fe0cfaf3fcf80bf30cf80407050105fd0afd03f9060cf8f9fafe"
    "fe0bfff6f30cf80af903fbfdfc02fd07f6f4fa0b05f406f905fa07ff010004fb090b0bf30407040c02ff0404fcf4fe07"
    "f8fbf9f6040b090c00f801f3f3fef802fdfefe03fa09fcf7080c0a070009010307fb0bf6f3faf5000a070c01fafdfa0c"
    "0af70cfcf308f8f4f300f8fc0303070805070af9ff0701f403f6050602fc03f6f300f305f3f9f40cf303f508f90cfc07"
    "06f60c08f7fff9fafefb000cf405f90503f608f3f9f9fc05fdfefff9020905f5f5f3fbf3ff0600ff05fd0502fcf3fc0c"
    "f7faf706f4f6f8fc0a020cfd070c0c0cf9f3fa05fc09fd0407ff0c02f906fb01f30bf405fd07fefa07f80cf9f3f9f5f4"
    "01fd0c0c02fa0300fc03fef3fff30109070108fa01ff030c09010c06fff7ff03f3f3f60507070a0c0cfb0c090603070b"
    "05f3060a02f40203030804fa02060cf309f40a03f804f909f50cfcfa010c02f806f707fc020303fe06030b0003fd08f8"
    "07080903f5fbfafcf60bfb0afbf8fd0cf605f70008ff0cfa04fa06f5f60cf80704fe0607fe00fe0cfbf8fb0207fa0a0c"
    "f7f3f8f8fbf3fbfe08f809f3f7f5f70001f801fe07fc0901fe01fffc0bfa0cf5f4f7fa040307070c05050a0800fc0208"
    "f70cfbf30007020cff020107050b07f7030506f8f3fcf809fb09fdfdfcf9fdf406050800f906fa0cf306fbfe01f6030a"
    "040108fcfefe02f302f40c0cfef300fa04010903faf6fdfbfdf3ff0107050cf504fe05f9f309f7fb0701080607f80706"
    "f9fcf901f80bf9f8f306f4f8020403090afb0c03fafbfa0708fd09f802f40208f5fef603f4f3f9f7f500f6fb05fd0b08"
    "fef3ff0cfff80009f3f5f4fbf6fef60bfd09fef302fd0302f7f3fc00fc06fdf6fc0cfef9faf5fc0906fd060bf30bfb05"
    "0b0b0c0607fb0cfeff0c0007fcf8fdfef901fa07f3f4f8f3f9fefaf8f805faf7fbfffc05f307f80a010505f301000af3"
    "090c0aff05f80af7ff0b01f3f7fdfa02fff6010cf301f8f608f50afa02f303fa07f30cf7f6f6fbf9f6f8f8f304fa0805"
    "030c08f3fc02fdfd05f30af404f305fff709fc03000303f7f401fa01030204f8f6f6f60908f30c0cf8f4fafb02020307"
    "0a060bf8060808f4f90afa05fdf7fd09fff3ff05fdf9fd04f8fef80304020c0c02fb030b06f70bf303ff070c0bff0c04"
    "fd00fd0604f5040c02fc0201f6faf801f307f501f30cf5f306000bf300ff0104f303f7fef708fafdf3faf8fe05f7080a"
    "020703f7fffaffff09050bfe0bfd0cf803000305ff04000a03fa0405f300f60505080c0b080909fa07fc08f4f604f609"
    "07030c0409f90afe07000cfefffa00f5"
)
BRIEF_PATTERN: NDArray[np.int8] = np.frombuffer(bytes.fromhex(_PATTERN_HEX), dtype=np.int8).reshape(
    256, 4
)
"""The learned 256-pair rBRIEF pattern (x1, y1, x2, y2 per bit, bit ``k`` of byte ``k // 8``
at position ``k % 8``): the one OpenCV's ORB and ORB-SLAM use, recovered from ``cv2.ORB.compute``
by probing it with impulse images (``tests/slam/frontend/test_features.py`` checks every bit)."""


@numba.njit(cache=True, nogil=True)
def centroid_moments(
    img: NDArray[np.uint8], xs: NDArray[np.int64], ys: NDArray[np.int64], umax: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Moments m01 = Σ v·I and m10 = Σ u·I over the circular patch around each (x, y).

    Rows ±v are read together (the patch is symmetric), as OpenCV's ICAngle does; ``img`` must
    be C-contiguous; the sums are exact (integers).
    """
    n = xs.shape[0]
    r = umax.shape[0] - 1
    w = img.shape[1]
    flat = img.ravel()
    m01 = np.zeros(n, dtype=np.int64)
    m10 = np.zeros(n, dtype=np.int64)
    for i in range(n):
        centre = ys[i] * w + xs[i]
        b = 0
        for u in range(-r, r + 1):
            b += u * np.int64(flat[centre + u])
        a = 0
        for v in range(1, r + 1):
            half = umax[v]
            v_sum = 0
            for u in range(-half, half + 1):
                lo = np.int64(flat[centre - v * w + u])
                hi = np.int64(flat[centre + v * w + u])
                v_sum += hi - lo
                b += u * (hi + lo)
            a += v * v_sum
        m01[i] = a
        m10[i] = b
    return m01, m10


@numba.njit(cache=True, nogil=True)
def rbrief_bits(
    blurred: NDArray[np.uint8],
    xs: NDArray[np.int64],
    ys: NDArray[np.int64],
    cos_a: NDArray[np.float32],
    sin_a: NDArray[np.float32],
    pattern: NDArray[np.float32],
) -> NDArray[np.uint8]:
    """Steered BRIEF: bit k = I(R·p1) < I(R·p2) on the blurred level, rounded as OpenCV does.

    The offsets are rotated in float32 and rounded half to even (``cvRound``); each byte is
    gathered in a register. ``blurred`` must be C-contiguous.
    """
    n = xs.shape[0]
    w = blurred.shape[1]
    flat = blurred.ravel()
    out = np.zeros((n, 32), dtype=np.uint8)
    for i in range(n):
        a = cos_a[i]
        b = sin_a[i]
        centre = ys[i] * w + xs[i]
        for byte in range(32):
            bits = 0
            for j in range(8):
                k = byte * 8 + j
                x1 = pattern[k, 0] * a - pattern[k, 1] * b
                y1 = pattern[k, 0] * b + pattern[k, 1] * a
                x2 = pattern[k, 2] * a - pattern[k, 3] * b
                y2 = pattern[k, 2] * b + pattern[k, 3] * a
                o1 = int(np.rint(y1)) * w + int(np.rint(x1))
                o2 = int(np.rint(y2)) * w + int(np.rint(x2))
                bits |= (flat[centre + o1] < flat[centre + o2]) << j
            out[i, byte] = bits
    return out
