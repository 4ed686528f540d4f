"""An on-disk cache of the haze estimator's tables (:func:`marsopnav.scenes.haze_single_scatter.haze_tables`).

A cold build of the tables takes seconds of NumPy; every process that renders or tests with the single-scatter
haze needs them (render workers, test processes), so each build is stored once and read by the others.

* Where: ``$MARSOPNAV_CACHE_DIR`` if set (``off``, ``none``, ``0`` or empty: no disk cache), else
  ``$XDG_CACHE_HOME/marsopnav``, else ``~/.cache/marsopnav`` (no home folder: no disk cache); the files are
  ``haze-tables/<key digest>.npz`` (about 3 MB each, uncompressed).
* The key (:func:`table_key`): everything the tables depend on. The shell itself (its layer boundaries and
  extinctions, which carry the optical depth, scale height, top and layers of the haze, the single-scattering albedo,
  the asymmetry and the delta scaling's forward fraction), the sphere's radius, the ground's albedo, the grids
  (:data:`~marsopnav.scenes.haze_single_scatter.TABLE_GRIDS`), the cosine range
  (:data:`~marsopnav.scenes.haze_single_scatter.MU_MIN`) and
  :data:`~marsopnav.scenes.haze_single_scatter.TABLES_VERSION`, bumped with every change of the maths, and the
  SHA-256 of that module's source (so an edit that forgot the bump still misses; any edit costs one rebuild). The
  tables are grey (per unit solar irradiance): the band enters only through the ground's albedo
  (``band_ground_albedo``), so no wavelength is part of the key. A ``DustHaze`` field that does not change the
  shell (``model``, the path tracer's ``max_depth``) does not change the key.
* Trust: a file is used only if it loads, holds the whole key (compared in full, not only its digest), and its
  arrays have the shapes of the grids and are finite. Anything else (truncated, corrupt, unreadable, another key)
  is rebuilt and rewritten, never raised.
* Writes are atomic (a temporary file in the same folder, then ``os.replace``), so concurrent workers never read a
  half-written file; a folder that cannot be written leaves the cache off for that build, with a warning.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np

from . import haze_single_scatter as hs
from .atmosphere import DustHaze

#: The environment variable that moves the cache (or turns it off: ``off``, ``none``, ``0`` or empty).
CACHE_DIR_ENV = "MARSOPNAV_CACHE_DIR"
_OFF = {"", "off", "none", "0"}


def cache_dir() -> Path | None:
    """The cache's folder (module docstring), or ``None`` when :data:`CACHE_DIR_ENV` turns it off."""
    value = os.environ.get(CACHE_DIR_ENV)
    if value is not None:
        return None if value.strip().lower() in _OFF else Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = str(Path.home() / ".cache")
        except RuntimeError:  # no HOME and no passwd entry (some containers): no disk cache
            return None
    return Path(base) / "marsopnav"


@functools.cache
def _builder_digest() -> str:
    """SHA-256 of the source of :mod:`marsopnav.scenes.haze_single_scatter`, which builds the tables: an edit of
    the maths that forgot to bump ``TABLES_VERSION`` still misses the cache."""
    return hashlib.sha256(Path(hs.__file__).read_bytes()).hexdigest()


def table_key(haze: DustHaze, radius_km: float, ground_albedo: float) -> dict:
    """Everything the tables of ``haze`` over a sphere of ``radius_km`` with a ground of ``ground_albedo`` depend
    on, as JSON-able plain values (floats round-trip exactly through JSON)."""
    shell = hs.tables_shell(haze, radius_km)
    return {
        "version": hs.TABLES_VERSION,
        "source_sha256": _builder_digest(),
        "radius_km": float(shell.radius_km),
        "boundaries_km": [float(x) for x in shell.boundaries_km],
        "extinction_per_km": [float(x) for x in shell.extinction_per_km],
        "single_scattering_albedo": float(shell.single_scattering_albedo),
        "asymmetry": float(shell.asymmetry),
        "forward_fraction": float(shell.forward_fraction),
        "ground_albedo": float(ground_albedo),
        "mu_min": float(hs.MU_MIN),
        "grids": hs.TABLE_GRIDS,
    }


