"""Photometric laws and Mars' disk-integrated phase curve (issue 4), against analytic and published authorities.

* Every law: reciprocity, finiteness, directional-hemispherical albedo <= 1 where the law conserves energy, and
  its disk-integrated phase function from :func:`disk_integrated_reflectance` against an independent second scheme
  (an orthographic image-plane quadrature, the way a render measures it) and, where one exists, the closed form.
* Hapke's smooth, isotropic, surge-free limit against the classic formula with Chandrasekhar's exact H-function.
* The NumPy and Dr.Jit evaluations of each law, directly and inside the Mitsuba BSDF.
* The default (fitted) Hapke law against Mallama and Hilton (2018) and Mallama et al. (2017).
"""

from __future__ import annotations

import numpy as np
import pytest

from marsopnav.scenes import phase_curve as pc
from marsopnav.scenes.photometry import (
    LAWS,
    Hapke,
    Lambert,
    LommelSeeliger,
    LunarLambert,
    Minnaert,
    drjit_ops,
    get_law,
    hapke_h,
    lambert_sphere_phase_integral,
    lommel_seeliger_sphere_phase_integral,
)
from marsopnav.scenes.spectra import GRID_NM, MARS_GEOMETRIC_ALBEDO, UBVRI_WAVELENGTH_NM

#: Reciprocity is algebraic (the two orders take mirrored branches), so only float64 rounding separates them.
RECIPROCITY_REL = 1e-9
#: Gauss-Legendre disk integration of smooth integrands: exact closed forms are met to rounding level.
CLOSED_FORM_REL = 1e-9
#: Two independent quadratures of the same law: the image-plane scheme's error (kinks at the terminator and, for
#: Hapke, at i = e) is below 1e-4 at its resolution; 1e-3 leaves margin and is 0.001 mag.
SCHEME_REL = 1e-3
#: Energy conservation: the hemispherical quadrature is accurate to ~1e-6; nothing may exceed 1 by more.
ALBEDO_SLACK = 1e-6
#: Hapke's 2002 H approximation is within 1 % of the exact H (Hapke 2002), so the product H(mu0) H(mu) within 2 %.
H_APPROX_REL = 0.01
HH_APPROX_REL = 0.02
#: NumPy (float64) against Dr.Jit (float32) on the same float32 inputs: float32 rounding of ~1e-7 per operation.
#: Hapke's roughness depends on the azimuth psi through sqrt(1 - cos psi), which float32 cancellation in
#: cos psi = (cos g - mu0 mu) / (sin i sin e) resolves only to ~1e-4 within a few degrees of psi = 0 (worst at
#: grazing, where S's denominator 1 - f(psi) + ... is itself small): measured 2e-5 at psi 0.2-3 deg.
DRJIT_REL = 1e-5
DRJIT_REL_NEAR_PSI0 = 1e-4

#: Laws as tested, each with the largest albedo parameter for which it conserves energy at every incidence.
CASES = [
    (Lambert(), 1.0),
    (LommelSeeliger(), 1.0),
    (LommelSeeliger(b=0.5, c=0.9), 1.0),
    (LunarLambert(), 0.25),  # A <= 1 / (1 + 3 L) with L <= 1 (see LunarLambert's docstring)
    (Minnaert(k=1.0), 1.0),
    (Minnaert(k=1.4), 1.0),
    (Hapke(), 1.0),  # the fitted default
    (Hapke(b=0.12, c=0.60, roughness_deg=20.0, b0=0.6, h=0.15), 1.0),  # REFERENCE's effective fit
    (Hapke(b=0.0, roughness_deg=0.0, b0=0.0), 1.0),  # smooth, isotropic, no surge
    (Hapke(b=0.4, c=0.2, roughness_deg=45.0, b0=0.3, h=0.03), 1.0),
]
#: Also tested for reciprocity, finiteness and the disk integral, though they do not conserve energy at every
#: incidence for albedo 1 (the law's known limitations, documented in the laws' docstrings).
EXTRA_LAWS = [Minnaert(k=0.6), Hapke(roughness_deg=0.0)]
ALL_LAWS = [law for law, _ in CASES] + EXTRA_LAWS


def _ids(laws):
    return [f"{law.name}:{','.join(f'{k}={v}' for k, v in law.params().items() if k != 'law')}" for law in laws]


