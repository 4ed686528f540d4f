"""Mars' surface as a Mitsuba BSDF: a photometric law times a spectral, map-modulated albedo.

The BSDF is a Python plugin (``mi.BSDF`` subclass), traced by Dr.Jit into the same kernel as a built-in one.
It expects the scene in Mars' body-fixed frame B (see :mod:`marsopnav.scenes.frames`), so the planetocentric
longitude and latitude of a hit follow from ``si.p`` exactly, with no texture seam.

Albedo at a point and wavelength: ``albedo(lambda, x) = albedo_v * shape(lambda) * m(lambda, x)`` with
``shape`` the reflectance spectrum (1 at V) and ``m`` the map: a grey relative albedo, or for a colour map its
spectral modulation (:func:`marsopnav.scenes.albedo.spectral_modulation`, done here in Dr.Jit); 1 with no map.
The albedo is clamped to at most 1. Importance sampling: cosine-weighted hemisphere (exact for Lambert).
"""

from __future__ import annotations

import functools

import numpy as np

from .albedo import CHANNEL_WAVELENGTH_NM, mip_atlas
from .photometry import PhotometricLaw, drjit_ops
from .spectra import GRID_NM


@functools.cache
def _bsdf_class(variant: str):
    import drjit as dr
    import mitsuba as mi

    ops = drjit_ops()
    lam_b, lam_g, lam_r = CHANNEL_WAVELENGTH_NM

    class MarsSurfaceBSDF(mi.BSDF):
        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self.m_flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            self.m_components = [self.m_flags]
            self.law = None
            self.albedo_v = 1.0
            self.shape = None
            self.map_tex = None
            self.map_width = 1
            self.map_height = 1
            self.map_channels = 1
            self.atlas_size = (1, 1)
            self.n_levels = 1
            self.lod_per_km = 0.0  # 1 / (equatorial texel size of level 0 * footprint scale), km^-1
            self.ifov_rad = 0.0

        def _level_coords(self, level, u, v):
            """Atlas coordinates of (u, v) in mip level ``level`` (a Float holding an integer)."""
            scale = dr.exp2(-level)
            w_k = self.map_width * scale
            h_k = self.map_height * scale
            # Row offset of level k: sum_{j<k} (H_j + 2) = 2 H_0 (1 - 2^-k) + 2 k.
            row0 = 2.0 * self.map_height * (1.0 - scale) + 2.0 * level
            x = (1.0 + u * w_k) / self.atlas_size[0]
            y = (row0 + 1.0 + v * h_k) / self.atlas_size[1]
            return mi.Point2f(x, y)

        def map_rgb(self, si, active):
            """Relative albedo at the hit (one grey channel, or R, G, B), averaged over the pixel's footprint when
            mip-mapped."""
            p = si.p
            lon = dr.atan2(p.y, p.x) * (0.5 / dr.pi)
            u = lon - dr.floor(lon)
            lat = dr.atan2(p.z, dr.sqrt(p.x * p.x + p.y * p.y))
            v = 0.5 - lat * (1.0 / dr.pi)
            if self.n_levels == 1:
                return self.map_tex.eval(self._level_coords(mi.Float(0.0), u, v), active)
            # Footprint of a pixel on the surface: range * IFOV, stretched by 1 / sqrt(mu) (geometric mean of the
            # foreshortened ellipse's axes); trilinear blend of the two nearest levels.
            mu = dr.maximum(mi.Frame3f.cos_theta(si.wi), 0.02)
            footprint_km = si.t * self.ifov_rad * dr.rsqrt(mu)
            lod = dr.clip(dr.log2(dr.maximum(footprint_km * self.lod_per_km, 1e-6)), 0.0, self.n_levels - 1.0)
            lo = dr.minimum(dr.floor(lod), self.n_levels - 2.0)
            frac = lod - lo
            a = self.map_tex.eval(self._level_coords(lo, u, v), active)
            b = self.map_tex.eval(self._level_coords(lo + 1.0, u, v), active)
            return [a[i] + (b[i] - a[i]) * frac for i in range(self.map_channels)]

        def albedo(self, si, active):
            a = self.shape.eval(si, active) * self.albedo_v
            if self.map_tex is not None and self.map_channels == 1:
                a = a * self.map_rgb(si, active)[0]
            elif self.map_tex is not None:
                r, g, b = self.map_rgb(si, active)
                lam = si.wavelengths
                t1 = dr.clip((lam - lam_b) * (1.0 / (lam_g - lam_b)), 0.0, 1.0)
                t2 = dr.clip((lam - lam_g) * (1.0 / (lam_r - lam_g)), 0.0, 1.0)
                a = a * (b + (g - b) * t1 + (r - g) * t2)
            # A law's albedo parameter cannot exceed 1 (energy conservation); the colourised map's polar caps
            # would otherwise reach it in the near infrared.
            return dr.minimum(a, 1.0)

        def _value(self, si, wo, active):
            mu = mi.Frame3f.cos_theta(si.wi)
            mu0 = mi.Frame3f.cos_theta(wo)
            cos_g = dr.dot(si.wi, wo)
            active = active & (mu > 0) & (mu0 > 0)
            f = self.law.brdf(mu0, mu, cos_g, self.albedo(si, active), ops)
            return dr.select(active, f * mu0, 0.0), active

        def sample(self, ctx, si, sample1, sample2, active):
            wo = mi.warp.square_to_cosine_hemisphere(sample2)
            pdf = mi.warp.square_to_cosine_hemisphere_pdf(wo)
            bs = mi.BSDFSample3f()
            bs.wo = wo
            bs.pdf = pdf
            bs.eta = 1.0
            bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
            bs.sampled_component = mi.UInt32(0)
            value, ok = self._value(si, wo, active)
            ok = ok & (pdf > 0)
            bs.pdf = dr.select(ok, pdf, 0.0)
            return bs, dr.select(ok, value / dr.maximum(pdf, 1e-30), 0.0)

        def eval(self, ctx, si, wo, active):
            return self._value(si, wo, active)[0]

        def pdf(self, ctx, si, wo, active):
            ok = active & (mi.Frame3f.cos_theta(si.wi) > 0) & (mi.Frame3f.cos_theta(wo) > 0)
            return dr.select(ok, mi.warp.square_to_cosine_hemisphere_pdf(wo), 0.0)

        def eval_pdf(self, ctx, si, wo, active):
            return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

        def traverse(self, callback):
            pass

        def to_string(self):
            return f"MarsSurfaceBSDF[law={self.law}, albedo_v={self.albedo_v}, map={self.map_tex is not None}]"

    return MarsSurfaceBSDF


