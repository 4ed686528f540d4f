"""A fast estimator of Mars' dust haze: single scattering along each ray plus an approximate multiple-scattering term.

The haze is the layered shell of :mod:`marsopnav.scenes.atmosphere` (``layers`` shells of equal thickness, each
homogeneous with its layer's mean extinction: the medium Mitsuba's volumetric path tracer renders), here over a
sphere of radius ``radius_km``. Every quantity is per unit solar irradiance (the haze is spectrally flat, so the
solar spectrum multiplies the result) and the geometry of a point is its height ``h_km`` above the sphere and the
cosine ``mu`` between the local vertical (the radial direction) and a direction.

Radiance reaching the camera along a ray (direction ``d``, unit; the Sun towards ``s``), from the formal solution
of the transfer equation with the source split into orders (Chandrasekhar 1960, *Radiative Transfer*):

    L = T(p, -d) [rho mu0 T(p, s) + E_sky(mu0) A_h(mu) / pi]                  (the surface, if the ray hits it at p)
      + integral over the ray in the shell of omega sigma(y) T(y, -d) [T(y, s) P(s . d) / (4 pi) + (1 - f) Psi(y)] dt

with ``rho`` the surface's BRDF (sr^-1) and ``mu0``, ``mu`` its cosines of incidence and emission.

* Forward peak: the dust's HG phase function (``g`` about 0.65) sends much of the light it scatters within 20-30 deg
  of its path, so every transmittance ``T`` is delta scaled (Joseph, Wiscombe and Weinman 1976, J. Atmos. Sci.
  33, 2452): the fraction ``f = g^2`` of the scattering counts as unscattered, the attenuation is
  ``sigma (1 - omega f)`` (:attr:`Shell.attenuation_per_km`), and the diffuse light (the multiple-scattering and
  sky terms) is scattered with ``omega sigma (1 - f)`` and the remaining phase function, HG with
  ``g' = g / (1 + g)`` (:func:`truncated_scattering`). The single scattering towards the camera keeps the exact
  phase function (the TMS correction of Nakajima and Tanaka 1988, JQSRT 40, 51).
* ``T(y, u) = exp(-tau')`` from ``y`` along ``u`` to space, 0 where the planet is in the way: the exact slant column
  through the layered spherical shells (:func:`optical_depth_to_space`, tabulated over ``(h, mu)`` by
  :func:`transmittance_table`; a spherical Chapman-type column, not the plane-parallel ``tau / mu``); towards the
  camera, ``T(y, -d)`` is the path back along the ray.
* ``P`` the Henyey-Greenstein phase function (:func:`henyey_greenstein`) of the scattering angle, ``cos = s . d``.
* ``Psi(h, mu_s, mu_v, phi)``, sr^-1: the radiance scattered a second time and more per unit (diffuse) scattering
  coefficient towards the camera (``mu_v`` the cosine of the direction towards it, ``phi`` its azimuth from the Sun
  about the local vertical), resolved in direction (:func:`diffuse_source_table`): at each point the once-scattered
  light ``L_1`` (the Sun's light with the truncated phase function, and the ground, a Lambert surface of the
  tables' ``ground_albedo`` lit by the attenuated Sun and by the sky) plus the light of the higher orders ``L_m``
  (the mean source of the second and higher orders at every point, Hillaire's geometric series of isotropic
  scatterings: Hillaire 2020, "A Scalable and Production Ready Sky and Atmosphere Rendering Technique", Computer
  Graphics Forum 39(4), 13-22; carried along each direction to the point) is scattered towards the camera with the
  truncated phase function, and a forward-lobe correction replaces the delta scaling's assumption that the light
  of the forward peak stays in its beam by the exact phase function's lobe over that field (in the spirit of
  Nakajima and Tanaka's IMS correction, 1988): it matters where a ray grazes the haze, whose neighbours above see
  space and below the planet. The ground's light and the sky's are coupled by one step of their fixed point and
  the geometric series of its ratio (:func:`haze_tables`).
* ``E_sky(mu0)`` the diffuse sky irradiance on the ground (the truncated single scattering and ``Psi`` integrated
  over the upper hemisphere, :func:`sky_irradiance_table`), which lights the surface as an isotropic sky; ``A_h(mu)``
  is the surface's directional-hemispherical albedo towards the camera (for the renderer: one cosine-weighted BSDF
  sample per camera sample).

The approximations are checked against the Monte-Carlo solution of the same problem
(:mod:`marsopnav.scenes.haze_monte_carlo`; ``bench/haze.py`` and the tests). Hillaire's isotropic second order
made the haze over a dark ground 8-10 % too bright and the light the ground sends through it 7-26 % too dark
(phase 60 deg, tau 0.3 / 0.9); resolving its direction, lighting the ground of ``Psi`` by the sky too and giving it
the band's albedo (:func:`band_ground_albedo`) brought ``bench/haze.py``'s disk flux within 2.1 % of the
Monte-Carlo reference. Along the limb the delta-scaled source then made the haze up to 19 % too bright at the limb
and 21 % too dark 35-60 km above it (the first order, the surface's and the haze's, matches the Monte Carlo there
to its 0.2-1 % noise: the error was all in the orders past it); the forward-lobe correction and the higher orders
carried along each direction (:func:`diffuse_source_table`) remove most of it. What is left: the lobe's correction
from a tabulated field (its angular quadrature and view grid move the limb by about 2 points), the isotropic
higher-order source, the isotropic sky on the surface; ``bench/haze.py`` and the README give the numbers.

Ellipsoid: the kernel (:mod:`marsopnav.renderer.convex_kernel`) takes the height of a point above the ellipsoid
along its radius and the cosines against the radial direction, and evaluates these tables built for the sphere
of the ellipsoid's mean radius; Mars' flattening (0.6 %) changes a slant column by well under 1 %.

Units: km, km^-1, radiance per unit irradiance in sr^-1. Pure NumPy functions; the kernel evaluates the tables.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .atmosphere import DustHaze, layer_boundaries_km, layer_extinction_per_km

#: The delta scaling's forward fraction is ``g`` to this power (module docstring).
FORWARD_FRACTION_EXPONENT = 2
#: Lowest ``mu`` of the transmittance tables: below it every ray from inside the shell meets the planet, as long as
#: the shell's top is under :data:`TOP_MAX_KM` (the grazing cosine at height ``h`` is ``-sqrt(1 - (R / (R + h))^2)``).
MU_MIN = -0.25
#: The highest shell top the tables hold: ``R (1 / sqrt(1 - MU_MIN^2) - 1)`` for Mars' polar radius (3376.2 km),
#: rounded down; a higher top would look up sunlight inside the planet's shadow.
TOP_MAX_KM = 110.0


@dataclass(frozen=True)
class Shell:
    """The layered haze over a sphere: radius (km), layer boundaries ``(N + 1,)`` (km above it), extinction per
    layer ``(N,)`` (km^-1), single-scattering albedo, HG asymmetry and the forward-peak fraction ``f`` of the
    delta scaling (module docstring)."""

    radius_km: float
    boundaries_km: np.ndarray
    extinction_per_km: np.ndarray
    single_scattering_albedo: float
    asymmetry: float
    forward_fraction: float = 0.0

    @property
    def top_km(self) -> float:
        return float(self.boundaries_km[-1])

    @property
    def attenuation_per_km(self) -> np.ndarray:
        """The delta-scaled extinction ``sigma (1 - omega f)`` that every transmittance here uses, km^-1."""
        return self.extinction_per_km * (1.0 - self.single_scattering_albedo * self.forward_fraction)


def shell_of(haze: DustHaze, radius_km: float, forward_fraction: float = 0.0) -> Shell:
    """The :class:`Shell` of ``haze`` over a sphere of ``radius_km`` (the layers' exact optical depths), with the
    delta scaling's forward-peak fraction ``forward_fraction`` (0: none)."""
    haze.check()
    return Shell(
        float(radius_km),
        layer_boundaries_km(haze),
        layer_extinction_per_km(haze),
        float(haze.single_scattering_albedo),
        float(haze.asymmetry),
        float(forward_fraction),
    )


def henyey_greenstein(cos_theta, g: float):
    """Henyey-Greenstein phase function ``(1 - g^2) / (1 + g^2 - 2 g cos theta)^1.5``, normalised to 4 pi over the
    sphere (divide by 4 pi for sr^-1); ``theta`` the scattering angle (0: forward), ``g > 0`` forward scattering
    (Henyey and Greenstein 1941, ApJ 93, 70; Mitsuba's ``hg`` with the same ``g``)."""
    c = np.asarray(cos_theta, dtype=float)
    den = 1.0 + g * g - 2.0 * g * c
    return (1.0 - g * g) / (den * np.sqrt(den))


def truncated_scattering(shell: Shell) -> tuple[float, float]:
    """The diffuse source of the delta-scaled medium: the factor ``1 - f`` on the scattering coefficient and the
    asymmetry ``g' = (g - f) / (1 - f)`` of the phase function left when the forward peak ``f`` is taken out
    (Joseph, Wiscombe and Weinman 1976, J. Atmos. Sci. 33, 2452; ``g' = g / (1 + g)`` for ``f = g^2``)."""
    f, g = shell.forward_fraction, shell.asymmetry
    return 1.0 - f, (g - f) / (1.0 - f)


def extinction_at_height(shell: Shell, h_km):
    """Extinction (km^-1) at height ``h_km``: the layer's, 0 below the ground and above the top."""
    h = np.asarray(h_km, dtype=float)
    k = np.searchsorted(shell.boundaries_km, h, side="right") - 1
    inside = (h >= 0.0) & (h < shell.top_km)
    return np.where(inside, shell.extinction_per_km[np.clip(k, 0, len(shell.extinction_per_km) - 1)], 0.0)


def chord_in_sphere_km(r_km, mu, sphere_km):
    """Length (km) of the half-line from a point at radius ``r_km``, leaving at cosine ``mu`` to the radial
    direction, that lies inside the sphere of radius ``sphere_km``."""
    r, mu = np.asarray(r_km, dtype=float), np.asarray(mu, dtype=float)
    b = r * mu
    disc = b * b - (r * r - sphere_km * sphere_km)
    root = np.sqrt(np.maximum(disc, 0.0))
    return np.where(disc > 0.0, np.maximum(-b + root, 0.0) - np.maximum(-b - root, 0.0), 0.0)


def hits_ground(shell: Shell, h_km, mu):
    """Whether the half-line from height ``h_km`` at cosine ``mu`` meets the sphere (the planet's shadow)."""
    r = shell.radius_km + np.maximum(np.asarray(h_km, dtype=float), 0.0)
    mu = np.asarray(mu, dtype=float)
    return (mu < 0.0) & (r * r * (1.0 - mu * mu) < shell.radius_km**2)


def optical_depth_to_space(shell: Shell, h_km, mu):
    """(Delta-scaled) optical depth from height ``h_km`` along the direction of cosine ``mu`` to space, exact for the
    layered spherical shells (with :attr:`Shell.attenuation_per_km`):
    ``sum_k sigma_k (chord(r_k) - chord(r_{k-1}))`` with ``chord(r)`` the length of the path inside
    the sphere of radius ``r`` (:func:`chord_in_sphere_km`); ``inf`` where the path meets the planet."""
    h = np.maximum(np.asarray(h_km, dtype=float), 0.0)
    mu = np.asarray(mu, dtype=float)
    r = shell.radius_km + h
    tau = np.zeros(np.broadcast(h, mu).shape)
    inner = chord_in_sphere_km(r, mu, shell.radius_km)
    for k, sigma in enumerate(shell.attenuation_per_km):
        outer = chord_in_sphere_km(r, mu, shell.radius_km + shell.boundaries_km[k + 1])
        tau = tau + sigma * (outer - inner)
        inner = outer
    return np.where(hits_ground(shell, h, mu), np.inf, tau)


@dataclass(frozen=True)
class Table2D:
    """Values on a regular grid of height (km, ``(n_h,)``) and cosine (``(n_mu,)``), ``values`` ``(n_h, n_mu)``,
    read with bilinear interpolation (:meth:`__call__`; clamped at the edges)."""

    h_km: np.ndarray
    mu: np.ndarray
    values: np.ndarray

    def __call__(self, h_km, mu):
        return bilinear(self, h_km, mu)


def bilinear(table: Table2D, h_km, mu):
    """Bilinear interpolation in ``table`` (the scheme the kernel repeats in Dr.Jit), clamped to the grid."""
    return _bilinear_at(table.values, _grid_cell(table.h_km, h_km), _grid_cell(table.mu, mu))


def _grid_cell(grid: np.ndarray, x):
    """The cell ``i`` (in ``0 .. n - 2``) and the fraction ``a`` within it of ``x`` on the regular ``grid``, clamped
    to the grid: the look-up of :func:`bilinear` and :class:`DiffuseTable`, split out so that an axis shared by many
    look-ups (the height of a point, against every Sun) is located once."""
    n = len(grid)
    scale = (n - 1) / (grid[-1] - grid[0])
    x = np.asarray(x, dtype=float)
    f = np.multiply(x, scale, out=np.empty_like(x))  # an array even for a scalar, worked on in place
    f -= grid[0] * scale
    np.clip(f, 0, n - 1, out=f)
    i = f.astype(np.intp)
    np.minimum(i, n - 2, out=i)
    f -= i
    return i, f


def _bilinear_at(values: np.ndarray, cell_h, cell_mu):
    """:func:`bilinear` of ``values`` ``(n_h, n_mu)`` at the cells :func:`_grid_cell` found (any broadcastable
    shapes; in place on temporaries, the build's hot loop)."""
    (i0, a), (j0, b) = cell_h, cell_mu
    nm = values.shape[1]
    v = np.ascontiguousarray(values).ravel()
    k = j0 + i0 * nm
    low, high = v.take(k), v[nm:].take(k)
    part = v[1:].take(k)
    part -= low
    part *= b
    low += part
    part = v[nm + 1 :].take(k)
    part -= high
    part *= b
    high += part
    high -= low
    high *= a
    low += high
    return low


def transmittance_table(shell: Shell, n_h: int = 241, n_mu: int = 1201) -> Table2D:
    """``exp(-tau)`` of :func:`optical_depth_to_space` on ``h`` in [0, top] and ``mu`` in [:data:`MU_MIN`, 1]
    (0 where the planet blocks the path). The default grid (0.25 km by 0.001) interpolates it to 2e-3 almost
    everywhere (0.02 where a path's tangent point grazes a layer boundary, the chord's square-root kink)."""
    h = np.linspace(0.0, shell.top_km, n_h)
    mu = np.linspace(MU_MIN, 1.0, n_mu)
    return Table2D(h, mu, np.exp(-optical_depth_to_space(shell, h[:, None], mu[None, :])))


def _directions(n_mu: int, n_phi: int, upper_only: bool = False, full_circle: bool = False):
    """Quadrature over directions: Gauss-Legendre in the cosine to the vertical (the whole sphere, or the upper
    hemisphere), midpoints in azimuth over [0, pi] (fields symmetric about the Sun's vertical plane) or, with
    ``full_circle``, over [0, 2 pi]; returns the unit vectors ``(M, 3)`` (vertical +z, Sun in the x-z plane) and
    weights summing to 4 pi (2 pi)."""
    x, w = np.polynomial.legendre.leggauss(n_mu)
    if upper_only:
        x, w = 0.5 * (x + 1.0), 0.5 * w
    span = 2.0 * np.pi if full_circle else np.pi
    phi = (np.arange(n_phi) + 0.5) * span / n_phi
    c = np.repeat(x, n_phi)
    sn = np.sqrt(np.maximum(1.0 - c * c, 0.0))
    p = np.tile(phi, n_mu)
    dirs = np.stack([sn * np.cos(p), sn * np.sin(p), c], axis=1)
    return dirs, np.repeat(w, n_phi) * (2.0 * np.pi / n_phi)


def _march(shell: Shell, h_km: float, dirs: np.ndarray, n_steps: int):
    """Midpoints along each direction from height ``h_km`` to the ground or the top: positions relative to the
    sphere's centre ``(M, S, 3)`` (the start on +z), step lengths ``(M,)``, the ground-hit mask ``(M,)`` and the
    ground point ``(M, 3)``."""
    r0 = shell.radius_km + h_km
    outer = shell.radius_km + shell.top_km
    mu = dirs[:, 2]
    b = r0 * mu
    ground = hits_ground(shell, h_km, mu)
    disc_g = np.maximum(b * b - (r0 * r0 - shell.radius_km**2), 0.0)
    t_ground = -b - np.sqrt(disc_g)
    t_top = -b + np.sqrt(np.maximum(b * b - (r0 * r0 - outer * outer), 0.0))
    t_end = np.where(ground, t_ground, t_top)
    dt = t_end / n_steps
    t = (np.arange(n_steps) + 0.5)[None, :] * dt[:, None]
    start = np.array([0.0, 0.0, r0])
    pts = start + t[..., None] * dirs[:, None, :]
    return pts, dt, ground, start + t_end[:, None] * dirs


@dataclass(frozen=True)
class HazeTables:
    """What the estimator evaluates: the shell, its transmittance ``T(h, mu)``, the multiple-scattering term
    ``Psi(h, mu_s, mu_v, phi)`` (sr^-1, :class:`DiffuseTable`) and the sky irradiance on the ground ``E_sky(mu0)``
    (per unit solar irradiance) on ``sky_mu``, both 0 for a Sun cosine below :data:`MU_MIN` (the night side);
    ``ground_albedo`` is the Lambert albedo the multiple-scattering term assumed for the ground."""

    shell: Shell
    transmittance: Table2D
    multiple: DiffuseTable
    sky_mu: np.ndarray
    sky_irradiance: np.ndarray
    ground_albedo: float

    def sky(self, mu0):
        """``E_sky(mu0)`` by linear interpolation (clamped above, 0 below :data:`MU_MIN`)."""
        return _sky_at(self.sky_mu, self.sky_irradiance, mu0)


def _sky_at(mu0_grid: np.ndarray, e_sky: np.ndarray, mu0):
    """Linear interpolation of ``E_sky`` on ``mu0_grid``, 0 below its first cosine: deeper in the night than
    :data:`MU_MIN` no twilight light is kept (clamping would light the whole night side with its value there)."""
    mu0 = np.asarray(mu0, float)
    return np.where(mu0 >= mu0_grid[0], np.interp(mu0, mu0_grid, e_sky), 0.0)


@dataclass(frozen=True)
class DiffuseTable:
    """The diffuse source ``Psi(h, mu_s, mu_v, phi)`` (sr^-1) on a regular grid: height (km, ``(n_h,)``), the Sun's
    cosine to the vertical (``(n_s,)``), the cosine of the direction the scattered light leaves in (towards the
    camera, ``(n_v,)`` on [-1, 1]) and the azimuth between that direction and the Sun about the vertical
    (``(n_phi,)`` on [0, pi]); ``values`` ``(n_h, n_s, n_v, n_phi)``, read multilinearly (:meth:`__call__`,
    clamped at the edges, but 0 for a Sun cosine below the first, :data:`MU_MIN`; the kernel repeats the scheme)."""

    h_km: np.ndarray
    mu_s: np.ndarray
    mu_v: np.ndarray
    phi_rad: np.ndarray
    values: np.ndarray

    def __call__(self, h_km, mu_s, mu_v, cos_phi):
        axes = (self.h_km, self.mu_s, self.mu_v, self.phi_rad)
        coords = (h_km, mu_s, mu_v, np.arccos(np.clip(cos_phi, -1.0, 1.0)))
        return self.at([_grid_cell(grid, x) for grid, x in zip(axes, coords)], mu_s)

    def at(self, cells, mu_s):
        """The look-up of :meth:`__call__` at the cells :func:`_grid_cell` found on each of the four axes (an axis
        shared by many look-ups is located once), 0 where ``mu_s`` is below the first Sun cosine."""
        v = np.ascontiguousarray(self.values).ravel()
        strides = np.cumprod((1,) + self.values.shape[:0:-1])[::-1]
        base = sum(i * int(st) for (i, _), st in zip(cells, strides))
        weights = [(1.0 - a, a) for _, a in cells]
        out = 0.0
        for corner in range(16):
            bits = [(corner >> k) & 1 for k in range(4)]
            w = 1.0
            for b, pair in zip(bits, weights):
                w = w * pair[b]
            out = out + w * v.take(base + int(sum(b * int(st) for b, st in zip(bits, strides))))
        # Deeper in the night than the grid's first Sun cosine (MU_MIN): no diffuse source, not its edge value.
        return np.where(np.asarray(mu_s, float) >= self.mu_s[0], out, 0.0)


def view_azimuth_cosine(mu_s, mu_v, cos_sv):
    """Cosine of the azimuth between the Sun and the view direction about the local vertical, from their cosines to
    the vertical and to each other (1 where either is vertical)."""
    den = np.sqrt(np.maximum((1.0 - np.square(mu_s)) * (1.0 - np.square(mu_v)), 0.0))
    return np.where(den > 1e-6, np.clip((cos_sv - mu_s * mu_v) / np.maximum(den, 1e-6), -1.0, 1.0), 1.0)


def forward_lobe_weights(shell: Shell, views: np.ndarray, quad: np.ndarray, wdir: np.ndarray) -> np.ndarray:
    """Quadrature weights ``(V, M)`` of the forward lobe that the delta scaling takes out, ``P - (1 - f) P'``, for
    the light arriving along ``-quad`` (unit ``(M, 3)``, weights ``wdir``) scattered into each of ``views`` (unit
    ``(V, 3)``): the exact HG and the truncated one (:func:`truncated_scattering`), each normalised over the
    quadrature, so that every row sums to ``f`` exactly and a uniform field gets no correction
    (:func:`diffuse_source_table`)."""
    kept, g_diffuse = truncated_scattering(shell)
    cos = -(views @ quad.T)
    full = henyey_greenstein(cos, shell.asymmetry) * wdir[None, :]
    cut = henyey_greenstein(cos, g_diffuse) * wdir[None, :]
    return full / full.sum(axis=1, keepdims=True) - kept * cut / cut.sum(axis=1, keepdims=True)


def diffuse_source_table(
    shell: Shell,
    transmittance: Table2D,
    ground_albedo: float,
    n_h: int = 13,
    n_mu: int = 41,
    n_v: int = 25,
    n_phi: int = 7,
    n_dir_mu: int = 24,
    n_dir_phi: int = 36,
    n_steps: int = 40,
    sky_irradiance=None,
    sun_terms: bool = True,
) -> DiffuseTable:
    """``Psi(h, mu_s, mu_v, phi)`` (sr^-1) of the module docstring, with the delta-scaled medium, on ``h`` in
    [0, top], ``mu_s`` in [:data:`MU_MIN`, 1], ``mu_v`` in [-1, 1], ``phi`` in [0, pi]. Per unit solar irradiance,
    with ``T`` the delta-scaled transmittance and ``L_1(x, w)`` the once-scattered light reaching ``x`` from the
    direction ``w`` (the Sun's light scattered by the truncated phase function ``P'`` along that path, and the
    Lambert ground of ``ground_albedo`` lit by the attenuated Sun, and by ``sky_irradiance(mu0)`` if given, where
    the path meets it),

    ``L_1(x, w) = int omega' sigma T(x, y) T(y, s) P'(s . w) / (4 pi) dt + T(x, g) (A / pi) E_g``,

    and ``L_m(x, w) = int omega' sigma T(x, y) J(y) dt`` the light of the higher orders arriving along ``w``, from
    the mean source of the second and higher orders at each point, ``J(y) = L_2(y) / (1 - f_ms(y))`` (Hillaire's
    geometric series of isotropic scatterings, 2020, Computer Graphics Forum 39(4), 13-22, eqs. 6-10, evaluated at
    ``y`` and carried to ``x`` by the formal solution, instead of Hillaire's value at ``x``):

    ``Psi(x, v) = (1 / 4 pi) int P'(-w . v) L(x, w) dw + C(x, v)``,  ``L = L_1 + L_m``,
    ``L_2 = (1 / 4 pi) int L_1 dw``, ``f_ms = (1 / 4 pi) int dw int omega' sigma T(x, y) dt``,

    ``omega' = omega (1 - f)``, ``P'`` HG with ``g'`` (:func:`truncated_scattering`). ``C`` is the forward lobe's
    correction: the delta scaling keeps the fraction ``f`` of the light scattered at ``x`` in its own beam, which
    is exact only where the field is the same over the phase function's forward lobe (20-30 deg wide for
    ``g = 0.65``). Near the limb it is not: a ray that grazes the haze carries the bright light of its long path
    (the horizon's peak of ``L``), its neighbours above see space and those below the planet, so the lobe gathers
    less than the ray keeps at the tangent point and more above it. ``C`` puts the true lobe back in place of the
    delta (an intensity correction of the second and higher orders in the spirit of Nakajima and Tanaka's IMS,
    1988, JQSRT 40, 51-69):

    ``C(x, v) = [ (1 / 4 pi) int (P - (1 - f) P')(-w . v) L*(x, w) dw - f L*(x, -v) ] / (1 - f)``,

    with ``P`` the exact HG and ``L*`` the field with its single scattering by ``omega P`` (the TMS form of the
    light the ray actually carries, Nakajima and Tanaka 1988) rather than ``omega' P'``; ``C`` is 0 for a field
    that is smooth over the lobe, and ``L*(x, -v)`` is marched along every view's own backward direction (the
    light travelling with the camera's ray). Against the Monte-Carlo reference
    (:mod:`marsopnav.scenes.haze_monte_carlo`, ``bench/haze.py``'s limb view, eight layers, tau 0.3) the
    delta-scaled source without ``C`` and with Hillaire's local series made the haze 15-19 % too bright at the
    limb and 13-21 % too dark 35-60 km above it; ``C`` and ``L_m`` bring both within about 4 %. Treating the
    second order as isotropic (as Hillaire does) made the haze over a dark ground 8-10 % too bright and the light
    reflected by the ground through it 7-26 % too dark. Directions ``w``: Gauss-Legendre in the cosine times
    midpoints in azimuth over the whole circle (the lobe's weights normalised per view, so that a uniform field
    gets ``C = 0`` exactly); ``n_steps`` midpoints along each. The default grid: the limb profile moved by up to
    4 points from 17 view cosines and 16 x 24 directions to 25 and 24 x 36 (under-resolved), and by under 2.2
    points from there to 33 and 32 x 48; heights (13 to 25) and steps (40 to 80) moved it by under 0.5.

    ``sun_terms = False`` leaves the Sun out (no single scattering, no direct Sun on the ground): the table of the
    ground lit by ``sky_irradiance`` alone, the part of ``Psi`` linear in the sky's light (:func:`haze_tables`).
    """
    omega = shell.single_scattering_albedo
    f = shell.forward_fraction
    scaled = 1.0 - omega * f
    kept, g_diffuse = truncated_scattering(shell)
    quad, wdir = _directions(n_dir_mu, n_dir_phi, full_circle=True)
    hs = np.linspace(0.0, shell.top_km, n_h)
    mus = np.linspace(MU_MIN, 1.0, n_mu)
    mu_v = np.linspace(-1.0, 1.0, n_v)
    phi = np.linspace(0.0, np.pi, n_phi)
    sv = np.sqrt(1.0 - mu_v**2)
    views = np.stack(
        [(sv[:, None] * np.cos(phi)).ravel(), (sv[:, None] * np.sin(phi)).ravel(), np.repeat(mu_v, n_phi)], axis=1
    )
    # Scattering from the light arriving along -w into v, the 4 pi-normalised truncated phase function, with the
    # quadrature weights: (V, M).
    to_view = henyey_greenstein(-(views @ quad.T), g_diffuse) * wdir[None, :] / (4 * np.pi)
    suns = np.stack([np.sqrt(np.maximum(1.0 - mus**2, 0.0)), np.zeros(n_mu), mus], axis=1)
    n_quad = len(quad)
    lobe = f > 0.0
    # The field about a point under a Sun in the x-z plane is symmetric about that plane: the quadrature direction at
    # azimuth phi (the midpoint k of its row) sees what its mirror at 2 pi - phi (k' = n - 1 - k) sees, so one of
    # each pair is marched, and `spread` gives every quadrature direction its marched twin.
    k = np.tile(np.arange(n_dir_phi), n_dir_mu)
    twin = np.repeat(np.arange(n_dir_mu), n_dir_phi) * n_dir_phi + np.minimum(k, n_dir_phi - 1 - k)
    marched = np.unique(twin)
    spread = np.searchsorted(marched, twin)
    # The marched directions: the quadrature's, then (for the lobe's correction) each view's backward direction.
    dirs = np.concatenate([quad[marched], -views], axis=0) if lobe else quad[marched]
    spread = np.concatenate([spread, len(marched) + np.arange(len(views))]) if lobe else spread
    l_1 = np.zeros((n_h, n_mu, len(dirs)))
    tms = np.zeros_like(l_1)  # omega P - omega' P' single scattering: L* - L
    f_ms = np.zeros(n_h)
    cos_sun = suns @ dirs.T  # (J, M): every Sun against every marched direction
    hg_cut = henyey_greenstein(cos_sun, g_diffuse)
    hg_full = henyey_greenstein(cos_sun, shell.asymmetry) if lobe else None
    paths = []
    for i, h in enumerate(hs):
        pts, dt, ground, gpt = _march(shell, h, dirs, n_steps)
        r = np.linalg.norm(pts, axis=-1)
        hy = r - shell.radius_km
        step_tau = extinction_at_height(shell, hy) * dt[:, None]
        tau_mid = np.cumsum(step_tau, axis=1) - 0.5 * step_tau
        weight = omega * kept * step_tau * np.exp(-scaled * tau_mid)  # omega' sigma T(x, y) dt
        paths.append((pts, r, hy, weight))
        t_xg = np.exp(-scaled * np.sum(step_tau, axis=1))
        f_ms[i] = np.sum(wdir * np.sum(weight[spread[:n_quad]], axis=1)) / (4 * np.pi)
        mu0g = (suns @ gpt.T) / np.linalg.norm(gpt, axis=-1)  # (J, M): the Sun's cosine where each path lands
        e_ground = np.zeros(mu0g.shape) if sky_irradiance is None else sky_irradiance(mu0g)
        if sun_terms:
            cell_h = _grid_cell(transmittance.h_km, hy)
            column = np.empty((n_mu, len(dirs)))
            for j, sun in enumerate(suns):  # one Sun at a time: (M, S) arrays that stay in the processor's cache
                sunlit = _bilinear_at(transmittance.values, cell_h, _grid_cell(transmittance.mu, (pts @ sun) / r))
                column[j] = np.sum(weight * sunlit, axis=-1)
            l_1[i] = column * hg_cut / (4 * np.pi)
            if lobe:
                tms[i] = column / kept * hg_full / (4 * np.pi) - l_1[i]
            e_ground = e_ground + np.maximum(mu0g, 0.0) * transmittance(0.0, mu0g)
        l_1[i] += np.where(ground, t_xg * ground_albedo / np.pi * e_ground, 0.0)
    # The orders past the second, carried along every direction from their mean source at each point.
    l_2 = np.sum(l_1[..., spread[:n_quad]] * wdir, axis=-1) / (4 * np.pi)
    source = l_2 / (1.0 - f_ms)[:, None]
    for i, (pts, r, hy, weight) in enumerate(paths):
        # The source at each point's height first (the same for every Sun), then along the Sun's cosine.
        (ih, ah), n_pts = _grid_cell(hs, hy), hy.size
        at_height = ((1.0 - ah)[..., None] * source[ih] + ah[..., None] * source[ih + 1]).ravel()  # (M S n_mu,)
        first = np.arange(n_pts).reshape(hy.shape) * n_mu
        for j, sun in enumerate(suns):
            ms = (pts @ sun) / r
            k, b = _grid_cell(mus, ms)
            k += first
            mean, upper = at_height.take(k), at_height[1:].take(k)
            upper -= mean
            upper *= b
            mean += upper
            mean *= weight
            mean[ms < MU_MIN] = 0.0  # deeper in the night than the grid: no source
            l_1[i, j] += np.sum(mean, axis=-1)
    l_1, tms = l_1[..., spread], tms[..., spread]
    out = l_1[..., :n_quad] @ to_view.T
    if lobe:
        rows = forward_lobe_weights(shell, views, quad, wdir)
        l_star = l_1 + tms
        out = out + (l_star[..., :n_quad] @ rows.T - f * l_star[..., n_quad:]) / (1.0 - f)
    return DiffuseTable(hs, mus, mu_v, phi, out.reshape(n_h, n_mu, n_v, n_phi))


def sky_irradiance_table(
    shell: Shell,
    transmittance: Table2D,
    multiple: DiffuseTable,
    n_mu0: int = 61,
    n_dir_mu: int = 20,
    n_dir_phi: int = 36,
    n_steps: int = 48,
) -> tuple[np.ndarray, np.ndarray]:
    """Diffuse irradiance on the ground per unit solar irradiance, ``E_sky(mu0) = int_{2 pi} L_sky(w) mu dw``, with
    ``L_sky(w) = int omega sigma T(x, y) (1 - f) [T_s(y) P'(s . w) / (4 pi) + Psi(y)] dt`` along the upward
    direction ``w`` (the diffuse light: truncated phase function ``P'``, :func:`truncated_scattering`);
    ``mu0`` in [:data:`MU_MIN`, 1] (below 0: twilight, the Sun under the horizon). Returns ``(mu0, E_sky)``."""
    sky = _SkyOperator(shell, transmittance, multiple, n_mu0, n_dir_mu, n_dir_phi, n_steps)
    return sky.mu0, sky(multiple)


class _SkyOperator:
    """:func:`sky_irradiance_table` as ``E_sky = E_sun + K psi``: ``E_sun`` the Sun's light scattered once towards
    the ground, ``K`` ``(n_mu0, n_h n_s n_v n_phi)`` the quadrature's weights on the values ``psi`` of a diffuse
    source on ``grid``'s axes (the integral is linear in them), so that the tables' two skies (before and after the
    ground-sky step, :func:`build_haze_tables`) cost one pass over the quadrature."""

    def __init__(self, shell, transmittance, grid: DiffuseTable, n_mu0, n_dir_mu, n_dir_phi, n_steps):
        omega = shell.single_scattering_albedo
        dirs, wdir = _directions(n_dir_mu, n_dir_phi, upper_only=True)
        pts, dt, _, _ = _march(shell, 0.0, dirs, n_steps)
        r = np.linalg.norm(pts, axis=-1)
        hy = r - shell.radius_km
        step_tau = extinction_at_height(shell, hy) * dt[:, None]
        scaled = 1.0 - omega * shell.forward_fraction
        kept, g_diffuse = truncated_scattering(shell)
        t_xy = np.exp(-scaled * (np.cumsum(step_tau, axis=1) - 0.5 * step_tau))
        # Each point's weight in E_sky: omega sigma T(x, y) dt along w, times w's quadrature weight and cosine.
        along = omega * step_tau * t_xy * (wdir * dirs[:, 2])[:, None]
        self.mu0 = np.linspace(MU_MIN, 1.0, n_mu0)
        suns = np.stack([np.sqrt(np.maximum(1.0 - self.mu0**2, 0.0)), np.zeros(n_mu0), self.mu0], axis=1)
        # What does not depend on the Sun, located once: the height and, for the light scattered at y towards the
        # ground (leaving along -w), the cosine of that direction.
        mv = -np.sum(pts * dirs[:, None, :], axis=-1) / r
        cell_t = _grid_cell(transmittance.h_km, hy)
        cell_h, cell_v = _grid_cell(grid.h_km, hy), _grid_cell(grid.mu_v, mv)
        shape = grid.values.shape
        strides = np.cumprod((1,) + shape[:0:-1])[::-1]
        self.shape = shape
        self.e_sun = np.zeros(n_mu0)
        self.k = np.zeros((n_mu0, int(np.prod(shape))))
        for j, sun in enumerate(suns):  # one Sun at a time: (M, S) arrays that stay in the processor's cache
            ms = (pts @ sun) / r
            cos_sw = (dirs @ sun)[:, None]
            sunlit = _bilinear_at(transmittance.values, cell_t, _grid_cell(transmittance.mu, ms))
            self.e_sun[j] = np.sum(along * sunlit * (kept * henyey_greenstein(cos_sw, g_diffuse) / (4 * np.pi)))
            # The diffuse source's multilinear weights (DiffuseTable.at), 0 deeper in the night than its grid.
            cos_phi = view_azimuth_cosine(ms, mv, -cos_sw)
            cell_p = _grid_cell(grid.phi_rad, np.arccos(np.clip(cos_phi, -1.0, 1.0)))
            cells = [cell_h, _grid_cell(grid.mu_s, ms), cell_v, cell_p]
            base = sum(i * int(st) for (i, _), st in zip(cells, strides))
            scale = np.where(ms >= grid.mu_s[0], kept * along, 0.0)
            index, weight = [], []
            for corner in range(16):
                bits = [(corner >> b) & 1 for b in range(4)]
                w = scale
                for bit, (_, a) in zip(bits, cells):
                    w = w * (a if bit else 1.0 - a)
                index.append(base + int(sum(bit * int(st) for bit, st in zip(bits, strides))))
                weight.append(w)
            self.k[j] = np.bincount(np.ravel(index), np.ravel(weight), minlength=self.k.shape[1])

    def __call__(self, multiple: DiffuseTable) -> np.ndarray:
        if multiple.values.shape != self.shape:
            raise ValueError(f"diffuse table of shape {multiple.values.shape}: the sky was set up for {self.shape}")
        return self.e_sun + self.k @ multiple.values.ravel()


def band_ground_albedo(law, albedo_v: float, shape_on_grid, response_on_grid, n_nodes: int = 9) -> float:
    """The Lambert albedo the diffuse terms give the ground: the law's Bond albedo
    (:func:`marsopnav.scenes.phase_curve.bond_albedo`) averaged over the band, weighted by the solar spectrum times
    the camera's summed responses (``(N,)`` or ``(K, N)`` on :data:`marsopnav.scenes.spectra.GRID_NM`), at the albedo
    parameter ``albedo_v`` times its spectral shape. The ground's light in the sky and the haze is linear in this
    albedo, so the band mean is the right single value; Mars' V band holds an 11 % brighter ground than its 545 nm
    node (its red slope: 0.1685 against 0.1517 for the default Hapke law), which the node's albedo missed (about
    1 % of the flux at tau 0.9). The Bond albedo is
    interpolated between ``n_nodes`` albedos spanning the band's."""
    from .phase_curve import bond_albedo
    from .spectra import solar_irradiance_1au

    weight = np.atleast_2d(np.asarray(response_on_grid, dtype=float)).sum(axis=0) * solar_irradiance_1au()
    albedo = np.clip(float(albedo_v) * np.asarray(shape_on_grid, dtype=float), 0.0, 1.0)
    used = weight > 0
    nodes = np.linspace(albedo[used].min(), albedo[used].max(), n_nodes)
    bonds = np.array([bond_albedo(law, float(a)) for a in nodes])
    return round(float(np.sum(weight * np.interp(albedo, nodes, bonds)) / np.sum(weight)), 6)


#: The version of the tables' mathematics: part of the key of the on-disk cache
#: (:mod:`marsopnav.scenes.haze_table_cache`). Bump it with every change that moves the tables' values (a formula, a
#: quadrature, a default of :data:`TABLE_GRIDS`'s functions), so that no cached table of the old maths is read.
TABLES_VERSION = 1

#: The grids :func:`build_haze_tables` builds on, per function (keyword arguments): part of the cache key.
TABLE_GRIDS = {
    "transmittance_table": {"n_h": 241, "n_mu": 1201},
    "diffuse_source_table": {
        "n_h": 13,
        "n_mu": 41,
        "n_v": 25,
        "n_phi": 7,
        "n_dir_mu": 24,
        "n_dir_phi": 36,
        "n_steps": 40,
    },
    "sky_irradiance_table": {"n_mu0": 61, "n_dir_mu": 20, "n_dir_phi": 36, "n_steps": 48},
}


def tables_shell(haze: DustHaze, radius_km: float) -> Shell:
    """The delta-scaled :class:`Shell` the tables of ``haze`` use: ``f = g^2`` (delta-Eddington; module docstring),
    and ``f = 0`` for a backscattering phase function (``g < 0`` has no forward peak to take out, and
    ``g' = g / (1 + g)`` would reach -1 at ``g = -0.5``)."""
    return shell_of(haze, radius_km, max(float(haze.asymmetry), 0.0) ** FORWARD_FRACTION_EXPONENT)


def build_haze_tables(haze: DustHaze, radius_km: float, ground_albedo: float) -> HazeTables:
    """All the tables of ``haze`` over a sphere of ``radius_km`` with a Lambert ground of ``ground_albedo``, on
    :data:`TABLE_GRIDS` (:func:`tables_shell`'s delta scaling). Pure and uncached: :func:`haze_tables` is the
    cached entry point."""
    shell = tables_shell(haze, radius_km)
    trans = transmittance_table(shell, **TABLE_GRIDS["transmittance_table"])
    grid, sky_grid = TABLE_GRIDS["diffuse_source_table"], TABLE_GRIDS["sky_irradiance_table"]
    # The ground in the diffuse source is lit by the Sun and by the sky, whose light depends on that source. Both are
    # linear in the ground's irradiance: a step of the fixed point gives the sky's return of the ground's light,
    # Delta E = A s E (A the ground's albedo, s the sky's spherical albedo from below), and the bounces after it
    # sum as the geometric series of ratio q = A s (the plane-parallel coupling 1 / (1 - A s); Chandrasekhar 1960,
    # section 72).
    # The step's table is the part of the source linear in the ground's sky light alone (no Sun terms: they are
    # ms0's), which costs half a full table.
    ms0 = diffuse_source_table(shell, trans, ground_albedo, **grid)
    sky_of = _SkyOperator(shell, trans, ms0, **sky_grid)  # sky_irradiance_table, set up once for both skies
    mu0, sky0 = sky_of.mu0, sky_of(ms0)
    step = diffuse_source_table(
        shell, trans, ground_albedo, sky_irradiance=lambda m: _sky_at(mu0, sky0, m), sun_terms=False, **grid
    ).values
    ms1 = DiffuseTable(ms0.h_km, ms0.mu_s, ms0.mu_v, ms0.phi_rad, ms0.values + step)
    sky1 = sky_of(ms1)
    up = mu0 >= 0.0
    q = min(float(np.sum((sky1 - sky0)[up]) / max(float(np.sum(sky0[up])), 1e-30)), 0.9)
    rest = q / (1.0 - q)
    sky = sky1 + (sky1 - sky0) * rest
    ms = DiffuseTable(ms0.h_km, ms0.mu_s, ms0.mu_v, ms0.phi_rad, ms1.values + step * rest)
    return HazeTables(shell, trans, ms, mu0, sky, float(ground_albedo))


@functools.lru_cache(maxsize=8)
def haze_tables(haze: DustHaze, radius_km: float, ground_albedo: float) -> HazeTables:
    """:func:`build_haze_tables`, cached in memory and on disk (:mod:`marsopnav.scenes.haze_table_cache`: render
    workers and test processes share one build; a missing, stale or corrupt file is rebuilt). The cache's
    key holds everything the tables depend on (:func:`marsopnav.scenes.haze_table_cache.table_key`), so the
    haze's ``model`` (and any other field that leaves the shell alone) shares one entry."""
    from .haze_table_cache import cached_haze_tables

    return cached_haze_tables(haze, radius_km, ground_albedo)


def ray_segments(shell: Shell, origins_km: np.ndarray, directions: np.ndarray):
    """Entry and exit distances (km) of rays (origins ``(N, 3)`` from the sphere's centre, unit directions) through
    the shell, and whether each ends on the ground (then the exit is the ground hit). Rays that miss the shell get
    an empty segment."""
    o, d = np.asarray(origins_km, float), np.asarray(directions, float)
    b = np.sum(o * d, axis=-1)
    oo = np.sum(o * o, axis=-1)
    outer = shell.radius_km + shell.top_km
    disc_o = b * b - (oo - outer * outer)
    disc_g = b * b - (oo - shell.radius_km**2)
    t_in = np.maximum(-b - np.sqrt(np.maximum(disc_o, 0.0)), 0.0)
    t_out = -b + np.sqrt(np.maximum(disc_o, 0.0))
    ground = (disc_g > 0.0) & (-b - np.sqrt(np.maximum(disc_g, 0.0)) > 0.0)
    t_out = np.where(ground, -b - np.sqrt(np.maximum(disc_g, 0.0)), t_out)
    t_out = np.where(disc_o > 0.0, t_out, t_in)
    return t_in, np.maximum(t_out, t_in), ground


def haze_radiance(
    tables: HazeTables, origins_km, directions, sun, n_nodes: int = 400, exact: bool = False, multiple: bool = True
):
    """The haze's own radiance per unit solar irradiance (sr^-1) along rays (the integral of the module docstring,
    midpoint rule with ``n_nodes`` nodes over each ray's segment in the shell); ``exact`` evaluates the slant
    columns with :func:`optical_depth_to_space` instead of the table; ``multiple = False`` keeps single scattering
    only. ``sun`` is the unit vector towards the Sun. Returns ``(N,)``."""
    o, d = np.atleast_2d(np.asarray(origins_km, float)), np.atleast_2d(np.asarray(directions, float))
    o, d = np.broadcast_arrays(o, d)
    sun = np.asarray(sun, float)
    # Rays in batches of about 32,000 nodes: each ray's sum is the same, the arrays stay in the processor's cache.
    batch = max(1, 32768 // n_nodes)
    parts = [
        _haze_radiance(tables, o[i : i + batch], d[i : i + batch], sun, n_nodes, exact, multiple)
        for i in range(0, len(o), batch)
    ]
    return np.concatenate(parts) if parts else np.zeros(0)  # no rays: no radiances


def _haze_radiance(tables: HazeTables, o, d, sun, n_nodes: int, exact: bool, multiple: bool):
    """:func:`haze_radiance` of one batch of rays."""
    shell = tables.shell
    t_in, t_out, _ = ray_segments(shell, o, d)
    dt = (t_out - t_in) / n_nodes
    t = t_in[:, None] + (np.arange(n_nodes) + 0.5)[None, :] * dt[:, None]
    p = o[:, None, :] + t[..., None] * d[:, None, :]
    r = np.linalg.norm(p, axis=-1)
    h = r - shell.radius_km
    mu_s = (p @ sun) / r
    mu_c = -np.sum(p * d[:, None, :], axis=-1) / r

    def trans(h_km, mu):
        return np.exp(-optical_depth_to_space(shell, h_km, mu)) if exact else tables.transmittance(h_km, mu)

    t_s, t_c = trans(h, mu_s), trans(h, mu_c)
    # A camera inside the shell: only the path between the point and the camera (the kernel's _camera_path).
    r_o = np.linalg.norm(o, axis=1)
    inside = r_o - shell.radius_km < shell.top_km
    if np.any(inside):
        h_o, mu_back = (r_o - shell.radius_km)[:, None], (-np.sum(o * d, axis=1) / r_o)[:, None]
        back_open = ~hits_ground(shell, h_o, mu_back)
        with np.errstate(divide="ignore", invalid="ignore"):
            behind = t_c / np.maximum(trans(h_o, mu_back), 1e-30)
            ahead = trans(h_o, -mu_back) / np.maximum(trans(h, -mu_c), 1e-30)
        t_c = np.where(inside[:, None], np.minimum(np.where(back_open, behind, ahead), 1.0), t_c)
    phase = henyey_greenstein(d @ sun, shell.asymmetry)[:, None] / (4 * np.pi)
    kept, _ = truncated_scattering(shell)
    if multiple:
        cos_phi = view_azimuth_cosine(mu_s, mu_c, -(d @ sun)[:, None])
        source = t_s * phase + kept * tables.multiple(h, mu_s, mu_c, cos_phi)
    else:
        source = t_s * phase
    sig = extinction_at_height(shell, h)
    return np.sum(shell.single_scattering_albedo * sig * t_c * source, axis=1) * dt


_DISK_TERMS: dict = {}


def haze_disk_reflectance(tables: HazeTables, alpha_deg, n_rho: int = 20, n_psi: int = 48, n_nodes: int = 48):
    """The haze's own share of the disk-integrated reflectance ``p Phi(alpha)`` (the light it scatters, over the
    disk and the shell beyond the limb): ``(1 / R^2) int L_haze / E dA`` over the image plane of an observer at
    infinity (the normalisation of :func:`marsopnav.scenes.phase_curve.disk_integrated_reflectance`; ``R`` the
    sphere's radius). Polar coordinates about the disk's centre: Gauss-Legendre in radius on [0, R - 150 km],
    [R - 150 km, R] and [R, R + top] (``n_rho`` nodes each), midpoints in position angle over one side of the
    plane of the Sun and the observer (the other side mirrors it), :func:`haze_radiance` with ``n_nodes`` along each
    ray. Cached per tables and phases. Returns ``(A,)``."""
    alpha = tuple(float(x) for x in np.atleast_1d(alpha_deg))
    key = (id(tables), alpha, n_rho, n_psi, n_nodes)
    cached = _DISK_TERMS.get(key)
    if cached is None or cached[0] is not tables:  # an id can be reused once its tables are freed
        r, top = tables.shell.radius_km, tables.shell.top_km
        x, w = np.polynomial.legendre.leggauss(n_rho)
        rho, w_rho = [], []
        for lo, hi in ((0.0, r - 150.0), (r - 150.0, r), (r, r + top)):
            rho.append(lo + 0.5 * (hi - lo) * (x + 1.0))
            w_rho.append(0.5 * (hi - lo) * w)
        rho, w_rho = np.concatenate(rho), np.concatenate(w_rho)
        psi = (np.arange(n_psi) + 0.5) * np.pi / n_psi
        rr, pp = np.meshgrid(rho, psi, indexing="ij")
        y, z = (rr * np.cos(pp)).ravel(), (rr * np.sin(pp)).ravel()
        origins = np.stack([np.full_like(y, 10.0 * r), y, z], axis=1)
        directions = np.tile([-1.0, 0.0, 0.0], (len(y), 1))
        area = (w_rho[:, None] * rho[:, None] * np.full(n_psi, 2.0 * np.pi / n_psi)).ravel()
        out = []
        for a in np.radians(alpha):
            sun = np.array([math.cos(a), math.sin(a), 0.0])
            out.append(float(np.sum(haze_radiance(tables, origins, directions, sun, n_nodes=n_nodes) * area) / r**2))
        if len(_DISK_TERMS) > 256:
            _DISK_TERMS.clear()
        _DISK_TERMS[key] = (tables, np.array(out))
    return _DISK_TERMS[key][1]