def _random_geometry(n, seed=1):
    """Random (mu0, mu, cos g) with g consistent with the two directions (relative azimuth uniform)."""
    rng = np.random.default_rng(seed)
    mu0, mu, phi = rng.uniform(0, 1, n), rng.uniform(0, 1, n), rng.uniform(0, np.pi, n)
    cos_g = mu0 * mu + np.sqrt(1 - mu0**2) * np.sqrt(1 - mu**2) * np.cos(phi)
    return mu0, mu, cos_g, phi


def hemispherical_albedo(law, mu0, albedo, n=96):
    """``integral f(mu0, mu, g) mu dOmega`` over the outgoing hemisphere, Gauss-Legendre in mu and azimuth."""
    x, wt = np.polynomial.legendre.leggauss(n)
    mu, w_mu = 0.5 * (x + 1), 0.5 * wt
    phi, w_phi = 0.5 * np.pi * (x + 1), 0.5 * np.pi * wt  # [0, pi], doubled by symmetry
    m0 = np.atleast_1d(mu0)[:, None, None]
    m = mu[None, :, None]
    cos_g = m0 * m + np.sqrt(1 - m0**2) * np.sqrt(1 - m**2) * np.cos(phi)[None, None, :]
    f = law.brdf(m0 + 0 * m, m + 0 * m0, cos_g, albedo)
    return 2.0 * np.sum(f * m * w_mu[None, :, None] * w_phi[None, None, :], axis=(1, 2))


def image_plane_reflectance(law, alpha_deg, albedo, n_r=160, n_phi=320):
    """``p Phi`` by an orthographic image of the unit disk: ``integral f mu0 dA_projected`` (REFERENCE section 4).

    Independent of :func:`disk_integrated_reflectance`: polar coordinates around the line of sight, radius
    ``r = sin u`` (Gauss in ``u``, which removes the limb's square-root behaviour), uniform azimuth; the lit part is
    selected pixel by pixel by ``mu0 > 0``.
    """
    a = np.radians(alpha_deg)
    x, wt = np.polynomial.legendre.leggauss(n_r)
    u, w_u = 0.25 * np.pi * (x + 1), 0.25 * np.pi * wt
    phi = (np.arange(n_phi) + 0.5) * (2 * np.pi / n_phi)
    r, ph = np.sin(u)[:, None], phi[None, :]
    mu = np.cos(u)[:, None] + 0 * ph
    y = r * np.cos(ph)
    mu0 = mu * np.cos(a) + y * np.sin(a)
    lit = mu0 > 0
    f = law.brdf(np.where(lit, mu0, 0.0), mu, np.full_like(mu, np.cos(a)), albedo)
    dA = (np.sin(u) * np.cos(u) * w_u)[:, None] * (2 * np.pi / n_phi)
    return float(np.sum(np.where(lit, f * mu0, 0.0) * dA))


def h_exact(mu, w, n=200):
    """Chandrasekhar's H-function for isotropic scattering, by iterating
    ``1 / H(mu) = sqrt(1 - w) + (w / 2) integral_0^1 mu' H(mu') / (mu + mu') dmu'`` on Gauss nodes (Nystrom)."""
    x, wt = np.polynomial.legendre.leggauss(n)
    m, wm = 0.5 * (x + 1), 0.5 * wt
    gamma = np.sqrt(1 - w)
    h = np.ones(n)
    for _ in range(2000):
        h_new = 1.0 / (gamma + 0.5 * w * np.sum(wm * m * h / (m[:, None] + m), axis=1))
        if np.max(np.abs(h_new - h)) < 1e-14:
            break
        h = h_new
    moment0 = np.sum(wm * h_new)
    mu = np.atleast_1d(mu)
    return 1.0 / (gamma + 0.5 * w * np.sum(wm * m * h_new / (mu[:, None] + m), axis=1)), moment0


def test_registry_and_params_round_trip():
    assert set(LAWS) == {"lambert", "lommel_seeliger", "lunar_lambert", "minnaert", "hapke"}
    for law in ALL_LAWS:
        params = dict(law.params())
        assert get_law(params.pop("law"), **params) == law
    with pytest.raises(ValueError, match="roughness_deg = 95"):
        Hapke(roughness_deg=95.0)
    with pytest.raises(ValueError, match="unknown photometric law 'oren'"):
        get_law("oren")


@pytest.mark.parametrize("law", ALL_LAWS, ids=_ids(ALL_LAWS))
def test_reciprocity(law):
    mu0, mu, cos_g, _ = _random_geometry(4000)
    albedo = 0.7
    np.testing.assert_allclose(
        law.brdf(mu0, mu, cos_g, albedo), law.brdf(mu, mu0, cos_g, albedo), rtol=RECIPROCITY_REL, atol=0
    )


