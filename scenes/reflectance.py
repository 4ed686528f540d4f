"""How a photometric law's albedo parameter follows from Mars' measured albedos, its spectrum and an albedo map.

Mars' geometric albedos U 0.060, B 0.088, V 0.170, R 0.288, I 0.330 (Mallama et al. 2017) fix, for any law,
the albedo parameter's spectrum ``a(lambda)``: piecewise linear through nodes at the bands' effective wavelengths
(flat outside), with node values solved so that each band's solar-weighted mean of the law's geometric albedo,
``p_X = integral p(a(lambda)) E(lambda) S_X(lambda) dlambda / integral E S_X dlambda`` (Bessell 1990 passbands
``S_X``), equals Mallama's (:func:`law_band_albedos`). Solving for band means rather than placing the measured
values at single wavelengths matters: a convex ``p(w)`` (Hapke) and the wide B and R bands otherwise leave the
rendered band albedos off by up to 9 %. Normalized at V, the spectrum is the law's shape (:func:`albedo_shape`).

An albedo map records relative reflectance (mean 1): :func:`map_modulation` turns it into the relative albedo
parameter that makes the law's reflectance follow the map, so that a texel twice as bright in the map is (to a few
per cent) twice as bright in the image under every law, and the disk-mean reflectance is kept for laws that are not
linear in their albedo (Hapke, whose multiple scattering makes the reflectance convex in ``w``: modulating ``w``
linearly would stretch the map's contrast). The inversion matches the disk-integrated reflectance averaged over the
phase angles :data:`MAP_PHASES_DEG` (phase 0-90 deg, where navigation images are taken), since Hapke's convexity
grows with phase (matching the geometric albedo alone left a texel twice as bright 13 % too bright at 60 deg).
Maps are converted per channel at 650, 550, 450 nm (a grey map too, where the law is not linear).
"""

from __future__ import annotations

import functools

import numpy as np

from .albedo import CHANNEL_WAVELENGTH_NM
from .phase_curve import albedo_for_geometric, albedo_map_for_relative_reflectance, geometric_albedo
from .photometry import PhotometricLaw
from .spectra import GRID_NM, MARS_GEOMETRIC_ALBEDO, UBVRI_WAVELENGTH_NM, johnson_passband, solar_irradiance_1au

#: Quadrature order of the disk integrations behind the conversions (the phase-curve module's tests use 64).
_N = 48
#: Phase angles (deg) over which :func:`map_modulation` matches the reflectance: the 4-point Gauss-Legendre nodes
#: of [0, 90] deg, so their mean is the quadrature of the phase-averaged disk reflectance.
MAP_PHASES_DEG = tuple(float(a) for a in 45.0 * (1.0 + np.polynomial.legendre.leggauss(4)[0]))


@functools.lru_cache(maxsize=32)
def _geometric_table(law: PhotometricLaw) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0.0, 1.0, 129)
    return a, np.array([geometric_albedo(law, x, _N) for x in a])


def band_geometric_albedos(law: PhotometricLaw, albedo_on_grid: np.ndarray) -> dict[str, float]:
    """Solar-weighted band means of the law's geometric albedo for an albedo spectrum on the grid."""
    table_a, table_p = _geometric_table(law)
    p = np.interp(np.clip(albedo_on_grid, 0.0, 1.0), table_a, table_p)
    e = solar_irradiance_1au()
    out = {}
    for band in MARS_GEOMETRIC_ALBEDO:
        w = johnson_passband(band) * e
        out[band] = float(np.sum(p * w) / np.sum(w))
    return out


def _spectrum_from_nodes(values: np.ndarray) -> np.ndarray:
    wl = np.array([UBVRI_WAVELENGTH_NM[b] for b in MARS_GEOMETRIC_ALBEDO])
    return np.interp(GRID_NM, wl, values)


