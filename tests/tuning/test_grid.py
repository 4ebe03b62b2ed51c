"""Grid expansion, grid files and settings hashes."""

from __future__ import annotations

from pathlib import Path

import pytest

from tuning.grid import PAPER_GRID, Grid, SearchSpace, load_grid, settings_hash
from vslam.errors import InputFileError, SettingsError


def test_paper_grid_is_the_papers_twelve_cells() -> None:
    cells = PAPER_GRID.cells()
    assert len(cells) == len(PAPER_GRID) == 12
    combos = {(c["ORBextractor.nFeatures"], c["ORBextractor.iniThFAST"], c["Stereo.ThDepth"])
              for c in cells}
    assert combos == {(n, f, d) for n in (1000, 2000, 3000) for f in (12, 20) for d in (40, 50)}
    assert all(c["ORBextractor.minThFAST"] == 7 for c in cells)
    assert len({settings_hash(c) for c in cells}) == 12


def test_hash_ignores_order_and_int_float_spelling() -> None:
    a = {"ORBextractor.nFeatures": 2000, "Stereo.ThDepth": 40}
    b = {"Stereo.ThDepth": 40.0, "ORBextractor.nFeatures": 2000}
    assert settings_hash(a) == settings_hash(b)
    assert settings_hash(a) != settings_hash({**a, "Stereo.ThDepth": 50})
    assert len(settings_hash(a)) == 16


def test_hash_is_the_slams_one_function() -> None:
    """Issue 18: one settings hash. A cell hashes like the SLAM settings it produces, so an
    alias, or a key set to its ORB-SLAM3 default, is the same cell; an unknown key is refused."""
    from vslam.slam.settings import Settings
    from vslam.slam.settings import settings_hash as slam_hash

    assert settings_hash({}) == slam_hash(Settings())
    assert settings_hash({"ORBextractor.nFeatures": 2000}) == slam_hash(
        Settings(n_features=2000))
    assert settings_hash({"ThDepth": 50}) == settings_hash({"Stereo.ThDepth": 50})
    base = {"ORBextractor.nFeatures": 2000}
    assert settings_hash({**base, "ORBextractor.minThFAST": 7}) == settings_hash(base)
    assert settings_hash({**base, "ORBextractor.minThFAST": 8}) != settings_hash(base)
    with pytest.raises(SettingsError, match="unknown settings key 'nope'"):
        settings_hash({"nope": 1})


def test_grid_file_with_fixed_and_search_space(tmp_path: Path) -> None:
    f = tmp_path / "g.yaml"
    f.write_text("grid:\n  ORBextractor.nFeatures: [500, 800]\n  Stereo.ThDepth: [35]\n"
                 "fixed:\n  ORBextractor.iniThFAST: 15\n")
    grid = load_grid(str(f))
    assert isinstance(grid, Grid)
    assert grid.cells() == [
        {"ORBextractor.iniThFAST": 15, "ORBextractor.nFeatures": 500, "Stereo.ThDepth": 35},
        {"ORBextractor.iniThFAST": 15, "ORBextractor.nFeatures": 800, "Stereo.ThDepth": 35},
    ]
    s = tmp_path / "s.yaml"
    s.write_text("ORBextractor.nFeatures: {low: 800, high: 3000, int: true}\n")
    space = load_grid(str(s))
    assert isinstance(space, SearchSpace)
    assert space.ranges == (("ORBextractor.nFeatures", 800.0, 3000.0, True),)


def test_bad_grid_files(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match=r"nope\.yaml"):
        load_grid(str(tmp_path / "nope.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("ORBextractor.nFeatures: {low: 5}\n")
    with pytest.raises(SettingsError, match="needs 'low' and 'high'"):
        load_grid(str(bad))
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(SettingsError, match="expected a mapping"):
        load_grid(str(bad))
    with pytest.raises(SettingsError, match="no values"):
        Grid((("a", ()),))