@pytest.mark.parametrize("law", ALL_LAWS, ids=_ids(ALL_LAWS))
def test_finite_and_non_negative_everywhere(law):
    # Every combination of grazing, normal and intermediate cosines and phase angles 0 and 180 deg, including
    # combinations no real geometry produces: a law must never hand the renderer a NaN.
    c = np.array([0.0, 1e-9, 1e-4, 0.3, 0.999999, 1.0])
    g = np.array([-1.0, -0.5, 0.0, 0.5, 1.0 - 1e-9, 1.0])
    mu0, mu, cos_g = (a.ravel() for a in np.meshgrid(c, c, g, indexing="ij"))
    with np.errstate(divide="raise", over="raise", invalid="raise"):  # exp underflow to 0 is intended
        for albedo in (0.0, 0.5, 1.0):
            f = law.brdf(mu0, mu, cos_g, albedo)
            assert np.all(np.isfinite(f)) and np.all(f >= 0)


@pytest.mark.parametrize("law,albedo", CASES, ids=_ids([c[0] for c in CASES]))
def test_directional_hemispherical_albedo_at_most_one(law, albedo):
    mu0 = np.array([1.0, 0.9, 0.7, 0.5, 0.3, 0.1, 0.03, 0.01, 0.001])
    a = hemispherical_albedo(law, mu0, albedo)
    assert np.all(a <= 1.0 + ALBEDO_SLACK), a
    assert np.all(a > 0)


def test_directional_albedos_match_closed_forms():
    mu0 = np.array([1.0, 0.7, 0.3, 0.05])
    # Lambert: A.
    np.testing.assert_allclose(hemispherical_albedo(Lambert(), mu0, 0.4), 0.4, rtol=1e-9)
    # Minnaert: 2 A mu0^(k-1) / (k + 1), also for k < 1 where it exceeds 1 at grazing incidence.
    for k in (0.6, 1.4):
        np.testing.assert_allclose(
            hemispherical_albedo(Minnaert(k=k), mu0, 0.5, n=400), 2 * 0.5 * mu0 ** (k - 1) / (k + 1), rtol=1e-3
        )
    # Isotropic Lommel-Seeliger: (w / 2) (1 - mu0 ln(1 + 1 / mu0)).
    np.testing.assert_allclose(
        hemispherical_albedo(LommelSeeliger(), mu0, 0.8), 0.4 * (1 - mu0 * np.log1p(1 / mu0)), rtol=1e-6
    )


@pytest.mark.parametrize("law", ALL_LAWS, ids=_ids(ALL_LAWS))
def test_disk_integral_against_image_plane_quadrature(law):
    alpha_deg = np.array([0.0, 5.0, 20.0, 45.0, 75.0, 110.0, 140.0])
    albedo = 0.5
    a = pc.disk_integrated_reflectance(law, alpha_deg, albedo)
    b = np.array([image_plane_reflectance(law, x, albedo) for x in alpha_deg])
    np.testing.assert_allclose(a, b, rtol=SCHEME_REL)


def test_disk_integrals_match_closed_forms():
    alpha_deg = np.linspace(0.0, 170.0, 18)
    a_rad = np.radians(alpha_deg)
    lam = lambert_sphere_phase_integral(a_rad)
    ls = lommel_seeliger_sphere_phase_integral(a_rad)
    np.testing.assert_allclose(
        pc.disk_integrated_reflectance(Lambert(), alpha_deg, 0.3), 0.2 * lam, rtol=CLOSED_FORM_REL
    )
    np.testing.assert_allclose(pc.disk_integrated_reflectance(LommelSeeliger(), alpha_deg, 0.8), 0.1 * ls, rtol=1e-7)
    # Lunar-Lambert is L x (Lommel-Seeliger with w = 8 A) + (1 - L) x Lambert: p Phi = A [L Phi_LS + 2/3 (1-L) Phi_L].
    law = LunarLambert()
    blend = law.blend(np.cos(a_rad))
    np.testing.assert_allclose(
        pc.disk_integrated_reflectance(law, alpha_deg, 0.25),
        0.25 * (blend * ls + (2 / 3) * (1 - blend) * lam),
        rtol=1e-7,
    )
    # Minnaert at zero phase: p = 2 A / (2 k + 1).
    for k in (0.6, 1.4):
        assert pc.geometric_albedo(Minnaert(k=k), 0.3) == pytest.approx(0.6 / (2 * k + 1), rel=1e-6)


