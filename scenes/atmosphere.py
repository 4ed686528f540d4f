"""Mars' dust haze: a thin exponential shell, discretized into homogeneous layers of equal optical depth.

Extinction coefficient ``sigma(h) = sigma_0 exp(-h / H)`` above the reference ellipsoid, up to ``top_km``; the
vertical optical depth is ``tau = sigma_0 H (1 - exp(-top / H))``. Dust scale height about 11.6 km, visible optical
depth about 0.9 in a dusty season at the MER sites (Lemmon et al. 2004) and 0.3-0.6 in clear seasons; dust
single-scattering albedo about 0.93-0.97 in the visible and Henyey-Greenstein asymmetry about 0.6-0.7 (Tomasko et
al. 1999; Wolff et al. 2009). Spectrally flat here: extinction, albedo and asymmetry do not vary with wavelength.

The render uses ``layers`` nested shells of equal thickness, each with its layer's mean extinction, so every layer's
optical depth is exact. Equal thickness (7.5 km for the defaults) rather than equal optical depth keeps the layers
thick compared with the renderer's ray offsets (:func:`layer_extinction_per_km`).

Two models render the same layered medium (``model``): ``"volumetric"``, Mitsuba's volumetric path tracer through
the layer shells (every order of scattering, noisy, about 30 times a clear render), and ``"single-scatter"``, the
estimator of :mod:`marsopnav.scenes.haze_single_scatter` in the convex kernel (single scattering integrated along
each ray, an approximate multiple-scattering term and the sky's light on the surface).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The haze's render models (module docstring).
MODELS = ("volumetric", "single-scatter")


@dataclass(frozen=True)
class DustHaze:
    """The haze's parameters (visible optical depth, scale height in km, albedo, HG asymmetry, top, layers)."""

    optical_depth: float = 0.5
    scale_height_km: float = 11.6
    single_scattering_albedo: float = 0.95
    asymmetry: float = 0.65
    top_km: float = 60.0
    layers: int = 8
    #: ``"volumetric"`` or ``"single-scatter"`` (see the module docstring).
    model: str = "volumetric"

    def check(self) -> None:
        for name in ("optical_depth", "scale_height_km", "top_km"):
            if getattr(self, name) <= 0:
                raise ValueError(f"scene.atmosphere.{name} = {getattr(self, name)} must be positive")
        if not 0 <= self.single_scattering_albedo <= 1:
            raise ValueError(
                f"scene.atmosphere.single_scattering_albedo = {self.single_scattering_albedo} must be in [0, 1]"
            )
        if not -1 < self.asymmetry < 1:
            raise ValueError(f"scene.atmosphere.asymmetry = {self.asymmetry} must be in (-1, 1)")
        if not 1 <= self.layers <= 64:
            raise ValueError(f"scene.atmosphere.layers = {self.layers} must be in 1..64")
        if self.model not in MODELS:
            raise ValueError(f"scene.atmosphere.model = {self.model!r}: expected one of {', '.join(MODELS)}")


def surface_extinction_per_km(haze: DustHaze) -> float:
    """``sigma_0`` (km^-1) giving the configured vertical optical depth below ``top_km``."""
    h = haze.scale_height_km
    return haze.optical_depth / (h * (1.0 - np.exp(-haze.top_km / h)))


def layer_boundaries_km(haze: DustHaze) -> np.ndarray:
    """Heights ``h_0 = 0 < ... < h_N = top`` of equally thick layers."""
    return np.linspace(0.0, haze.top_km, haze.layers + 1)


def layer_optical_depths(haze: DustHaze) -> np.ndarray:
    """Vertical optical depth of each layer (they sum to ``optical_depth``)."""
    z = layer_boundaries_km(haze)
    sigma0, h = surface_extinction_per_km(haze), haze.scale_height_km
    return sigma0 * h * (np.exp(-z[:-1] / h) - np.exp(-z[1:] / h))


def layer_extinction_per_km(haze: DustHaze, ray_offset_km: float = 0.0) -> np.ndarray:
    """Extinction of each layer, km^-1: its optical depth over its thickness, corrected for ray offsets.

    A ray tracer restarts a ray that crosses a layer boundary ``ray_offset_km`` beyond it (along the normal), so
    that stretch of every layer is skipped; scaling the extinction by ``thickness / (thickness - offset)`` restores
    each layer's optical depth for any incidence (plane-parallel layers; exact when the offset is constant).
    """
    dz = np.diff(layer_boundaries_km(haze))
    if np.any(dz <= 2 * ray_offset_km):
        raise ValueError(
            f"scene.atmosphere: layers of {dz.min():.2f} km are too thin for the renderer's "
            f"{ray_offset_km:.2f} km ray offsets; use fewer layers or a higher top"
        )
    return layer_optical_depths(haze) / (dz - ray_offset_km)
