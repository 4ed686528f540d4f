"""Spectra on a common wavelength grid: the Sun, Mars' reflectance shape and camera spectral responses.

All spectra are sampled on :data:`GRID_NM` (1 nm bins from 300 to 1200 nm, values at bin centres). Units:
wavelengths in nm; solar spectral irradiance in W m^-2 nm^-1; reflectances and responses dimensionless.

Sources
-------
* Sun: the ASTM G-173-03 extraterrestrial spectrum (Gueymard 2004), as colour-science 0.4.7 ships it
  (``SD_ASTMG173_ETR``: 280-4000 nm, 1347.9 W m^-2 over that range, for 1 au), bin-averaged onto the grid so
  that band integrals are preserved, and scaled only by ``(1 au / r)^2``.
* Mars: the shape of the reflectance spectrum follows the disk-integrated geometric albedos of Mallama et al.
  (2017), U 0.060, B 0.088, V 0.170, R 0.288, I 0.330, placed at the Johnson-Cousins effective wavelengths of
  Bessell (2005, ARA&A 43, 293, Table 1: 366, 438, 545, 641, 798 nm), joined linearly and held flat outside.
  It is normalized to 1 at V (545 nm). A band average is not a monochromatic value, so this is an
  approximation at the few-percent level; it fixes colours, not absolute albedo.
* Default camera response: a generic front-illuminated silicon sensor's quantum efficiency (typical values,
  not a product's) times a flat optics transmission of 0.90 (generic anti-reflection-coated refractive optics).
"""

from __future__ import annotations

import csv
import functools
from pathlib import Path

import numpy as np

from .errors import UserInputError

#: Wavelength bin edges and centres of the common grid, nm.
GRID_EDGES_NM = np.arange(300.0, 1201.0, 1.0)
GRID_NM = 0.5 * (GRID_EDGES_NM[:-1] + GRID_EDGES_NM[1:])
GRID_STEP_NM = 1.0

#: Johnson-Cousins effective wavelengths (nm) and Mars' geometric albedos (Mallama et al. 2017).
UBVRI_WAVELENGTH_NM = {"U": 366.0, "B": 438.0, "V": 545.0, "R": 641.0, "I": 798.0}
MARS_GEOMETRIC_ALBEDO = {"U": 0.060, "B": 0.088, "V": 0.170, "R": 0.288, "I": 0.330}

# Generic front-illuminated silicon CMOS quantum efficiency (typical shape; not a specific product).
_GENERIC_SILICON_QE = np.array(
    [
        (300, 0.02),
        (350, 0.10),
        (400, 0.30),
        (450, 0.45),
        (500, 0.55),
        (550, 0.60),
        (600, 0.60),
        (650, 0.56),
        (700, 0.49),
        (750, 0.41),
        (800, 0.33),
        (850, 0.25),
        (900, 0.17),
        (950, 0.10),
        (1000, 0.05),
        (1050, 0.02),
        (1100, 0.005),
        (1150, 0.0),
        (1200, 0.0),
    ]
)
GENERIC_OPTICS_TRANSMISSION = 0.90