def _key_text(key: dict) -> str:
    return json.dumps(key, sort_keys=True, separators=(",", ":"))


def cache_path(folder: Path, key: dict) -> Path:
    """The file of ``key`` in ``folder``: its SHA-256 digest."""
    return folder / "haze-tables" / f"{hashlib.sha256(_key_text(key).encode()).hexdigest()[:32]}.npz"


def _arrays(tables: hs.HazeTables) -> dict:
    t, m = tables.transmittance, tables.multiple
    return {
        "trans_h_km": t.h_km,
        "trans_mu": t.mu,
        "trans_values": t.values,
        "ms_h_km": m.h_km,
        "ms_mu_s": m.mu_s,
        "ms_mu_v": m.mu_v,
        "ms_phi_rad": m.phi_rad,
        "ms_values": m.values,
        "sky_mu": tables.sky_mu,
        "sky_irradiance": tables.sky_irradiance,
    }


def _expected_shapes() -> dict:
    g_t, g_d = hs.TABLE_GRIDS["transmittance_table"], hs.TABLE_GRIDS["diffuse_source_table"]
    n_sky = hs.TABLE_GRIDS["sky_irradiance_table"]["n_mu0"]
    ms = (g_d["n_h"], g_d["n_mu"], g_d["n_v"], g_d["n_phi"])
    return {
        "trans_h_km": (g_t["n_h"],),
        "trans_mu": (g_t["n_mu"],),
        "trans_values": (g_t["n_h"], g_t["n_mu"]),
        "ms_h_km": ms[:1],
        "ms_mu_s": ms[1:2],
        "ms_mu_v": ms[2:3],
        "ms_phi_rad": ms[3:],
        "ms_values": ms,
        "sky_mu": (n_sky,),
        "sky_irradiance": (n_sky,),
    }


def load_tables(path: Path, key: dict, haze: DustHaze, radius_km: float) -> hs.HazeTables | None:
    """The tables stored at ``path`` if the file is sound and holds ``key`` (module docstring), else ``None``."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            if str(npz["key"]) != _key_text(key):
                return None
            arrays = {}
            for name, shape in _expected_shapes().items():
                a = np.array(npz[name], dtype=float)
                if a.shape != shape or not np.all(np.isfinite(a)):
                    return None
                arrays[name] = a
    except Exception:  # a missing, truncated, corrupt or unreadable file is a miss, never an error
        return None
    a = arrays
    return hs.HazeTables(
        hs.tables_shell(haze, radius_km),
        hs.Table2D(a["trans_h_km"], a["trans_mu"], a["trans_values"]),
        hs.DiffuseTable(a["ms_h_km"], a["ms_mu_s"], a["ms_mu_v"], a["ms_phi_rad"], a["ms_values"]),
        a["sky_mu"],
        a["sky_irradiance"],
        float(key["ground_albedo"]),
    )


def store_tables(path: Path, key: dict, tables: hs.HazeTables) -> None:
    """Write ``tables`` under ``key`` to ``path`` atomically (a temporary file in its folder, then a rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, key=np.array(_key_text(key)), **_arrays(tables))
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide the file from the machine's other users
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def cached_haze_tables(haze: DustHaze, radius_km: float, ground_albedo: float) -> hs.HazeTables:
    """:func:`~marsopnav.scenes.haze_single_scatter.build_haze_tables` through the disk cache: read if a sound file
    holds the key, else built and stored (a folder that cannot be written: built, a warning, not stored)."""
    folder = cache_dir()
    if folder is None:
        return hs.build_haze_tables(haze, radius_km, ground_albedo)
    key = table_key(haze, radius_km, ground_albedo)
    path = cache_path(folder, key)
    tables = load_tables(path, key, haze, radius_km)
    if tables is not None:
        return tables
    tables = hs.build_haze_tables(haze, radius_km, ground_albedo)
    try:
        store_tables(path, key, tables)
    except OSError as exc:
        warnings.warn(
            f"haze tables not cached in {path.parent} ({exc}); set {CACHE_DIR_ENV} to move the cache", stacklevel=3
        )
    return tables
