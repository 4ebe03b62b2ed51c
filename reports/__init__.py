"""reports: turns sweep and closed-loop result folders into tables, PNG plots, a static HTML
report and Rerun recordings. The top of the dependency chain.

Public names are imported on first use (``vslam.exports``), so a subcommand that only
needs a default from here does not pay for matplotlib."""

from __future__ import annotations

from vslam.exports import lazy_getattr

__all__ = ["Report", "build_report"]

__getattr__ = lazy_getattr(__name__, {"Report": "html", "build_report": "html"})
