"""Test images with corners at every pyramid level, shared by the front-end tests."""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["textured_image"]


def textured_image(shape: tuple[int, int], seed: int, contrast: float = 1.0) -> np.ndarray:
    """Noise at several scales (2-32 px), stretched to 0..255: corners at every pyramid level."""
    rng = np.random.default_rng(seed)
    h, w = shape
    acc = np.zeros(shape, dtype=np.float64)
    for cell in (2, 4, 8, 16, 32):
        small = rng.standard_normal((h // cell + 2, w // cell + 2))
        acc += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC) * math.sqrt(cell)
    acc = (acc - acc.mean()) / acc.std()
    return np.clip(128 + 40 * contrast * acc, 0, 255).astype(np.uint8)
