"""The demo's defaults, in a module without heavy imports, so ``vslam --help`` and every
subcommand's parser can show them without loading the pipeline (matplotlib, scipy.stats)."""

from __future__ import annotations

__all__ = ["DEMO_SEQUENCE", "QUICK_GRID"]

#: The sweep's sequence: ~3.8 m of the 19 m × 10 m lemniscate at 20 Hz (238 frames) on the rough
#: work site (``datasets/presets/rough-site.yaml``: rough ground, vibration, calibration
#: errors, changing light), where settings can matter; the old world is ``preset=default``.
DEMO_SEQUENCE = "synthetic:lemniscate?preset=rough-site&laps=0.06&seed=0"
#: ``--quick``'s grid (4 cells), written to ``OUT/quick_grid.yaml``.
QUICK_GRID = ("grid:\n  ORBextractor.nFeatures: [1000, 2000]\n"
              "  Stereo.ThDepth: [40, 50]\nfixed:\n  ORBextractor.iniThFAST: 20\n")