def make_surface_bsdf(
    law: PhotometricLaw,
    albedo_v: float,
    shape_on_grid: np.ndarray,
    albedo_map_rgb: np.ndarray | None,
    ifov_rad: float = 0.0,
    texels_per_footprint: float = 0.0,
    radius_km: float = 3396.19,
):
    """A Mars surface BSDF instance for the active Mitsuba variant.

    ``shape_on_grid``: reflectance shape on :data:`marsopnav.scenes.spectra.GRID_NM` (1 at V);
    ``albedo_map_rgb``: ``(H, W, 1)`` grey or ``(H, W, 3)`` (R, G, B) relative linear albedo (mean 1), or ``None``
    for a uniform surface.
    ``texels_per_footprint > 0`` turns on mip-mapping: each lookup averages the map over texels about
    a ``1 / texels_per_footprint`` fraction of the pixel footprint (``ifov_rad`` per pixel); 0 samples the
    full-resolution map.
    """
    import drjit as dr
    import mitsuba as mi

    bsdf = _bsdf_class(mi.variant())(mi.Properties())
    bsdf.law = law
    bsdf.albedo_v = float(albedo_v)
    bsdf.shape = mi.load_dict(
        {
            "type": "regular",
            "wavelength_min": float(GRID_NM[0]),
            "wavelength_max": float(GRID_NM[-1]),
            "values": ",".join(f"{x:.7g}" for x in shape_on_grid),
        }
    )
    if albedo_map_rgb is not None:
        m = np.asarray(albedo_map_rgb, dtype=np.float32)
        atlas, offsets = mip_atlas(m) if texels_per_footprint > 0 else mip_atlas(m, min_width_px=m.shape[1])
        bsdf.map_tex = mi.Texture2f(mi.TensorXf(atlas), filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
        bsdf.map_height, bsdf.map_width, bsdf.map_channels = m.shape
        bsdf.atlas_size = (atlas.shape[1], atlas.shape[0])
        bsdf.n_levels = len(offsets)
        if texels_per_footprint > 0:
            texel0_km = np.pi * radius_km / m.shape[0]
            bsdf.lod_per_km = 1.0 / (texel0_km * texels_per_footprint)
            bsdf.ifov_rad = float(ifov_rad)
    return bsdf
