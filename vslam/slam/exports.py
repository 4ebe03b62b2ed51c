"""Kept for imports written before the helper moved to :mod:`vslam.exports` (its home now that
every package top uses it)."""

from __future__ import annotations

from vslam.exports import lazy_getattr

__all__ = ["lazy_getattr"]
