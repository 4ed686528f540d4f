"""Photometric laws: the bidirectional reflectance of Mars' surface, as pure functions.

A law gives the BRDF ``f(mu0, mu, g)`` in sr^-1, so that the reflected radiance is ``L = E mu0 f`` for a
collimated irradiance ``E`` (W m^-2 nm^-1 normal to the beam): ``mu0 = cos(incidence)``, ``mu = cos(emission)``,
``cos_g = cos(phase angle)``, and ``albedo`` is the law's albedo parameter at that point and wavelength (the
Lambert albedo for Lambert, Minnaert and Lunar-Lambert; the single-scattering albedo ``w`` for Lommel-Seeliger and
Hapke). In Hapke's notation the bidirectional reflectance is ``r = mu0 f`` and the radiance factor ``pi mu0 f``.

Each law is written once against a small array namespace (``ops``) so that the same code runs on NumPy arrays
(tests, disk integrations) and inside the Mitsuba BSDF on Dr.Jit arrays (:mod:`marsopnav.scenes.surface_bsdf`).
There ``mu0``, ``mu`` and ``cos_g`` are one value per lane while ``albedo`` may be a 4-wavelength spectrum, so a
law uses only arithmetic and ``ops`` calls (which broadcast) and branches with ``ops.where``, never a Python ``if``
on an array; a Python ``if`` on a law's own (float) parameters is fine.

Every law is reciprocal (``f(mu0, mu, g) = f(mu, mu0, g)``) and finite for all ``mu0, mu`` in [0, 1] and ``g`` in
[0, 180] deg: the few places where the published formulas divide by a vanishing cosine or sine are guarded with
small floors, noted where they are.

Laws are looked up by name with :func:`get_law`; a new law registers itself in :data:`LAWS`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import ClassVar, Protocol

import numpy as np


class ArrayOps(Protocol):
    """The operations a law may use; :data:`NUMPY_OPS` and :func:`drjit_ops` provide them."""

    pi: float

    def where(self, cond, a, b): ...
    def sqrt(self, x): ...
    def exp(self, x): ...
    def log(self, x): ...
    def cos(self, x): ...
    def sin(self, x): ...
    def tan(self, x): ...
    def arccos(self, x): ...
    def clip(self, x, lo, hi): ...
    def maximum(self, a, b): ...
    def minimum(self, a, b): ...


class _NumpyOps:
    pi = np.pi
    where = staticmethod(np.where)
    sqrt = staticmethod(np.sqrt)
    exp = staticmethod(np.exp)
    log = staticmethod(np.log)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    tan = staticmethod(np.tan)
    arccos = staticmethod(np.arccos)
    clip = staticmethod(np.clip)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)


NUMPY_OPS = _NumpyOps()


def drjit_ops():
    """The :class:`ArrayOps` namespace on Dr.Jit (for use inside Mitsuba plugins)."""
    import drjit as dr

    class _DrOps:
        pi = float(np.pi)
        where = staticmethod(dr.select)
        sqrt = staticmethod(dr.sqrt)
        exp = staticmethod(dr.exp)
        log = staticmethod(dr.log)
        cos = staticmethod(dr.cos)
        sin = staticmethod(dr.sin)
        tan = staticmethod(dr.tan)
        arccos = staticmethod(dr.acos)
        clip = staticmethod(dr.clip)
        maximum = staticmethod(dr.maximum)
        minimum = staticmethod(dr.minimum)

    return _DrOps()


class PhotometricLaw(Protocol):
    """A surface reflectance law: see the module docstring."""

    name: ClassVar[str]

    def brdf(self, mu0, mu, cos_g, albedo, ops: ArrayOps = NUMPY_OPS): ...

    def params(self) -> dict: ...


# Floors that keep the formulas finite where they divide by a vanishing quantity. They are far below any cosine a
# render meets (a pixel's mu is > 1e-3 except within a few metres of the limb), so they change no result.
_TINY_COS = 1e-6
_TINY = 1e-12


def _params(law) -> dict:
    return {"law": law.name, **asdict(law)}


def _clamped_geometry(mu0, mu, cos_g, ops):
    return ops.clip(mu0, 0.0, 1.0), ops.clip(mu, 0.0, 1.0), ops.clip(cos_g, -1.0, 1.0)


def two_lobe_henyey_greenstein(cos_g, b: float, c: float, ops: ArrayOps = NUMPY_OPS):
    """Two-lobe Henyey-Greenstein single-particle phase function ``P(g)`` (Hapke 2012 ch. 6), 4 pi-normalized.

    ``P = c HG_back + (1 - c) HG_forward`` with ``HG_back = (1 - b^2) / (1 - 2 b cos g + b^2)^1.5`` (peaked at
    ``g = 0``, back to the source) and ``HG_forward = (1 - b^2) / (1 + 2 b cos g + b^2)^1.5``; ``b`` in [0, 1) is
    the lobe width, ``c`` in [0, 1] the backscatter fraction (REFERENCE section 4's convention; Hapke's own
    ``c_H = 2 c - 1``). ``b = 0`` is isotropic (``P = 1``).
    """
    one_b2 = 1.0 - b * b
    back_d = 1.0 + b * b - 2.0 * b * cos_g
    fwd_d = 1.0 + b * b + 2.0 * b * cos_g
    return c * one_b2 / (back_d * ops.sqrt(back_d)) + (1.0 - c) * one_b2 / (fwd_d * ops.sqrt(fwd_d))


def shadow_hiding_opposition(cos_g, b0: float, h: float, ops: ArrayOps = NUMPY_OPS):
    """Shadow-hiding opposition surge ``B(g) = B0 / (1 + tan(g / 2) / h)`` (Hapke 1986, Icarus 67, 264).

    Evaluated as ``B0 h / (h + tan(g / 2))`` with ``tan(g / 2) = sqrt((1 - cos g) / (1 + cos g))``, multiplied
    through by ``sqrt(1 + cos g)`` so that it stays finite at ``g = 180`` deg (where it is 0).
    """
    if b0 == 0.0:
        return 0.0 * cos_g
    s_plus = ops.sqrt(ops.maximum(1.0 + cos_g, 0.0))
    s_minus = ops.sqrt(ops.maximum(1.0 - cos_g, 0.0))
    return b0 * h * s_plus / (h * s_plus + s_minus)


def hapke_h(x, w, ops: ArrayOps = NUMPY_OPS):
    """Ambartsumian-Chandrasekhar H-function for isotropic scatterers, Hapke's 2002 approximation.

    ``H(x) = 1 / (1 - w x [r0 + (1 - 2 r0 x) / 2 ln((1 + x) / x)])`` with ``r0 = (1 - gamma) / (1 + gamma)``,
    ``gamma = sqrt(1 - w)`` (Hapke 2002, Icarus 157, 523, eq. 13); within about 1 % of the exact
    function for all ``w`` and ``x`` (tested against a numerical solution of Chandrasekhar's integral equation).
    ``x`` is floored at 1e-6 so that ``x ln(1/x)`` stays finite at ``x = 0`` (where ``H = 1``).
    """
    x = ops.maximum(x, _TINY_COS)
    gamma = ops.sqrt(ops.maximum(1.0 - w, 0.0))
    r0 = (1.0 - gamma) / (1.0 + gamma)
    return 1.0 / (1.0 - w * x * (r0 + (1.0 - 2.0 * r0 * x) * 0.5 * (ops.log(1.0 + x) - ops.log(x))))


def hapke_roughness(mu0, mu, cos_g, roughness_deg: float, ops: ArrayOps = NUMPY_OPS):
    """Hapke's macroscopic-roughness correction: effective cosines and the shadowing function.

    Returns ``(mu0e, mue, k)`` with ``mu0e``, ``mue`` the effective cosines of incidence and emission on the tilted
    facets and ``k = (mu0e / mu0) S(i, e, g)``, so that a rough surface's BRDF is the smooth one's with ``mu0e``,
    ``mue`` in place of ``mu0``, ``mu``, times ``k`` (Hapke 1984, Icarus 59, 41, eqs. 46-51; the same equations are
    eqs. 12.45-12.54 of Hapke's book, chapter 12):

    * ``chi = 1 / sqrt(1 + pi tan^2 theta)``, ``E1(x) = exp(-2 / pi cot theta cot x)``,
      ``E2(x) = exp(-1 / pi cot^2 theta cot^2 x)`` (eq. 12.45),
    * ``eta(x) = chi [cos x + sin x tan theta E2(x) / (2 - E1(x))]`` (eqs. 12.48-12.49),
    * ``psi`` the azimuth between the planes of incidence and emission,
      ``cos psi = (cos g - mu0 mu) / (sin i sin e)``, and ``f(psi) = exp(-2 tan(psi / 2))`` (eq. 12.51),
    * for ``e >= i`` (eqs. 12.46-12.47, 12.50)::

        mu0e = chi [cos i + sin i tan theta (cos psi E2(e) + sin^2(psi/2) E2(i)) / (2 - E1(e) - psi/pi E1(i))]
        mue  = chi [cos e + sin e tan theta (E2(e) - sin^2(psi/2) E2(i))         / (2 - E1(e) - psi/pi E1(i))]
        S    = mue / eta(e) * mu0 / eta(i) * chi / (1 - f + f chi mu0 / eta(i))

    * for ``i >= e`` the same with ``i`` and ``e`` exchanged inside the brackets and ``mu / eta(e)`` in the
      denominator of ``S`` (eqs. 12.52-12.54).

    Since ``mu0e(i, e) = mue(e, i)`` and ``k = mu0e mue chi / (eta(i) eta(e) (1 - f + f chi cos(min) / eta(min)))``,
    the result is reciprocal. ``tan(psi / 2)`` is taken as ``sqrt((1 - cos psi) / (1 + cos psi))`` (finite and
    non-negative at ``psi = 180`` deg, where ``tan`` of a rounded pi/2 can come out negative in float32); ``sin i``,
    ``sin e`` are floored at 1e-6, where ``E1``, ``E2`` vanish and ``psi`` no longer matters.
    """
    theta = math.radians(roughness_deg)
    tan_t = math.tan(theta)
    cot_t = 1.0 / tan_t
    chi = 1.0 / math.sqrt(1.0 + math.pi * tan_t * tan_t)

    sin_i = ops.sqrt(ops.maximum(1.0 - mu0 * mu0, 0.0))
    sin_e = ops.sqrt(ops.maximum(1.0 - mu * mu, 0.0))
    cot_i = mu0 / ops.maximum(sin_i, _TINY_COS)
    cot_e = mu / ops.maximum(sin_e, _TINY_COS)
    e1_i = ops.exp(-2.0 / math.pi * cot_t * cot_i)
    e1_e = ops.exp(-2.0 / math.pi * cot_t * cot_e)
    e2_i = ops.exp(-1.0 / math.pi * cot_t * cot_t * cot_i * cot_i)
    e2_e = ops.exp(-1.0 / math.pi * cot_t * cot_t * cot_e * cot_e)
    eta_i = chi * (mu0 + sin_i * tan_t * e2_i / (2.0 - e1_i))
    eta_e = chi * (mu + sin_e * tan_t * e2_e / (2.0 - e1_e))

    cos_psi = ops.clip((cos_g - mu0 * mu) / ops.maximum(sin_i * sin_e, _TINY), -1.0, 1.0)
    psi_over_pi = ops.arccos(cos_psi) * (1.0 / math.pi)
    sin2_half = 0.5 * (1.0 - cos_psi)
    tan_half = ops.sqrt((1.0 - cos_psi) / ops.maximum(1.0 + cos_psi, _TINY))
    f_psi = ops.exp(-2.0 * tan_half)

    # e >= i: the emission direction is the more oblique one.
    d_ei = ops.maximum(2.0 - e1_e - psi_over_pi * e1_i, _TINY)
    mu0e_ei = chi * (mu0 + sin_i * tan_t * (cos_psi * e2_e + sin2_half * e2_i) / d_ei)
    mue_ei = chi * (mu + sin_e * tan_t * (e2_e - sin2_half * e2_i) / d_ei)
    den_ei = 1.0 - f_psi + f_psi * chi * mu0 / eta_i
    # i >= e: the incidence direction is the more oblique one.
    d_ie = ops.maximum(2.0 - e1_i - psi_over_pi * e1_e, _TINY)
    mu0e_ie = chi * (mu0 + sin_i * tan_t * (e2_i - sin2_half * e2_e) / d_ie)
    mue_ie = chi * (mu + sin_e * tan_t * (cos_psi * e2_i + sin2_half * e2_e) / d_ie)
    den_ie = 1.0 - f_psi + f_psi * chi * mu / eta_e

    e_ge_i = mu <= mu0
    mu0e = ops.maximum(ops.where(e_ge_i, mu0e_ei, mu0e_ie), 0.0)
    mue = ops.maximum(ops.where(e_ge_i, mue_ei, mue_ie), 0.0)
    # The denominator vanishes only when both directions graze with psi = 0 (the law's 1 / mu divergence there).
    den = ops.maximum(ops.where(e_ge_i, den_ei, den_ie), _TINY_COS)
    k = mu0e * mue * chi / (eta_i * eta_e * den)
    return mu0e, mue, k


@dataclass(frozen=True)
class Lambert:
    """Lambert's law: ``f = A / pi`` with ``A`` the (spectral) Lambert albedo.

    A Lambert sphere of albedo ``A`` has geometric albedo ``2 A / 3`` and disk-integrated phase function
    ``(sin a + (pi - a) cos a) / pi`` (e.g. Russell 1916; REFERENCE section 4).
    """

    name: ClassVar[str] = "lambert"

    def brdf(self, mu0, mu, cos_g, albedo, ops: ArrayOps = NUMPY_OPS):
        return albedo * (1.0 / ops.pi) + 0.0 * mu0

    def params(self) -> dict:
        return {"law": self.name}


@dataclass(frozen=True)
class LommelSeeliger:
    """Lommel-Seeliger law, single scattering only: ``f = w P(g) / (4 pi (mu0 + mu))`` (Hapke 2012 ch. 8).

    ``albedo`` is the single-scattering albedo ``w``; ``P`` is the two-lobe Henyey-Greenstein phase function
    (:func:`two_lobe_henyey_greenstein`; ``b = 0``, the default, is isotropic, ``P = 1``). With ``P = 1`` the
    geometric albedo is ``w / 8`` and the disk-integrated phase function
    ``1 - sin(a/2) tan(a/2) ln(cot(a/4))``. ``mu0 + mu`` is floored at 1e-6 (the law's grazing singularity).
    """

    name: ClassVar[str] = "lommel_seeliger"
    b: float = 0.0
    c: float = 0.5

    def __post_init__(self):
        if not 0.0 <= self.b < 1.0 or not 0.0 <= self.c <= 1.0:
            raise ValueError(f"lommel_seeliger: need 0 <= b < 1 and 0 <= c <= 1, got b = {self.b}, c = {self.c}")

    def brdf(self, mu0, mu, cos_g, albedo, ops: ArrayOps = NUMPY_OPS):
        mu0, mu, cos_g = _clamped_geometry(mu0, mu, cos_g, ops)
        p = two_lobe_henyey_greenstein(cos_g, self.b, self.c, ops)
        return albedo * p * (1.0 / (4.0 * ops.pi)) / ops.maximum(mu0 + mu, _TINY_COS)

    def params(self) -> dict:
        return _params(self)


@dataclass(frozen=True)
class LunarLambert:
    """McEwen's Lunar-Lambert law: ``f = A [2 L(g) / (mu0 + mu) + 1 - L(g)] / pi`` (McEwen 1991, Icarus 92, 298).

    A blend of Lommel-Seeliger (weight ``L``) and Lambert, equal to Lambert's ``A / pi`` at normal incidence and
    emission. ``L(g) = 1 + l1 g + l2 g^2 + l3 g^3`` with ``g`` in degrees: McEwen's (1996, LPSC 27, 841) lunar fit
    ``l1 = -0.019``, ``l2 = 2.42e-4``, ``l3 = -1.46e-6`` by default (the values USGS ISIS uses in its
    ``LunarLambertMcEwen`` model). The cubic leaves [0, 1] beyond about 100 deg, where it is clipped to [0, 1] to
    keep ``f >= 0``. Geometric albedo ``A``; disk-integrated
    ``p Phi = A [L Phi_LS(a) + 2/3 (1 - L) Phi_Lambert(a)]``.

    Energy: the directional-hemispherical albedo is ``A [4 L (1 - mu0 ln(1 + 1/mu0)) + 1 - L]``, which reaches
    ``A (1 + 3 L)`` at grazing incidence, so the law conserves energy only for ``A <= 1 / (1 + 3 L)``.
    """

    name: ClassVar[str] = "lunar_lambert"
    l1_per_deg: float = -0.019
    l2_per_deg2: float = 2.42e-4
    l3_per_deg3: float = -1.46e-6

    def blend(self, cos_g, ops: ArrayOps = NUMPY_OPS):
        """``L(g)`` clipped to [0, 1]."""
        g_deg = ops.arccos(ops.clip(cos_g, -1.0, 1.0)) * (180.0 / math.pi)
        poly = 1.0 + g_deg * (self.l1_per_deg + g_deg * (self.l2_per_deg2 + g_deg * self.l3_per_deg3))
        return ops.clip(poly, 0.0, 1.0)

    def brdf(self, mu0, mu, cos_g, albedo, ops: ArrayOps = NUMPY_OPS):
        mu0, mu, cos_g = _clamped_geometry(mu0, mu, cos_g, ops)
        lg = self.blend(cos_g, ops)
        return albedo * (1.0 / ops.pi) * (2.0 * lg / ops.maximum(mu0 + mu, _TINY_COS) + 1.0 - lg)

    def params(self) -> dict:
        return _params(self)


@dataclass(frozen=True)
class Minnaert:
    """Minnaert's law: ``f = A / pi (mu0 mu)^(k - 1)`` (Minnaert 1941, ApJ 93, 403).

    ``k = 1`` is Lambert; ``k < 1`` brightens the limb. Geometric albedo ``2 A / (2 k + 1)``. The product
    ``mu0 mu`` is floored at 1e-12, bounding the law's limb singularity for ``k < 1``. Energy: the
    directional-hemispherical albedo is ``2 A mu0^(k-1) / (k + 1)``, at most 1 for all ``mu0`` only when
    ``k >= 1`` (and ``A <= (k + 1) / 2``); for ``k < 1`` it grows without bound at grazing incidence, a known
    limitation of the law, so keep ``A`` small there.
    """

    name: ClassVar[str] = "minnaert"
    k: float = 0.8

    def brdf(self, mu0, mu, cos_g, albedo, ops: ArrayOps = NUMPY_OPS):
        mu0, mu, cos_g = _clamped_geometry(mu0, mu, cos_g, ops)
        if self.k == 1.0:
            return albedo * (1.0 / ops.pi) + 0.0 * mu0
        return albedo * (1.0 / ops.pi) * ops.exp((self.k - 1.0) * ops.log(ops.maximum(mu0 * mu, _TINY)))

    def params(self) -> dict:
        return _params(self)


@dataclass(frozen=True)
class Hapke:
    """Hapke's bidirectional reflectance with shadow-hiding opposition surge and macroscopic roughness.

    ``r(i, e, g) = mu0 f = w / (4 pi) mu0e / (mu0e + mue) [P(g) (1 + B(g)) + H(mu0e) H(mue) - 1] S(i, e, g)``
    (Hapke, *Theory of Reflectance and Emittance Spectroscopy*, 1993 and 2012, eq. 12.55 with porosity factor
    ``K = 1`` and no coherent-backscatter term; from Hapke 1981, JGR 86, 3039; 1984; 1986):

    * ``albedo`` is the single-scattering albedo ``w`` (clipped to [0, 1]),
    * ``P`` the two-lobe Henyey-Greenstein phase function with width ``b`` and backscatter fraction ``c``
      (:func:`two_lobe_henyey_greenstein`),
    * ``B = b0 / (1 + tan(g / 2) / h)`` the shadow-hiding opposition surge (:func:`shadow_hiding_opposition`),
    * ``H`` Hapke's 2002 approximation of the H-function (:func:`hapke_h`),
    * ``mu0e``, ``mue``, ``S`` Hapke's 1984 roughness correction for mean slope ``roughness_deg``
      (:func:`hapke_roughness`); 0 gives the smooth surface.

    The defaults are the effective disk-integrated fit to Mars' V-band phase curve made by
    :func:`marsopnav.scenes.phase_curve.fit_hapke` (see :data:`marsopnav.scenes.phase_curve.MARS_HAPKE_W_BY_BAND`
    for the single-scattering albedos that go with them, and that module's docstring for the residuals). It is a
    disk-integrated fit that absorbs Mars' atmosphere, not a surface retrieval.
    """

    name: ClassVar[str] = "hapke"
    b: float = 0.132
    c: float = 0.0
    roughness_deg: float = 30.4
    b0: float = 1.0
    h: float = 0.109

    def __post_init__(self):
        bad = []
        if not 0.0 <= self.b < 1.0:
            bad.append(f"b = {self.b} (need 0 <= b < 1)")
        if not 0.0 <= self.c <= 1.0:
            bad.append(f"c = {self.c} (need 0 <= c <= 1)")
        if not 0.0 <= self.roughness_deg < 90.0:
            bad.append(f"roughness_deg = {self.roughness_deg} (need 0 <= roughness_deg < 90)")
        if self.b0 < 0.0:
            bad.append(f"b0 = {self.b0} (need b0 >= 0)")
        if self.h <= 0.0:
            bad.append(f"h = {self.h} (need h > 0)")
        if bad:
            raise ValueError("bad Hapke parameters: " + "; ".join(bad))

    def brdf(self, mu0, mu, cos_g, albedo, ops: ArrayOps = NUMPY_OPS):
        mu0, mu, cos_g = _clamped_geometry(mu0, mu, cos_g, ops)
        w = ops.clip(albedo, 0.0, 1.0)
        p = two_lobe_henyey_greenstein(cos_g, self.b, self.c, ops)
        bsh = shadow_hiding_opposition(cos_g, self.b0, self.h, ops)
        if self.roughness_deg > 0.0:
            mu0e, mue, k = hapke_roughness(mu0, mu, cos_g, self.roughness_deg, ops)
        else:
            mu0e, mue, k = mu0, mu, 1.0
        bracket = p * (1.0 + bsh) + hapke_h(mu0e, w, ops) * hapke_h(mue, w, ops) - 1.0
        return w * (1.0 / (4.0 * ops.pi)) * k * bracket / ops.maximum(mu0e + mue, _TINY_COS)

    def params(self) -> dict:
        return _params(self)


LAWS: dict[str, type] = {cls.name: cls for cls in (Lambert, LommelSeeliger, LunarLambert, Minnaert, Hapke)}


def get_law(name: str, **params) -> PhotometricLaw:
    """The law called ``name`` with its parameters; ``ValueError`` naming the known laws otherwise."""
    try:
        cls = LAWS[name]
    except KeyError:
        raise ValueError(f"unknown photometric law {name!r}; known: {', '.join(sorted(LAWS))}") from None
    return cls(**params)


def lambert_sphere_phase_integral(phase_rad: np.ndarray) -> np.ndarray:
    """Disk-integrated phase function of a Lambert sphere, ``Phi(a) = (sin a + (pi - a) cos a) / pi``."""
    a = np.asarray(phase_rad, dtype=float)
    return (np.sin(a) + (np.pi - a) * np.cos(a)) / np.pi


def lommel_seeliger_sphere_phase_integral(phase_rad: np.ndarray) -> np.ndarray:
    """Disk-integrated phase function of a Lommel-Seeliger sphere (isotropic scatterers),
    ``Phi(a) = 1 - sin(a/2) tan(a/2) ln(cot(a/4))`` (the classical result); 1 at ``a = 0``."""
    a = np.asarray(phase_rad, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = 1.0 - np.sin(a / 2) * np.tan(a / 2) * np.log(1.0 / np.tan(a / 4))
    return np.where(a > 0, phi, 1.0)