@functools.lru_cache(maxsize=32)
def law_band_albedos(law: PhotometricLaw, target_scale: float = 1.0) -> dict[str, float]:
    """Node values of the law's albedo spectrum (at U, B, V, R, I) that reproduce Mars' band geometric albedos
    (times ``target_scale``).

    Newton iterations on the five node values, started from the single-wavelength inversion
    (:func:`marsopnav.scenes.phase_curve.albedo_for_geometric` per band); converges to 1e-6 in a few steps.
    Raises ``ValueError`` when the law cannot reach the targets with albedos up to 1.
    """
    bands = list(MARS_GEOMETRIC_ALBEDO)
    target = target_scale * np.array([MARS_GEOMETRIC_ALBEDO[b] for b in bands])
    x = np.array([albedo_for_geometric(law, p, _N) for p in target])
    for _ in range(20):
        f = np.array(list(band_geometric_albedos(law, _spectrum_from_nodes(x)).values())) - target
        if np.max(np.abs(f / target)) < 1e-6:
            break
        jac = np.empty((len(bands), len(bands)))
        for k in range(len(bands)):
            dx = np.zeros_like(x)
            dx[k] = 1e-4
            fk = np.array(list(band_geometric_albedos(law, _spectrum_from_nodes(x + dx)).values())) - target
            jac[:, k] = (fk - f) / 1e-4
        x = np.clip(x - np.linalg.solve(jac, f), 1e-4, 1.0)
    return dict(zip(bands, (float(v) for v in x)))


def mars_albedo_v(law: PhotometricLaw) -> float:
    """The law's albedo parameter at V's node (545 nm) for Mars."""
    return law_band_albedos(law)["V"]


def albedo_shape(law: PhotometricLaw, spectrum: str) -> np.ndarray:
    """Spectral shape of the albedo parameter on the grid, 1 at V: ``"mars"`` (from the bands) or ``"flat"``."""
    if spectrum == "flat":
        return np.ones_like(GRID_NM)
    if spectrum != "mars":
        raise ValueError(f"unknown reflectance spectrum {spectrum!r}; expected 'mars' or 'flat'")
    # A law too dark for Mars' albedos (Lommel-Seeliger: p <= 1/8) still gets Mars' spectral shape, solved for
    # geometric albedos scaled into its reach.
    p_max = _geometric_table(law)[1][-1]
    scale = min(1.0, 0.9 * p_max / max(MARS_GEOMETRIC_ALBEDO.values()))
    albedos = law_band_albedos(law, scale)
    return _spectrum_from_nodes(np.array(list(albedos.values())) / albedos["V"])


def geometric_albedo_spectrum(law: PhotometricLaw, albedo_v: float, shape_on_grid: np.ndarray) -> np.ndarray:
    """The disk's geometric albedo per wavelength on the grid, ``p(a(lambda))`` with ``a = albedo_v * shape``: the
    shape of the reflected light (for laws not linear in their albedo it differs from the albedo's shape)."""
    table_a, table_p = _geometric_table(law)
    return np.interp(np.clip(albedo_v * np.asarray(shape_on_grid), 0.0, 1.0), table_a, table_p)


def map_modulation(
    law: PhotometricLaw, albedo_v: float, shape_on_grid: np.ndarray, relative_map: np.ndarray
) -> np.ndarray:
    """Relative albedo parameter per texel, ``(H, W, 3)`` (R, G, B, for the surface BSDF's spectral modulation at
    650, 550, 450 nm) or ``(H, W, 1)``, for a reflectance map ``(H, W, 1)`` grey or ``(H, W, 3)`` R, G, B.

    Each channel is inverted at its own albedo ``albedo_v * shape(lambda_c)``: for a law not linear in its albedo
    the same reflectance ratio needs a different albedo ratio at each wavelength (Hapke's reflectance is far more
    convex at Mars' red albedo, ``w ~ 0.9``, than at V), so a grey map becomes three channels there (a single
    inversion at V made a texel 3.4x as bright render 5.7x as bright through a broad red-weighted response). A
    grey map under a linear law stays one channel (the modulation is the map itself at every wavelength).
    """
    m = np.asarray(relative_map, dtype=np.float64)
    grey = m.shape[2] == 1
    out = np.empty(m.shape[:2] + (3,), dtype=np.float32)
    for c, lam in enumerate(CHANNEL_WAVELENGTH_NM[::-1]):  # R, G, B
        a = float(np.clip(albedo_v * np.interp(lam, GRID_NM, shape_on_grid), 1e-6, 1.0))
        rel = m[..., 0] if grey else m[..., c]
        out[..., c] = albedo_map_for_relative_reflectance(law, a, rel, _N, MAP_PHASES_DEG) / a
    if grey and np.allclose(out, out[..., :1], rtol=1e-5, atol=0.0):
        return np.ascontiguousarray(out[..., :1])
    return out