def test_hapke_h_function_against_chandrasekhar():
    mu = np.linspace(0.0, 1.0, 51)
    for w in (0.1, 0.5, 0.66, 0.9, 0.99):
        exact, moment0 = h_exact(mu, w)
        # The solver itself: H's zeroth moment is (2 / w)(1 - sqrt(1 - w)) (Chandrasekhar 1960, eq. V.9).
        assert moment0 == pytest.approx(2 / w * (1 - np.sqrt(1 - w)), rel=1e-9)
        np.testing.assert_allclose(hapke_h(mu, w), exact, rtol=H_APPROX_REL)


def test_hapke_smooth_isotropic_limit_is_the_classic_formula():
    # Roughness 0, B0 0, isotropic P: r = (w / 4 pi) mu0 / (mu0 + mu) [1 + H(mu0) H(mu) - 1] (Hapke 1981).
    law = Hapke(b=0.0, c=0.5, roughness_deg=0.0, b0=0.0)
    mu0, mu, cos_g, _ = _random_geometry(300, seed=4)
    for w in (0.3, 0.66, 0.95):
        h0, _ = h_exact(mu0, w)
        h1, _ = h_exact(mu, w)
        classic = w / (4 * np.pi) * h0 * h1 / (mu0 + mu)
        np.testing.assert_allclose(law.brdf(mu0, mu, cos_g, w), classic, rtol=HH_APPROX_REL)


def test_hapke_roughness_reduces_to_smooth_at_normal_incidence_and_emission():
    # At i = e = 0, Hapke's S = 1 and mu0e = mue = chi (Hapke 1984): r_rough(0, 0, 0) = r_smooth(chi, chi, 0),
    # i.e. f_rough(1, 1) = chi f_smooth(chi, chi).
    rough, smooth = Hapke(roughness_deg=25.0), Hapke(roughness_deg=0.0)
    chi = 1 / np.sqrt(1 + np.pi * np.tan(np.radians(25.0)) ** 2)
    assert rough.brdf(1.0, 1.0, 1.0, 0.6) == pytest.approx(chi * float(smooth.brdf(chi, chi, 1.0, 0.6)), rel=1e-12)
    # Roughness darkens the limb and terminator: grazing geometry loses light to shadows.
    assert rough.brdf(0.1, 0.1, 0.2, 0.6) < smooth.brdf(0.1, 0.1, 0.2, 0.6)


def _llvm_or_skip():
    from marsopnav.renderer.variants import llvm_status

    ok, why = llvm_status()
    if not ok:
        pytest.skip(f"Dr.Jit's LLVM back end is unavailable: {why}")


@pytest.mark.parametrize("law", ALL_LAWS, ids=_ids(ALL_LAWS))
def test_numpy_and_drjit_agree(law):
    _llvm_or_skip()
    from drjit.llvm.ad import Array4f, Float

    mu0, mu, cos_g, phi = _random_geometry(2000, seed=7)
    mu0[:20], mu[20:40] = 0.0, 0.0
    mu0, mu, cos_g = (x.astype(np.float32).astype(np.float64) for x in (mu0, mu, cos_g))
    spectrum = (0.3, 0.45, 0.66, 0.95)  # one lane's four wavelengths, broadcast against per-lane cosines
    f = law.brdf(Float(mu0), Float(mu), Float(cos_g), Array4f(*spectrum), drjit_ops())
    near_psi0 = np.degrees(phi) < 5.0
    for k, albedo in enumerate(spectrum):
        ref = law.brdf(mu0, mu, cos_g, albedo)
        rel = np.abs(np.array(f[k]) / np.where(ref > 0, ref, 1.0) - np.where(ref > 0, 1.0, 0.0))
        assert np.max(rel[~near_psi0]) < DRJIT_REL
        assert np.max(rel[near_psi0], initial=0.0) < DRJIT_REL_NEAR_PSI0