# Johnson-Cousins passbands (normalized transmission), after Bessell (1990), PASP 102, 1181, Table 2, at 10 nm
# (5 nm for U). Used for band-integrated photometry of renders (``johnson:V`` etc.).
_BESSELL = {
    "U": [
        (300, 0.0),
        (305, 0.016),
        (310, 0.068),
        (315, 0.167),
        (320, 0.287),
        (325, 0.423),
        (330, 0.560),
        (335, 0.673),
        (340, 0.772),
        (345, 0.841),
        (350, 0.905),
        (355, 0.943),
        (360, 0.981),
        (365, 0.993),
        (370, 1.0),
        (375, 0.989),
        (380, 0.916),
        (385, 0.804),
        (390, 0.625),
        (395, 0.423),
        (400, 0.238),
        (405, 0.114),
        (410, 0.051),
        (415, 0.019),
        (420, 0.0),
    ],
    "B": [
        (360, 0.0),
        (370, 0.030),
        (380, 0.134),
        (390, 0.567),
        (400, 0.920),
        (410, 0.978),
        (420, 1.0),
        (430, 0.978),
        (440, 0.935),
        (450, 0.853),
        (460, 0.740),
        (470, 0.640),
        (480, 0.536),
        (490, 0.424),
        (500, 0.325),
        (510, 0.235),
        (520, 0.150),
        (530, 0.095),
        (540, 0.043),
        (550, 0.009),
        (560, 0.0),
    ],
    "V": [
        (470, 0.0),
        (480, 0.030),
        (490, 0.163),
        (500, 0.458),
        (510, 0.780),
        (520, 0.967),
        (530, 1.0),
        (540, 0.973),
        (550, 0.898),
        (560, 0.792),
        (570, 0.684),
        (580, 0.574),
        (590, 0.461),
        (600, 0.359),
        (610, 0.270),
        (620, 0.197),
        (630, 0.135),
        (640, 0.081),
        (650, 0.045),
        (660, 0.025),
        (670, 0.017),
        (680, 0.013),
        (690, 0.009),
        (700, 0.0),
    ],
    "R": [
        (550, 0.0),
        (560, 0.23),
        (570, 0.74),
        (580, 0.91),
        (590, 0.98),
        (600, 1.0),
        (610, 0.98),
        (620, 0.96),
        (630, 0.93),
        (640, 0.90),
        (650, 0.86),
        (660, 0.81),
        (670, 0.78),
        (680, 0.72),
        (690, 0.67),
        (700, 0.61),
        (710, 0.56),
        (720, 0.51),
        (730, 0.46),
        (740, 0.40),
        (750, 0.35),
        (800, 0.14),
        (850, 0.03),
        (900, 0.0),
    ],
    "I": [
        (700, 0.0),
        (710, 0.024),
        (720, 0.232),
        (730, 0.555),
        (740, 0.785),
        (750, 0.910),
        (760, 0.965),
        (770, 0.985),
        (780, 0.990),
        (790, 0.995),
        (800, 1.0),
        (810, 1.0),
        (820, 0.990),
        (830, 0.980),
        (840, 0.950),
        (850, 0.910),
        (860, 0.860),
        (870, 0.750),
        (880, 0.560),
        (890, 0.330),
        (900, 0.150),
        (910, 0.030),
        (920, 0.0),
    ],
}


def johnson_passband(band: str) -> np.ndarray:
    """Normalized Johnson-Cousins U, B, V, R or I transmission on the grid (Bessell 1990)."""
    try:
        table = np.array(_BESSELL[band])
    except KeyError:
        raise SpectrumError(f"unknown band {band!r}; expected one of {', '.join(_BESSELL)}") from None
    return bin_average(table[:, 0], table[:, 1])


class SpectrumError(UserInputError):
    """A spectrum specification or file the project cannot use."""


def bin_average(wavelength_nm: np.ndarray, values: np.ndarray, edges_nm: np.ndarray = GRID_EDGES_NM) -> np.ndarray:
    """Average of the piecewise-linear function through ``(wavelength_nm, values)`` over each bin.

    Zero outside the tabulated range. Preserves integrals: ``sum(result * diff(edges)) = integral``.
    """
    w = np.asarray(wavelength_nm, dtype=float)
    v = np.asarray(values, dtype=float)
    # Cumulative trapezoid integral, then differences at the bin edges.
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(w))])

    def integral_to(x):
        x = np.clip(x, w[0], w[-1])
        k = np.clip(np.searchsorted(w, x, side="right") - 1, 0, len(w) - 2)
        dx = x - w[k]
        slope = (v[k + 1] - v[k]) / (w[k + 1] - w[k])
        return cum[k] + v[k] * dx + 0.5 * slope * dx * dx

    return np.diff(integral_to(edges_nm)) / np.diff(edges_nm)


@functools.lru_cache(maxsize=1)
def _astm_g173_etr() -> tuple[np.ndarray, np.ndarray]:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # colour warns that SciPy-based features may be missing
        from colour.plotting.datasets.astm_g_173 import SD_ASTMG173_ETR
    return np.asarray(SD_ASTMG173_ETR.wavelengths, dtype=float), np.asarray(SD_ASTMG173_ETR.values, dtype=float)


@functools.lru_cache(maxsize=1)
def _solar_on_grid() -> np.ndarray:
    w, v = _astm_g173_etr()
    return bin_average(w, v)


def solar_irradiance_1au() -> np.ndarray:
    """ASTM G-173 extraterrestrial spectral irradiance at 1 au on :data:`GRID_NM`, W m^-2 nm^-1 (a fresh copy)."""
    return _solar_on_grid().copy()


def solar_irradiance(distance_au: float) -> np.ndarray:
    """Solar spectral irradiance at ``distance_au`` from the Sun on :data:`GRID_NM`, W m^-2 nm^-1."""
    if distance_au <= 0:
        raise SpectrumError(f"sun distance must be positive, got {distance_au} au")
    return solar_irradiance_1au() / distance_au**2


