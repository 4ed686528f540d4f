"""The on-disk cache of the haze estimator's tables (:mod:`marsopnav.scenes.haze_table_cache`): a hit gives the
tables a fresh build gives, a corrupt file is rebuilt, any change of what the tables depend on misses.

Every test uses its own temporary cache folder and small grids (the real build on a coarse grid, well under a second),
so none depends on a cache left by an earlier run.
"""

import inspect
import warnings

import numpy as np
import pytest

from marsopnav.scenes import haze_single_scatter as hs
from marsopnav.scenes import haze_table_cache as hc
from marsopnav.scenes.atmosphere import DustHaze

R_KM = 3389.5
SMALL_GRIDS = {
    "transmittance_table": {"n_h": 31, "n_mu": 101},
    "diffuse_source_table": {
        "n_h": 4,
        "n_mu": 7,
        "n_v": 5,
        "n_phi": 3,
        "n_dir_mu": 6,
        "n_dir_phi": 8,
        "n_steps": 8,
    },
    "sky_irradiance_table": {"n_mu0": 9, "n_dir_mu": 4, "n_dir_phi": 6, "n_steps": 8},
}


@pytest.fixture
def builds(tmp_path, monkeypatch):
    """A fresh cache folder, the small grids, and the list of the builds the cache asked for."""
    monkeypatch.setenv(hc.CACHE_DIR_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(hs, "TABLE_GRIDS", SMALL_GRIDS)
    calls = []
    build = hs.build_haze_tables

    def counted(*args):
        calls.append(args)
        return build(*args)

    monkeypatch.setattr(hs, "build_haze_tables", counted)
    return calls


def _assert_same(a: hs.HazeTables, b: hs.HazeTables) -> None:
    for name in ("radius_km", "single_scattering_albedo", "asymmetry", "forward_fraction"):
        assert getattr(a.shell, name) == getattr(b.shell, name)
    np.testing.assert_array_equal(a.shell.boundaries_km, b.shell.boundaries_km)
    np.testing.assert_array_equal(a.shell.extinction_per_km, b.shell.extinction_per_km)
    for x, y in ((a.transmittance, b.transmittance), (a.multiple, b.multiple)):
        for field in x.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(x, field), getattr(y, field))
    np.testing.assert_array_equal(a.sky_mu, b.sky_mu)
    np.testing.assert_array_equal(a.sky_irradiance, b.sky_irradiance)
    assert a.ground_albedo == b.ground_albedo


HAZE = DustHaze(optical_depth=0.4, model="single-scatter")


def test_a_cache_hit_returns_the_tables_of_a_fresh_build(builds):
    first = hc.cached_haze_tables(HAZE, R_KM, 0.2)
    assert len(builds) == 1
    again = hc.cached_haze_tables(HAZE, R_KM, 0.2)
    assert len(builds) == 1  # read from the file, not built
    _assert_same(again, first)
    _assert_same(again, hs.build_haze_tables(HAZE, R_KM, 0.2))
    # The haze's render model leaves the shell alone: the same entry.
    hc.cached_haze_tables(DustHaze(optical_depth=0.4, model="volumetric"), R_KM, 0.2)
    assert len(builds) == 2  # the direct build just above, no other
    assert len(list(hc.cache_dir().glob("haze-tables/*.npz"))) == 1


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty", "nan", "other key"])
def test_a_corrupt_cache_file_is_rebuilt(builds, damage):
    fresh = hc.cached_haze_tables(HAZE, R_KM, 0.2)
    (path,) = hc.cache_dir().glob("haze-tables/*.npz")
    data = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        path.write_bytes(b"not a table" * 100)
    elif damage == "empty":
        path.write_bytes(b"")
    else:
        with np.load(path) as npz:
            arrays = dict(npz)
        if damage == "nan":
            arrays["ms_values"][0, 0, 0, 0] = np.nan
        else:
            arrays["key"] = np.array(str(arrays["key"]).replace('"version":', '"version":-'))
        with open(path, "wb") as f:
            np.savez(f, **arrays)
    got = hc.cached_haze_tables(HAZE, R_KM, 0.2)
    assert len(builds) == 2  # rebuilt, not trusted, not raised
    _assert_same(got, fresh)
    hc.cached_haze_tables(HAZE, R_KM, 0.2)
    assert len(builds) == 2  # and the rewritten file is sound


def test_changing_what_the_tables_depend_on_misses(builds, monkeypatch):
    base = hc.table_key(HAZE, R_KM, 0.2)
    changed = [
        (DustHaze(optical_depth=0.5), R_KM, 0.2),
        (DustHaze(optical_depth=0.4, scale_height_km=10.0), R_KM, 0.2),
        (DustHaze(optical_depth=0.4, layers=4), R_KM, 0.2),
        (DustHaze(optical_depth=0.4, asymmetry=0.6), R_KM, 0.2),
        (DustHaze(optical_depth=0.4, single_scattering_albedo=0.9), R_KM, 0.2),
        (HAZE, R_KM + 1.0, 0.2),
        (HAZE, R_KM, 0.21),
    ]
    paths = {hc.cache_path(hc.cache_dir(), base)}
    for args in changed:
        assert hc.table_key(*args) != base
        paths.add(hc.cache_path(hc.cache_dir(), hc.table_key(*args)))
    assert len(paths) == len(changed) + 1
    hc.cached_haze_tables(HAZE, R_KM, 0.2)
    hc.cached_haze_tables(*changed[0])
    assert len(builds) == 2
    # A new version of the maths, or another grid, misses too.
    monkeypatch.setattr(hs, "TABLES_VERSION", hs.TABLES_VERSION + 1)
    assert hc.table_key(HAZE, R_KM, 0.2) != base
    hc.cached_haze_tables(HAZE, R_KM, 0.2)
    assert len(builds) == 3
    monkeypatch.setattr(hs, "TABLE_GRIDS", {**SMALL_GRIDS, "transmittance_table": {"n_h": 31, "n_mu": 99}})
    hc.cached_haze_tables(HAZE, R_KM, 0.2)
    assert len(builds) == 4


def test_the_cache_can_be_turned_off_and_an_unwritable_folder_only_warns(builds, tmp_path, monkeypatch):
    monkeypatch.setenv(hc.CACHE_DIR_ENV, "off")
    assert hc.cache_dir() is None
    hc.cached_haze_tables(HAZE, R_KM, 0.2)
    hc.cached_haze_tables(HAZE, R_KM, 0.2)
    assert len(builds) == 2
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv(hc.CACHE_DIR_ENV, str(blocker))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tables = hc.cached_haze_tables(HAZE, R_KM, 0.2)
    assert tables.multiple.values.shape == (4, 7, 5, 3)
    assert any(hc.CACHE_DIR_ENV in str(w.message) for w in caught)


def test_the_default_folder_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv(hc.CACHE_DIR_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert hc.cache_dir() == tmp_path / "marsopnav"


def test_the_keyed_grids_are_the_functions_defaults():
    # TABLE_GRIDS is what build_haze_tables passes and what the key holds; the functions' own defaults must agree,
    # or a call with defaults would build other tables than the cached ones.
    for name, grid in hs.TABLE_GRIDS.items():
        params = inspect.signature(getattr(hs, name)).parameters
        assert {k: params[k].default for k in grid} == grid
