"""The demo's defaults, in a module without heavy imports, so ``vslam --help`` and every
subcommand's parser can show them without loading the pipeline (matplotlib, scipy.stats)."""

from __future__ import annotations

__all__ = ["DEMO_SEQUENCE", "QUICK_GRID"]

#: The sweep's sequence: ~5 m of the 19 m × 10 m lemniscate at 20 Hz (about 320 frames).
DEMO_SEQUENCE = "synthetic:lemniscate?laps=0.08&seed=0"
#: ``--quick``'s grid (4 cells), written to ``OUT/quick_grid.yaml``.
QUICK_GRID = ("grid:\n  ORBextractor.nFeatures: [1000, 2000]\n"
              "  Stereo.ThDepth: [40, 50]\nfixed:\n  ORBextractor.iniThFAST: 20\n")
