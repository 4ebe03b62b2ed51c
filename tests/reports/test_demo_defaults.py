"""``reports.demo_defaults``: the demo's sequence is the one its comment describes (rough work
site, 238 frames at 20 Hz, ~3.8 m), the quick grid is a valid 4-cell grid, and the module loads
without the heavy libraries it exists to keep out of ``vslam --help``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reports.demo_defaults import DEMO_SEQUENCE, QUICK_GRID
from tuning.grid import Grid, load_grid
from tuning.sweep import validate_cell
from vslam.io.sequences import open_sequence, parse_uri

ROOT = Path(__file__).resolve().parents[2]


def test_demo_sequence_names_the_rough_site_lemniscate() -> None:
    """The URI parses to the synthetic lemniscate with the rough-site preset (a preset file
    that exists), 0.06 laps and seed 0."""
    spec = parse_uri(DEMO_SEQUENCE)
    assert (spec.scheme, spec.location) == ("synthetic", "lemniscate")
    assert spec.params == {"preset": "rough-site", "laps": "0.06", "seed": "0"}
    assert (ROOT / "datasets" / "presets" / "rough-site.yaml").is_file()


def test_demo_sequence_is_as_long_as_its_comment_says() -> None:
    """The comment: 238 frames at 20 Hz, ~3.8 m. Frames must also be 0.06 of a full lap's
    frames (laps scales the duration: 0.06 x 3963 = 237.8 -> 238)."""
    with open_sequence(DEMO_SEQUENCE) as seq:
        n = len(seq)
        gt = seq.ground_truth
    with open_sequence(DEMO_SEQUENCE.replace("laps=0.06", "laps=1")) as lap:
        n_lap = len(lap)
    assert n == 238
    assert n == round(0.06 * n_lap)
    np.testing.assert_allclose(np.diff(gt.timestamps), 0.05, atol=1e-9)  # 20 Hz
    path = float(np.linalg.norm(np.diff(gt.positions, axis=0), axis=1).sum())
    assert path == pytest.approx(3.8, abs=0.1)


def test_quick_grid_is_the_four_cells_its_comment_names(tmp_path: Path) -> None:
    """Loaded as the demo loads it (a YAML file), the grid is nFeatures {1000, 2000} x
    ThDepth {40, 50} with iniThFAST 20 fixed: the 4 cells listed by hand; every cell passes the
    sweep's settings validation."""
    path = tmp_path / "quick_grid.yaml"
    path.write_text(QUICK_GRID)
    grid = load_grid(str(path))
    assert isinstance(grid, Grid)
    assert len(grid) == 4
    cells = sorted(grid.cells(), key=lambda c: (c["ORBextractor.nFeatures"],
                                                c["Stereo.ThDepth"]))
    assert cells == [
        {"ORBextractor.nFeatures": nf, "Stereo.ThDepth": d, "ORBextractor.iniThFAST": 20}
        for nf in (1000, 2000) for d in (40, 50)]
    grid.validate(validate_cell)


def test_importing_the_defaults_loads_no_plotting_or_statistics() -> None:
    """The module's reason to exist: importing it (and the ``demo`` subcommand's parser module
    that uses it) pulls in neither matplotlib nor scipy (checked in a fresh interpreter)."""
    code = ("import sys, reports.demo_defaults, vslam.cli.demo; "
            "print(sorted(m for m in ('matplotlib', 'scipy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stderr
