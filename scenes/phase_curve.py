"""Mars' disk-integrated phase curve: Mallama's measured curve, numerical disk integration and the Hapke fit.

Conventions: phase angle ``alpha_deg`` in degrees; ``p Phi(alpha)`` is the disk-integrated reflectance (geometric
albedo ``p`` times phase function ``Phi``, ``Phi(0) = 1``) of a sphere whose surface follows one photometric law
(:mod:`marsopnav.scenes.photometry`) with a uniform albedo parameter; magnitudes are Johnson V, normalized to 1 au
from the Sun and the observer, ``V(1, alpha)``. Everything here is NumPy on the CPU, independent of Mitsuba, so a
render's phase curve can be checked against it.

The default Mars law
--------------------
:class:`~marsopnav.scenes.photometry.Hapke`'s default parameters and :data:`MARS_HAPKE_W_BY_BAND` come from
:func:`fit_hapke` (run once, numbers pasted in): the disk-integrated V-band curve of the law fitted to Mallama and
Hilton's (2018) curve over 0-120 deg, then the single-scattering albedo per band solved so that the law's geometric
albedo equals Mallama et al.'s (2017) U, B, V, R, I values (``w`` at V is solved inside the fit from p_V = 0.170,
so the fitted curve is the one a render with those band albedos gets). Result, rounded, and its residuals
(``python -m marsopnav.scenes.phase_curve`` re-measures them; ``--fit`` reruns the fit first, about 10 s; ``--fit
--haze TAU`` fits under the haze, a few minutes; ``--start under-haze`` starts from :data:`MARS_HAPKE_UNDER_HAZE`
and ``--hold NAME=VALUE`` holds a parameter, as :data:`MARS_SURFACE_UNDER_HAZE`'s rows were fitted):

    b 0.132, c 0.0, roughness_deg 30.4, b0 1.0, h 0.109; w: U 0.3050, B 0.4175, V 0.6627, R 0.8627, I 0.9053
    V(1, alpha) minus Mallama: rms 0.0247 mag over 0-50 deg (aim 0.05), 0.0460 mag over 50-120 deg (aim 0.08),
    largest 0.074 mag (near 70 deg); geometric albedos within 0.02 % in all five bands (aim 5 %).

The fit sits on two bounds: ``c = 0`` (a single, mildly forward-scattering lobe) and ``b0 = 1`` (the fit's
upper bound, the amplitude usually taken as the most pure shadow hiding can give); starts far from it (b 0.2-0.5,
c 0.3-0.9, roughness 5-35 deg) return to the same point. Holding REFERENCE's backscattering ``c = 0.6`` drives
``b`` to 0 (isotropic) and gives 0.030 / 0.053 mag (roughness 24.2 deg, b0 0.71, h 0.079, w_V 0.594), also within
the aims. Over 0-120 deg the residual
keeps one systematic wave (+-0.07 mag) that the fit cannot remove: a Hapke sphere's curve is not shaped like
Mallama's two joined quadratics.

The per-band albedos here invert each band at a single (effective) wavelength, which is what the fit needs. The
renderer instead solves the albedo spectrum for the solar-weighted band means of the geometric albedo
(:func:`marsopnav.scenes.reflectance.law_band_albedos`; V node 0.626 for this law), which is what rendered band
photometry measures.

It is an effective, disk-integrated fit that absorbs Mars' atmosphere (Mallama's curve is the real planet's, haze
included), not a retrieval of surface properties (REFERENCE section 4).

With the haze on
----------------
A scene rendered with dust haze (``scene.atmosphere``) sees the surface through it, so its law must be the surface
under the haze: :func:`fit_hapke` with ``haze`` fits the curve of :func:`disk_integrated_reflectance` seen through
the single-scatter estimator (the haze attenuating and lighting the surface and adding its own light). With the
haze of :data:`MARS_HAZE_OPTICAL_DEPTH` (0.01) the refit gives :data:`MARS_HAPKE_UNDER_HAZE` (b 0.1114, c 0,
roughness 31.95 deg, b0 0.881, h 0.0959; w: U 0.3053, B 0.4198, V 0.6682, R 0.8685, I 0.9107) with rms 0.0275 mag
over 0-50 deg and 0.0581 over 50-120 deg (the clear law seen through that haze: 0.0258 / 0.0764); rendered
(``marsopnav photometry phase-curve`` with these keys) 0.0256 / 0.0656 mag and UBVRI albedos within 1.5 %. The
fit sits on ``c = 0``. Thicker haze of the same dust does not fit: 0.02 leaves 0.076 mag over 50-120 deg in the
fit (0.092 rendered), 0.05 0.137 and 0.3 0.475, because the haze brightens the crescent at high phase (Mitsuba's
volumetric path tracer agrees: tau 0.3 makes the disk 2.5 times brighter at phase 100 deg, ``bench/haze.py``'s
geometry). The default law above is the "without haze" set: it stays the default, for scenes without
``scene.atmosphere``.

:data:`MARS_SURFACE_UNDER_HAZE` tabulates the refit at further depths (and with the roughness held), the surfaces
``marsopnav fit-haze`` renders the real VMC frame with: the frame's own targets keep improving up to tau 0.05, which
this surface cannot carry (0.139 mag over 50-120 deg), so the twin's haze is the thickest one that keeps the aims.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .constants import AU_KM, MARS_MEAN_RADIUS_KM
from .photometry import Hapke, PhotometricLaw
from .spectra import GRID_NM, MARS_GEOMETRIC_ALBEDO, UBVRI_WAVELENGTH_NM

#: Apparent V magnitude of the Sun at 1 au (REFERENCE section 4).
V_SUN_MAG = -26.76
#: ``V(1, alpha) = V_ZERO_MAG - 2.5 log10(p Phi)`` for a body of Mars' mean radius at 1 au from Sun and observer:
#: ``V_sun - 5 log10(R / 1 au)`` = -3.5355 (REFERENCE section 4 rounds it to -3.536).
V_ZERO_MAG = V_SUN_MAG - 5.0 * math.log10(MARS_MEAN_RADIUS_KM / AU_KM)

#: Aims of issue 4 for the default law against Mallama and Hilton (2018), rms magnitudes per phase range.
AIM_RMS_0_50_MAG = 0.05
AIM_RMS_50_120_MAG = 0.08


#: Single-scattering albedos of the default Hapke law (:class:`~marsopnav.scenes.photometry.Hapke` with its
#: default parameters) per band, from :func:`band_single_scattering_albedos` (n = 64), rounded to 4 decimals.
MARS_HAPKE_W_BY_BAND = {"U": 0.3050, "B": 0.4175, "V": 0.6627, "R": 0.8627, "I": 0.9053}
#: The default law's V-band single-scattering albedo.
MARS_HAPKE_W_V = MARS_HAPKE_W_BY_BAND["V"]

#: The "with haze" set: the optical depth of the single-scatter haze (:mod:`marsopnav.scenes.haze_single_scatter`,
#: every other haze parameter at its default) and the Hapke surface refitted under it by :func:`fit_hapke` with
#: ``haze`` (n = 32; module docstring). 0.01 keeps the 50-120 deg aim in the NumPy fit and in renders with the
#: renderer's own albedo solution: with the literature dust (albedo 0.95, asymmetry 0.65, scale height 11.6 km)
#: the refit leaves 0.076 mag rms there at 0.02 (0.092 rendered), 0.137 at 0.05 and 0.475 at 0.3 (the haze lights
#: the thin crescent far more than Mallama's curve allows).
MARS_HAZE_OPTICAL_DEPTH = 0.01
MARS_HAPKE_UNDER_HAZE = Hapke(b=0.1114, c=0.0, roughness_deg=31.95, b0=0.881, h=0.0959)
#: Single-wavelength single-scattering albedos of :data:`MARS_HAPKE_UNDER_HAZE` per band (each band inverted at its
#: effective wavelength under the haze, :func:`band_single_scattering_albedos` with ``haze``; the fit's convention).
#: The renderer's ``scene.albedo`` under the haze is another convention: the V node of the albedo spectrum solved
#: for the solar-weighted band means (:func:`marsopnav.scenes.reflectance.law_band_albedos`), 0.63116 in the twin's
#: scene (:func:`marsopnav.fidelity.camera_fit.surface_under_haze`), against 0.6682 here.
MARS_HAPKE_UNDER_HAZE_W_BY_BAND = {"U": 0.3053, "B": 0.4198, "V": 0.6682, "R": 0.8685, "I": 0.9107}
#: The surface refitted under single-scatter hazes of the literature dust, keyed by ``(optical depth, roughness held
#: in deg or None)``: :func:`fit_hapke` with ``haze`` = :func:`mars_haze_tables` (none at depth 0) and ``fixed``
#: (n = 32, start :data:`MARS_HAPKE_UNDER_HAZE`). Each row is rebuilt by ``python -m marsopnav.scenes.phase_curve
#: --fit --start under-haze --haze TAU`` (the (0.02, None) row: ``--haze 0.02``) or, with the roughness held, by
#: ``python -m marsopnav.scenes.phase_curve --fit --start under-haze --hold roughness_deg=20`` (clear; 22 likewise);
#: minutes each under a haze. These options were added after the rows were fitted (through :func:`fit_hapke`
#: itself, same arguments): the two clear rows come back through them to the digits tabulated (seconds each); the
#: hazy rows were not re-run. Measured rms over 0-50 / 50-120 deg (fit, NumPy):
#: (0.01, None): 0.0275 / 0.0581; (0.02, None): 0.0297 / 0.0761; (0.05, None): 0.0338 / 0.1386 (misses the 0.08 aim; a
#: start at b 0.3, c 0.6, roughness 35 deg, b0 0.8, h 0.08 returns to the same point); clear with the roughness held at
#: 20 / 22 deg: 0.0277 / 0.0735, 0.0266 / 0.0650 (15 deg: 0.0978, missed). ``marsopnav fit-haze`` fits the real frame
#: at these depths (README, Sim-to-real).
MARS_SURFACE_UNDER_HAZE = {
    (MARS_HAZE_OPTICAL_DEPTH, None): MARS_HAPKE_UNDER_HAZE,
    (0.02, None): Hapke(b=0.0929056, c=0.0, roughness_deg=33.4589, b0=0.785685, h=0.0845913),
    (0.05, None): Hapke(b=0.05114, c=0.0, roughness_deg=37.61, b0=0.6022, h=0.06279),
    (0.0, 20.0): Hapke(b=0.04052, c=1.0, roughness_deg=20.0, b0=0.6894, h=0.08197),
    (0.0, 22.0): Hapke(b=0.0154, c=1.0, roughness_deg=22.0, b0=0.7398, h=0.08888),
}


def mallama_v(alpha_deg):
    """Mars' disk-integrated V(1, alpha), Mallama and Hilton (2018, Astron. Comput. 25, 10; from Mallama 2007).

    ``-1.601 + 0.02267 a - 0.0001302 a^2`` for ``a <= 50`` deg, ``-0.367 - 0.02573 a + 0.0003445 a^2`` for
    ``50 < a <= 120`` deg; ``ValueError`` outside 0-120 deg, where the curve is not defined.
    """
    a = np.asarray(alpha_deg, dtype=float)
    if np.any((a < 0) | (a > 120)):
        raise ValueError(f"Mallama's Mars phase curve covers 0-120 deg; got alpha_deg = {alpha_deg}")
    low = -1.601 + 0.02267 * a - 0.0001302 * a * a
    high = -0.367 - 0.02573 * a + 0.0003445 * a * a
    return np.where(a <= 50.0, low, high)


def v_magnitude(p_phi):
    """``V(1, alpha) = V_ZERO_MAG - 2.5 log10(p Phi)`` (REFERENCE section 4)."""
    return V_ZERO_MAG - 2.5 * np.log10(np.asarray(p_phi, dtype=float))


def hemispherical_albedo(law: PhotometricLaw, albedo: float, mu, n: int = 16):
    """Directional-hemispherical albedo ``A_h(mu) = int f(mu', mu, g) mu' dOmega'`` over the incoming hemisphere
    (by reciprocity the fraction of an isotropic sky's irradiance sent towards emission cosine ``mu``, times pi:
    the radiance is ``E_sky A_h / pi``); Gauss-Legendre in ``mu'`` (``n`` nodes) and in azimuth (``2 n``).
    A Lambert surface gives its albedo."""
    mu = np.asarray(mu, dtype=float)
    x, w = np.polynomial.legendre.leggauss(n)
    mu_in = 0.5 * (x + 1.0)
    xp, wp = np.polynomial.legendre.leggauss(2 * n)
    phi = np.pi * (xp + 1.0)  # [0, 2 pi]
    m = mu[..., None, None]
    mi_, ph = mu_in[:, None], phi[None, :]
    cos_g = m * mi_ + np.sqrt(np.maximum(1 - m * m, 0)) * np.sqrt(1 - mi_ * mi_) * np.cos(ph)
    f = law.brdf(mi_ + 0.0 * m, m + 0.0 * mi_, cos_g, albedo)
    return np.sum(f * mi_ * (0.5 * w)[:, None] * (np.pi * wp)[None, :], axis=(-2, -1))


def disk_integrated_reflectance(law: PhotometricLaw, alpha_deg, albedo=1.0, n: int = 64, haze=None):
    """``p Phi(alpha)`` of a sphere with the law ``law`` and uniform albedo parameter ``albedo``.

    ``p Phi = (1 / (pi R^2)) integral of pi f mu0 mu dA`` over the lit, visible surface, which for a unit sphere is
    ``integral f mu0 mu dOmega``. The integral is over photometric latitude ``beta`` in [-90, 90] deg and
    longitude ``lam`` in ``[alpha - 90, 90]`` deg (the lit and visible lune), in the scattering-plane frame where
    the observer is at ``lam = 0`` and the Sun at ``lam = alpha`` on the equator: ``mu = cos beta cos lam``,
    ``mu0 = cos beta cos(lam - alpha)``, ``cos g = cos alpha`` everywhere, ``dOmega = cos beta dbeta dlam``.
    Gauss-Legendre with ``n`` nodes in latitude and ``n`` in each of the two longitude panels split at
    ``lam = alpha / 2``, the meridian where ``i = e``, where laws with two branches (Hapke's roughness) have a kink.
    Returns an array shaped like ``alpha_deg``.

    ``haze``: :class:`marsopnav.scenes.haze_single_scatter.HazeTables` to see the sphere through (then ``albedo``
    is a number): the surface's radiance becomes that of the estimator of :mod:`marsopnav.scenes.haze_single_scatter`,
    ``[f mu0 T(mu0) + E_sky(mu0) A_h(mu) / pi] T(mu)`` (:func:`hemispherical_albedo`), and the haze's own light
    (:func:`marsopnav.scenes.haze_single_scatter.haze_disk_reflectance`) is added. The sky light on the night side
    of the terminator (below 1 % of ``E_sky`` at an overhead Sun) is left out.
    """
    a = np.radians(np.asarray(alpha_deg, dtype=float))
    shape = a.shape
    a = a.reshape(-1, 1, 1)
    x, wt = np.polynomial.legendre.leggauss(n)
    beta = (0.5 * np.pi) * x
    w_beta = (0.5 * np.pi) * wt
    # Two longitude panels per phase angle: [alpha - pi/2, alpha/2] and [alpha/2, pi/2].
    lo = np.concatenate([a - 0.5 * np.pi, 0.5 * a], axis=2)
    hi = np.concatenate([0.5 * a, np.broadcast_to(0.5 * np.pi, a.shape)], axis=2)
    half = 0.5 * (hi - lo)
    lam = (0.5 * (hi + lo))[..., None] + half[..., None] * x  # (A, 1, 2, n)
    w_lam = half[..., None] * wt
    lam = lam.reshape(a.shape[0], 1, 2 * n)
    w_lam = w_lam.reshape(a.shape[0], 1, 2 * n)
    cb = np.cos(beta)[None, :, None]
    mu = cb * np.cos(lam)
    mu0 = cb * np.cos(lam - a)
    f = law.brdf(np.clip(mu0, 0.0, 1.0), np.clip(mu, 0.0, 1.0), np.cos(a) + 0.0 * mu, albedo)
    radiance = f * mu0
    if haze is not None:
        grid = np.linspace(0.0, 1.0, 65)
        a_h = np.interp(np.clip(mu, 0.0, 1.0), grid, hemispherical_albedo(law, float(albedo), grid))
        sky = haze.sky(mu0) * a_h / np.pi
        radiance = (radiance * haze.transmittance(0.0, mu0) + sky) * haze.transmittance(0.0, mu)
    total = np.sum(radiance * mu * cb * w_lam * w_beta[None, :, None], axis=(1, 2))
    if haze is not None:
        from .haze_single_scatter import haze_disk_reflectance

        total = total + haze_disk_reflectance(haze, np.degrees(a.ravel()))
    return total.reshape(shape)


def geometric_albedo(law: PhotometricLaw, albedo=1.0, n: int = 64, haze=None) -> float:
    """Geometric albedo ``p = p Phi(0)`` (including any opposition surge, which peaks at ``alpha = 0``; through
    ``haze`` if given)."""
    return float(disk_integrated_reflectance(law, 0.0, albedo, n, haze))


@functools.lru_cache(maxsize=16)
def bond_albedo(law: PhotometricLaw, albedo: float = 1.0, n: int = 32) -> float:
    """Spherical (Bond) albedo ``A = p q = 2 int_0^pi p Phi(alpha) sin(alpha) d alpha`` (Russell 1916), by
    ``n``-point Gauss-Legendre in phase; a Lambert sphere gives its albedo."""
    x, w = np.polynomial.legendre.leggauss(n)
    alpha = 0.5 * np.pi * (x + 1.0)
    p_phi = disk_integrated_reflectance(law, np.degrees(alpha), albedo, n)
    return float(np.sum(w * 0.5 * np.pi * 2.0 * p_phi * np.sin(alpha)))


def albedo_for_geometric(law: PhotometricLaw, p: float, n: int = 64, albedo_max: float = 1.0, haze=None) -> float:
    """The law's albedo parameter (in (0, ``albedo_max``]) whose geometric albedo is ``p`` (seen through ``haze``
    if given); a 1-D root find.

    ``ValueError`` naming the law and ``p`` when even ``albedo_max`` cannot reach it.
    """
    from scipy.optimize import brentq

    p_max = geometric_albedo(law, albedo_max, n, haze)
    if not 0.0 < p <= p_max:
        raise ValueError(
            f"geometric albedo p = {p} is out of reach of {law.params()}: it spans (0, {p_max:.4f}] for albedo "
            f"parameters up to {albedo_max}"
        )
    return float(brentq(lambda a: geometric_albedo(law, a, n, haze) - p, 1e-9, albedo_max, xtol=1e-10, rtol=1e-12))


@dataclass(frozen=True)
class PhaseCurveResiduals:
    """Residuals of a law's V-band curve against Mallama and Hilton (2018), magnitudes (model minus Mallama)."""

    alpha_deg: np.ndarray
    residual_mag: np.ndarray
    rms_0_50_mag: float
    rms_50_120_mag: float

    def meets_aims(self) -> bool:
        return self.rms_0_50_mag <= AIM_RMS_0_50_MAG and self.rms_50_120_mag <= AIM_RMS_50_120_MAG


def phase_curve_residuals(
    law: PhotometricLaw, albedo_v: float, alpha_deg=None, n: int = 64, haze=None
) -> PhaseCurveResiduals:
    """The law's disk-integrated ``V(1, alpha)`` (through ``haze`` if given) minus Mallama's, at ``alpha_deg``
    (default 0-120 deg by 2)."""
    a = np.arange(0.0, 120.1, 2.0) if alpha_deg is None else np.asarray(alpha_deg, dtype=float)
    res = v_magnitude(disk_integrated_reflectance(law, a, albedo_v, n, haze)) - mallama_v(a)
    low, high = a <= 50.0, a > 50.0
    return PhaseCurveResiduals(
        alpha_deg=a,
        residual_mag=res,
        rms_0_50_mag=float(np.sqrt(np.mean(res[low] ** 2))) if low.any() else float("nan"),
        rms_50_120_mag=float(np.sqrt(np.mean(res[high] ** 2))) if high.any() else float("nan"),
    )


#: Parameters :func:`fit_hapke` varies, in this order, with their bounds (w at V; b; c; roughness, deg; B0; h).
HAPKE_FIT_PARAMETERS = ("w", "b", "c", "roughness_deg", "b0", "h")
HAPKE_FIT_BOUNDS = ((0.05, 0.99), (0.0, 0.9), (0.0, 1.0), (0.0, 45.0), (0.0, 1.0), (0.01, 2.0))


@dataclass(frozen=True)
class HapkeFit:
    """Result of :func:`fit_hapke`: the law, its V-band single-scattering albedo and the fit's residuals."""

    law: Hapke
    w_v: float
    residuals: PhaseCurveResiduals


def fit_hapke(
    start: Hapke | None = None,
    w_start: float = 0.551,
    alpha_deg=None,
    n: int = 32,
    fixed: dict | None = None,
    geometric_albedo_v: float | None = MARS_GEOMETRIC_ALBEDO["V"],
    haze=None,
) -> HapkeFit:
    """Fit Hapke's parameters so that the disk-integrated V(1, alpha) follows Mallama and Hilton (2018).

    Least squares (``scipy.optimize.least_squares``, bounded by :data:`HAPKE_FIT_BOUNDS`) on the magnitude
    residuals at ``alpha_deg`` (default 0-120 deg by 2), each divided by its range's aim (0.05 mag for 0-50 deg,
    0.08 for 50-120) and by the square root of that range's number of points, so that the cost is
    ``(rms_0_50 / 0.05)^2 + (rms_50_120 / 0.08)^2``: both aims weigh alike whatever the sampling. ``fixed`` holds
    parameters (names from :data:`HAPKE_FIT_PARAMETERS`) kept at given values. Starts from ``start`` (default:
    :class:`Hapke`'s defaults) and ``w_start``.

    With ``geometric_albedo_v`` set (default: Mallama et al. 2017's 0.170), ``w`` is not free: for each trial of the
    other parameters it is solved by :func:`albedo_for_geometric`, so the fitted curve is the one the renderer gets
    with the band albedos of :func:`band_single_scattering_albedos`. ``None`` fits ``w`` with the rest. ``haze``
    (:class:`marsopnav.scenes.haze_single_scatter.HazeTables`): the curve is the one seen through the haze
    (:func:`disk_integrated_reflectance`), so the fitted law is the surface under it.
    """
    from scipy.optimize import least_squares

    start = start or Hapke()
    fixed = dict(fixed or {})
    unknown = set(fixed) - set(HAPKE_FIT_PARAMETERS)
    if unknown:
        raise ValueError(f"fit_hapke: unknown fixed parameters {sorted(unknown)}; known: {HAPKE_FIT_PARAMETERS}")
    a = np.arange(0.0, 120.1, 2.0) if alpha_deg is None else np.asarray(alpha_deg, dtype=float)
    target = mallama_v(a)
    low = a <= 50.0
    scale = np.where(
        low, AIM_RMS_0_50_MAG * np.sqrt(max(low.sum(), 1)), AIM_RMS_50_120_MAG * np.sqrt(max((~low).sum(), 1))
    )
    x0_all = {
        "w": w_start,
        "b": start.b,
        "c": start.c,
        "roughness_deg": start.roughness_deg,
        "b0": start.b0,
        "h": start.h,
    }
    if geometric_albedo_v is not None:
        fixed.pop("w", None)
    free = [k for k in HAPKE_FIT_PARAMETERS if k not in fixed and not (k == "w" and geometric_albedo_v is not None)]
    bounds = dict(zip(HAPKE_FIT_PARAMETERS, HAPKE_FIT_BOUNDS))

    def unpack(x):
        values = {**x0_all, **fixed, **dict(zip(free, map(float, x)))}
        w = values.pop("w")
        law = Hapke(**values)
        if geometric_albedo_v is not None:
            w = albedo_for_geometric(law, geometric_albedo_v, n, haze=haze)
        return law, w

    def residuals(x):
        law, w = unpack(x)
        return (v_magnitude(disk_integrated_reflectance(law, a, w, n, haze)) - target) / scale

    x0 = np.clip([x0_all[k] for k in free], [bounds[k][0] for k in free], [bounds[k][1] for k in free])
    sol = least_squares(
        residuals,
        x0,
        bounds=([bounds[k][0] for k in free], [bounds[k][1] for k in free]),
        x_scale="jac",
        diff_step=1e-4,
    )
    law, w = unpack(sol.x)
    return HapkeFit(law=law, w_v=w, residuals=phase_curve_residuals(law, w, a, n, haze))


def band_single_scattering_albedos(law: PhotometricLaw, geometric: dict | None = None, n: int = 64, haze=None) -> dict:
    """Per band, the albedo parameter that gives the law the geometric albedo ``geometric[band]``.

    Default targets: Mars' U, B, V, R, I geometric albedos (Mallama et al. 2017,
    :data:`marsopnav.scenes.spectra.MARS_GEOMETRIC_ALBEDO`); each is a 1-D root find
    (:func:`albedo_for_geometric`) with the law's other parameters fixed.
    """
    targets = MARS_GEOMETRIC_ALBEDO if geometric is None else geometric
    return {band: albedo_for_geometric(law, p, n, haze=haze) for band, p in targets.items()}


def single_scattering_albedo_spectrum(w_by_band: dict | None = None, grid_nm: np.ndarray = GRID_NM) -> np.ndarray:
    """``w(lambda)`` on ``grid_nm`` (default :data:`marsopnav.scenes.spectra.GRID_NM`), nm.

    Linear interpolation of ``w_by_band`` (default :data:`MARS_HAPKE_W_BY_BAND`) placed at the bands' effective
    wavelengths (:data:`marsopnav.scenes.spectra.UBVRI_WAVELENGTH_NM`, Bessell 2005), held flat outside U-I, as
    :func:`marsopnav.scenes.spectra.mars_reflectance_shape` does for the geometric albedo.
    """
    w_by_band = MARS_HAPKE_W_BY_BAND if w_by_band is None else w_by_band
    bands = [b for b in UBVRI_WAVELENGTH_NM if b in w_by_band]
    if len(bands) < 2:
        raise ValueError(
            f"need single-scattering albedos for at least two of {list(UBVRI_WAVELENGTH_NM)}, got {sorted(w_by_band)}"
        )
    wl = np.array([UBVRI_WAVELENGTH_NM[b] for b in bands])
    return np.interp(np.asarray(grid_nm, dtype=float), wl, np.array([w_by_band[b] for b in bands]))


def default_mars_law() -> Hapke:
    """The default Mars law: :class:`~marsopnav.scenes.photometry.Hapke` with its fitted default parameters, to be
    used with ``w(lambda)`` from :func:`single_scattering_albedo_spectrum` (``MARS_HAPKE_W_V`` at V)."""
    return Hapke()


def albedo_map_for_relative_reflectance(
    law: PhotometricLaw, albedo_mean: float, relative, n: int = 32, alpha_deg=(0.0,)
):
    """Per-texel albedo parameter so that the law's reflectance scales with a relative-reflectance map.

    ``relative`` (mean 1 over the disk, e.g. a normalized albedo mosaic, which records reflectance) multiplies the
    disk-integrated reflectance the law has at ``albedo_mean``, averaged over the phase angles ``alpha_deg`` (by
    default 0: the geometric albedo ``p``): each texel gets the albedo parameter ``a`` with
    ``p(a) = p(albedo_mean) * relative``, found by interpolation in a table of ``p`` over [0, 1]. Because ``p`` is
    linear in the albedo for Lambert, Lommel-Seeliger, Minnaert and Lunar-Lambert this is just
    ``albedo_mean * relative`` there; for Hapke (multiple scattering makes ``p(w)`` convex) it keeps the disk-mean
    reflectance, which multiplying ``w`` by the map would raise slightly. Texels brighter than ``p(1)`` saturate at
    albedo 1. Returns an array shaped like ``relative``.
    """
    table_a, table_p = _phase_mean_table(law, tuple(float(a) for a in np.atleast_1d(alpha_deg)), n)
    target = float(np.mean(disk_integrated_reflectance(law, np.atleast_1d(alpha_deg), albedo_mean, n)))
    return np.interp(target * np.asarray(relative, dtype=float), table_p, table_a)


@functools.lru_cache(maxsize=16)
def _phase_mean_table(law: PhotometricLaw, alpha_deg: tuple, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Albedo parameters over [0, 1] and the law's disk-integrated reflectance at each, averaged over the phases."""
    table_a = np.linspace(0.0, 1.0, 257)
    alpha = np.asarray(alpha_deg)
    return table_a, np.array([float(np.mean(disk_integrated_reflectance(law, alpha, a, n))) for a in table_a])


def mars_haze_tables(haze):
    """The single-scatter estimator's tables (:func:`marsopnav.scenes.haze_single_scatter.haze_tables`) of ``haze``
    (a :class:`marsopnav.scenes.atmosphere.DustHaze`) over Mars' mean sphere, its ground the default law's Bond
    albedo at V (:func:`bond_albedo` of :func:`default_mars_law` at :data:`MARS_HAPKE_W_V`, 0.1675): the tables
    :func:`fit_hapke` fits under. The renderer lights the haze from the scene law's own ground
    (``band_ground_albedo``: 0.150 at ``scene.albedo`` 0.63116 for :data:`MARS_HAPKE_UNDER_HAZE`), so the two
    differ in the ground's light sent back into the haze; small at tau 0.01 (that light is a fraction of order tau
    of the haze's), growing with the optical depth. Not corrected here."""
    from .constants import MARS_RADII_KM
    from .haze_single_scatter import haze_tables

    radius_km = float(np.prod(MARS_RADII_KM)) ** (1.0 / 3.0)
    return haze_tables(haze, radius_km, bond_albedo(default_mars_law(), MARS_HAPKE_W_V))


def _report(n: int = 64) -> str:
    """The default law's residuals and geometric albedos: what the module docstring quotes."""
    law = default_mars_law()
    res = phase_curve_residuals(law, MARS_HAPKE_W_V, n=n)
    lines = [
        f"law {law.params()}, w by band {MARS_HAPKE_W_BY_BAND}",
        f"rms 0-50 deg {res.rms_0_50_mag:.4f} mag (aim {AIM_RMS_0_50_MAG}), "
        f"rms 50-120 deg {res.rms_50_120_mag:.4f} mag (aim {AIM_RMS_50_120_MAG}), "
        f"max |residual| {np.max(np.abs(res.residual_mag)):.4f} mag",
    ]
    for band, w in MARS_HAPKE_W_BY_BAND.items():
        p = geometric_albedo(law, w, n)
        target = MARS_GEOMETRIC_ALBEDO[band]
        lines.append(f"{band}: w {w:.4f} -> p {p:.5f} (Mallama 2017: {target}, error {100 * (p / target - 1):+.3f} %)")
    return "\n".join(lines)


def _main(argv=None) -> None:
    """``python -m marsopnav.scenes.phase_curve [--fit] [--haze TAU] [--start default|under-haze]
    [--hold NAME=VALUE ...] [--n N]``: the default law's residuals (module docstring), or with ``--fit`` the fit of
    :func:`fit_hapke` (under the single-scatter haze of optical depth TAU with ``--haze``; started from
    :class:`Hapke`'s defaults or :data:`MARS_HAPKE_UNDER_HAZE`; ``--hold`` keeps parameters of
    :data:`HAPKE_FIT_PARAMETERS` fixed; n nodes, default 32 as the tables)."""
    import argparse

    from .errors import UserInputError

    ap = argparse.ArgumentParser(prog="python -m marsopnav.scenes.phase_curve", description=_main.__doc__)
    ap.add_argument("--fit", action="store_true", help="rerun the Hapke fit")
    ap.add_argument("--haze", type=float, default=None, help="single-scatter haze optical depth to fit under")
    ap.add_argument("--start", choices=("default", "under-haze"), default="default", help="the fit's start")
    ap.add_argument("--hold", action="append", default=[], help="NAME=VALUE: a parameter held (repeatable)")
    ap.add_argument("--n", type=int, default=32, help="Gauss-Legendre nodes of the disk integral")
    args = ap.parse_args(argv)
    fixed = {}
    for item in args.hold:
        name, _, value = item.partition("=")
        try:
            fixed[name.strip()] = float(value)
        except ValueError:
            raise UserInputError(f"--hold {item!r}: expected NAME=VALUE with a number") from None
        if name.strip() not in HAPKE_FIT_PARAMETERS or not math.isfinite(fixed[name.strip()]):
            raise UserInputError(f"--hold {item!r}: NAME one of {HAPKE_FIT_PARAMETERS}, VALUE finite")
    if args.haze is not None and not (math.isfinite(args.haze) and 0.0 <= args.haze <= 10.0):
        raise UserInputError(f"--haze {args.haze!r}: expected a finite optical depth within 0-10")
    tables = None
    if args.haze:
        from .atmosphere import DustHaze

        tables = mars_haze_tables(DustHaze(optical_depth=args.haze, model="single-scatter"))
    if args.fit:
        start = MARS_HAPKE_UNDER_HAZE if args.start == "under-haze" else None
        fit = fit_hapke(start=start, n=args.n, fixed=fixed, haze=tables)
        print(
            f"fit: {fit.law.params()}, w_V {fit.w_v:.4f}, rms 0-50 {fit.residuals.rms_0_50_mag:.4f}, "
            f"rms 50-120 {fit.residuals.rms_50_120_mag:.4f}"
        )
        print("band w:", band_single_scattering_albedos(fit.law, n=32 if tables else 64, haze=tables))
    if tables is None and not args.fit:
        print(_report())


if __name__ == "__main__":
    import sys

    from .errors import UserInputError

    try:
        _main()
    except UserInputError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