@pytest.mark.parametrize(
    "law",
    [Lambert(), LunarLambert(), Minnaert(k=0.7), Hapke()],
    ids=_ids([Lambert(), LunarLambert(), Minnaert(k=0.7), Hapke()]),
)
def test_law_inside_the_mitsuba_bsdf(law, variant):
    """``eval`` of the Mitsuba BSDF is ``f mu0`` of the law, per wavelength, in each available variant."""
    from marsopnav.renderer import variants
    from marsopnav.scenes.surface_bsdf import make_surface_bsdf

    mi = variants.activate(variant)
    import drjit as dr

    albedo_v = 0.6
    bsdf = make_surface_bsdf(law, albedo_v, np.ones_like(GRID_NM), None)
    wi = np.array([[0.3, 0.1, 0.95], [0.0, 0.0, 1.0], [-0.6, 0.2, 0.3], [0.5, -0.5, 0.2]])
    wo = np.array([[-0.2, 0.4, 0.9], [0.7, 0.0, 0.7], [0.8, 0.1, 0.5], [0.49, -0.51, 0.25]])
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    ref = law.brdf(wo[:, 2], wi[:, 2], np.sum(wi * wo, axis=1), albedo_v) * wo[:, 2]
    for k in range(len(wi)):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.p = mi.Point3f(3396.0, 0.0, 0.0)
        si.wi = mi.Vector3f(*map(float, wi[k]))
        si.wavelengths = (
            mi.Spectrum(450.0, 550.0, 650.0, 750.0)
            if dr.is_jit_v(mi.Float)
            else mi.Spectrum([450.0, 550.0, 650.0, 750.0])
        )
        value = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(*map(float, wo[k])), True)
        got = np.array(value, dtype=float).ravel()
        np.testing.assert_allclose(got, ref[k], rtol=DRJIT_REL_NEAR_PSI0)


def test_mallama_curve_and_magnitude_scale():
    assert pc.mallama_v(0.0) == pytest.approx(-1.601)
    assert pc.mallama_v(50.0) == pytest.approx(-0.793, abs=1e-3)
    assert pc.mallama_v(50.0 + 1e-9) == pytest.approx(-0.792, abs=1e-3)  # the two pieces join to 0.001 mag
    assert pc.mallama_v(120.0) == pytest.approx(-0.367 - 0.02573 * 120 + 0.0003445 * 120**2)
    with pytest.raises(ValueError, match="0-120 deg"):
        pc.mallama_v(130.0)
    # REFERENCE section 4: V(1, alpha) = -3.536 - 2.5 log10(p Phi) for R = 3389.5 km and V_sun = -26.76.
    assert pc.v_magnitude(1.0) == pytest.approx(-3.536, abs=5e-4)
    assert pc.v_magnitude(0.17) == pytest.approx(-3.536 - 2.5 * np.log10(0.17), abs=5e-4)


def test_albedo_for_geometric_inverts_the_disk_integral():
    for law in (Lambert(), Hapke(), LunarLambert()):
        a = pc.albedo_for_geometric(law, 0.15)
        assert pc.geometric_albedo(law, a) == pytest.approx(0.15, rel=1e-9)
    assert pc.albedo_for_geometric(Lambert(), 0.2) == pytest.approx(0.3, rel=1e-9)  # p = 2 A / 3
    with pytest.raises(ValueError, match="out of reach"):
        pc.albedo_for_geometric(Lambert(), 0.9)


def test_default_law_meets_the_phase_curve_aims():
    # Issue 4's aims: 0.05 mag rms over 0-50 deg and 0.08 over 50-120 deg against Mallama and Hilton (2018).
    res = pc.phase_curve_residuals(pc.default_mars_law(), pc.MARS_HAPKE_W_V, n=48)
    assert res.rms_0_50_mag <= pc.AIM_RMS_0_50_MAG
    assert res.rms_50_120_mag <= pc.AIM_RMS_50_120_MAG
    # The values the phase_curve docstring quotes (0.0247 and 0.0460 mag), so a change of law or integrator shows.
    assert res.rms_0_50_mag == pytest.approx(0.0247, abs=5e-4)
    assert res.rms_50_120_mag == pytest.approx(0.0460, abs=5e-4)


def test_default_law_geometric_albedos_within_five_percent():
    law = pc.default_mars_law()
    for band, w in pc.MARS_HAPKE_W_BY_BAND.items():
        p = pc.geometric_albedo(law, w)
        assert p == pytest.approx(MARS_GEOMETRIC_ALBEDO[band], rel=0.05)  # issue 4's aim
        assert p == pytest.approx(MARS_GEOMETRIC_ALBEDO[band], rel=5e-4)  # what the 4-decimal rounding leaves