def mars_reflectance_shape() -> np.ndarray:
    """Mars' reflectance spectrum shape on :data:`GRID_NM`, 1 at V (545 nm). See the module docstring."""
    w = np.array(list(UBVRI_WAVELENGTH_NM.values()))
    p = np.array(list(MARS_GEOMETRIC_ALBEDO.values()))
    return np.interp(GRID_NM, w, p / MARS_GEOMETRIC_ALBEDO["V"])


def default_response() -> np.ndarray:
    """Generic silicon QE times optics transmission on the grid (dimensionless, electrons per photon)."""
    qe = bin_average(_GENERIC_SILICON_QE[:, 0], _GENERIC_SILICON_QE[:, 1])
    return qe * GENERIC_OPTICS_TRANSMISSION


def _response_from_csv(path: Path) -> np.ndarray:
    if not path.exists():
        raise SpectrumError(f"spectral response file {path} does not exist")
    rows = []
    with path.open(newline="") as fh:
        for n, row in enumerate(csv.reader(fh), start=1):
            if not row or row[0].strip().startswith("#"):
                continue
            try:
                rows.append((float(row[0]), float(row[1])))
            except (ValueError, IndexError):
                if rows:  # a header is allowed only before the data
                    raise SpectrumError(f"{path}, line {n}: expected 'wavelength_nm,response', got {row}") from None
    if len(rows) < 2:
        raise SpectrumError(f"{path}: needs at least two rows of 'wavelength_nm,response'")
    data = np.array(rows)
    if np.any(np.diff(data[:, 0]) <= 0):
        raise SpectrumError(f"{path}: wavelengths must increase strictly")
    if np.any(data[:, 1] < 0):
        raise SpectrumError(f"{path}: responses must be non-negative")
    return bin_average(data[:, 0], data[:, 1])


def spectral_response(spec: str, base_dir: Path | None = None) -> np.ndarray:
    """Camera spectral response on the grid from ``"default"``, ``"flat:LO:HI"`` (nm), ``"johnson:V"`` (a
    Johnson-Cousins passband, U B V R I) or a CSV path.

    ``flat:LO:HI`` is 1 inside ``[LO, HI]`` nm and 0 outside (bins straddling an edge get the covered fraction).
    A CSV has rows ``wavelength_nm,response`` (an optional header line), linearly interpolated.
    """
    if spec == "default":
        r = default_response()
    elif spec.startswith("johnson:"):
        r = johnson_passband(spec.split(":", 1)[1])
    elif spec.startswith("flat:"):
        try:
            _, lo, hi = spec.split(":")
            lo_nm, hi_nm = float(lo), float(hi)
        except ValueError as exc:
            raise SpectrumError(
                f"spectral response {spec!r}: expected 'flat:LO:HI' in nm, e.g. 'flat:500:600'"
            ) from exc
        if not (GRID_EDGES_NM[0] <= lo_nm < hi_nm <= GRID_EDGES_NM[-1]):
            raise SpectrumError(
                f"spectral response {spec!r}: need {GRID_EDGES_NM[0]:.0f} <= LO < HI <= {GRID_EDGES_NM[-1]:.0f} nm"
            )
        r = np.clip(np.minimum(GRID_EDGES_NM[1:], hi_nm) - np.maximum(GRID_EDGES_NM[:-1], lo_nm), 0, None)
        r = r / GRID_STEP_NM
    else:
        path = Path(spec)
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
        r = _response_from_csv(path)
    if not np.any(r > 0):
        raise SpectrumError(f"spectral response {spec!r} is zero over {GRID_NM[0]:.0f}-{GRID_NM[-1]:.0f} nm")
    return r


def generic_cfa_transmissions() -> np.ndarray:
    """Generic Bayer dye transmissions (R, G, B) on the grid, ``(3, N)``: B and G Gaussian (peaks 455 and 535 nm,
    sigma 35 nm, 0.9), R a logistic edge rising at 590 nm, all cut above 680 nm by an IR-cut filter (typical
    shapes of colour CMOS sensors; not a product's)."""
    lam = GRID_NM
    ir_cut = 1.0 / (1.0 + np.exp((lam - 680.0) / 8.0))
    b = 0.9 * np.exp(-0.5 * ((lam - 455.0) / 35.0) ** 2)
    g = 0.9 * np.exp(-0.5 * ((lam - 535.0) / 35.0) ** 2)
    r = 0.9 / (1.0 + np.exp(-(lam - 590.0) / 10.0))
    return np.stack([r, g, b]) * ir_cut


def band_integral(spectrum: np.ndarray, weight: np.ndarray) -> float:
    """``integral spectrum * weight d(lambda)`` over the grid (units of spectrum times nm)."""
    return float(np.sum(np.asarray(spectrum) * np.asarray(weight)) * GRID_STEP_NM)