def test_single_scattering_albedo_spectrum():
    w = pc.single_scattering_albedo_spectrum()
    assert w.shape == GRID_NM.shape
    for band, lam in UBVRI_WAVELENGTH_NM.items():
        assert np.interp(lam, GRID_NM, w) == pytest.approx(pc.MARS_HAPKE_W_BY_BAND[band], abs=2e-3)
    assert w[0] == pc.MARS_HAPKE_W_BY_BAND["U"] and w[-1] == pc.MARS_HAPKE_W_BY_BAND["I"]  # flat outside
    assert np.all((w > 0) & (w < 1))


def test_albedo_map_for_relative_reflectance_keeps_disk_mean():
    rel = np.array([0.5, 0.8, 1.0, 1.2, 1.5])
    # Linear laws: the map just scales the albedo.
    np.testing.assert_allclose(pc.albedo_map_for_relative_reflectance(Lambert(), 0.3, rel), 0.3 * rel, rtol=1e-3)
    # Hapke: geometric albedo scales with the map; a plain w x map would overshoot the bright side.
    law = pc.default_mars_law()
    w = pc.albedo_map_for_relative_reflectance(law, pc.MARS_HAPKE_W_V, rel)
    p = np.array([pc.geometric_albedo(law, x, 32) for x in w])
    np.testing.assert_allclose(p, pc.geometric_albedo(law, pc.MARS_HAPKE_W_V, 32) * rel, rtol=2e-3)


def test_fit_hapke_recovers_its_own_curve_quickly():
    # A short fit (REFERENCE's c = 0.6 held, coarse quadrature and phase grid) from REFERENCE's start meets the aims.
    fit = pc.fit_hapke(
        start=Hapke(b=0.12, c=0.6, roughness_deg=20.0, b0=0.6, h=0.15),
        n=16,
        alpha_deg=np.arange(0.0, 121.0, 10.0),
        fixed={"c": 0.6},
    )
    assert fit.residuals.meets_aims()
    assert pc.geometric_albedo(fit.law, fit.w_v, 16) == pytest.approx(MARS_GEOMETRIC_ALBEDO["V"], rel=1e-6)


#: The renderer issue's radiometric tolerance; a Lambert sphere rendered the same way is off by 0.14 %
#: (mesh chords and limb pixels), the default Hapke law by 0.15-0.26 %.
RENDER_REL = 0.005


@pytest.mark.parametrize("phase_deg", [0.0, 40.0, 90.0])
def test_rendered_disk_matches_numerical_integration(fast_variant, phase_deg):
    """The default law through the whole renderer: the disk-integrated signal of a far, uniform Hapke sphere is
    ``p Phi(alpha) E_band (R / D)^2`` with ``p Phi`` from :func:`disk_integrated_reflectance`."""
    from helpers import setup_from

    from marsopnav.scenes.spectra import solar_irradiance_1au, spectral_response

    radius_km, distance_km = 3396.19, 2000 * 3396.19
    a = np.radians(phase_deg)
    # The scalar variant (no LLVM here) is slow: fewer pixels, samples and triangles, as the radiometry tests do.
    res, spp, level = (64, 8, 6) if fast_variant == "scalar_spectral" else (128, 16, 7)
    setup = setup_from(
        {
            "scene": {
                "albedo_map": "none",
                "reflectance_spectrum": "flat",
                "albedo": pc.MARS_HAPKE_W_V,
                "radii_km": [radius_km] * 3,
                "sun_direction": [float(np.cos(a)), float(np.sin(a)), 0.0],
                "sun_distance_au": 1.0,
                "mesh_level": level,
                "photometry": "hapke",
            },
            "camera": {
                "orbit": None,
                "position_km": [distance_km, 0.0, 0.0],
                "resolution_px": [res, res],
                "sensor_size_mm": [10.0, 10.0],
                "spectral_response": "flat:500:600",
                "fov_deg": 2 * np.degrees(np.arcsin(radius_km / distance_km)) * 1.25,
            },
            "render": {"variant": fast_variant, "spp": spp, "seed": 11},
        }
    )[1]
    img = setup.render().radiance_w_per_m2_sr
    e_band = float(np.sum(spectral_response("flat:500:600") * solar_irradiance_1au()))
    measured = float(np.sum(img * setup.intrinsics.pixel_solid_angle_sr())) / (e_band * (radius_km / distance_km) ** 2)
    expected = float(pc.disk_integrated_reflectance(pc.default_mars_law(), phase_deg, pc.MARS_HAPKE_W_V))
    assert measured == pytest.approx(expected, rel=RENDER_REL)
