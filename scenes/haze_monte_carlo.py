"""An independent reference for the haze: a backward Monte-Carlo path tracer in NumPy, in double precision.

It solves the same problem as Mitsuba's volumetric path tracer (``scene.atmosphere.model = "volumetric"``) and
the estimator of :mod:`marsopnav.scenes.haze_single_scatter` approximates: the layered spherical shell of
:mod:`marsopnav.scenes.atmosphere` (homogeneous layers of the exact optical depth, HG phase function of
asymmetry ``g``, single-scattering albedo ``omega``) over a sphere whose surface reflects with a photometric law
(:mod:`marsopnav.scenes.photometry`), lit by a distant Sun of unit irradiance. Unlike Mitsuba's float32 renderer
it restarts no ray off a surface (no ray offsets: the layers' boundaries are crossed analytically), so it is the
reference where the path tracer's offsets bias grazing rays.

Estimator (the standard one of volumetric path tracing; Pharr, Jakob and Humphreys, *Physically Based Rendering*,
4th ed., ch. 14): from the camera, each ray's free path is drawn exactly from ``sigma(t) exp(-tau(t))`` (the
optical depth along the ray through the layered spheres in closed form, :func:`free_flight`); at a scattering
point the Sun is sampled (next-event estimation: ``omega P(s . d) / (4 pi) T_sun``, ``T_sun`` the exact slant
transmittance summed over the same layer crossings, :func:`optical_depth_along`, not the estimator's columns) and
a new direction drawn from HG (weight ``omega``); at the ground the Sun is sampled (``f mu0 T_sun``) and a new
direction drawn cosine-weighted (weight ``pi f``); Russian roulette past :data:`ROULETTE_AFTER` events keeps it
unbiased. Each contribution is tallied by its path's numbers of volume and surface events (:class:`Tally`), so
that the orders of scattering can be compared one by one (the path tracer's ``max_depth`` ``k`` keeps ``k - 1`` events).

Units: km; radiance per unit solar irradiance (sr^-1). Frames: the sphere's centre at the origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .haze_single_scatter import Shell, henyey_greenstein

#: Events (scatterings and reflections) after which Russian roulette starts.
ROULETTE_AFTER = 4
#: Largest number of events tallied separately per kind (volume, surface); more fall into the last bin.
MAX_TALLIED = 4


@dataclass
class Tally:
    """Mean radiance per ray split by the path's events: ``by_order[nv, ns]`` (``nv`` volume scatterings, ``ns``
    surface reflections, each capped at :data:`MAX_TALLIED`) and ``radiance`` ``(N,)`` per ray (all orders)."""

    radiance: np.ndarray
    by_order: np.ndarray

    def total(self) -> float:
        return float(self.radiance.mean())


def _radii_km(shell: Shell) -> np.ndarray:
    return shell.radius_km + np.asarray(shell.boundaries_km, dtype=float)


def ground_distance_km(shell: Shell, o: np.ndarray, d: np.ndarray, eps_km: float = 1e-7) -> np.ndarray:
    """Distance along unit ``d`` from ``o`` ``(N, 3)`` to the sphere (the ground), ``inf`` where it misses (a ray
    leaving the ground, ``t <= eps_km``, misses)."""
    b = np.sum(o * d, axis=1)
    disc = b * b - (np.sum(o * o, axis=1) - shell.radius_km**2)
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    return np.where((disc > 0.0) & (t > eps_km), t, np.inf)


def _pieces(shell: Shell, o: np.ndarray, d: np.ndarray):
    """The ray from ``o`` ``(N, 3)`` along unit ``d`` cut at its crossings with every layer boundary (in closed
    form) and at the ground: the pieces' starts and ends ``(N, P)`` (km, sorted; past the ground of zero length),
    each piece's extinction from its midpoint's layer (km^-1, true extinction), and the ground distance ``(N,)``."""
    radii = _radii_km(shell)[1:]
    t_ground = ground_distance_km(shell, o, d)
    b = np.sum(o * d, axis=1)[:, None]
    disc = b * b - (np.sum(o * o, axis=1)[:, None] - radii[None, :] ** 2)
    root = np.sqrt(np.maximum(disc, 0.0))
    ends = np.concatenate([-b - root, -b + root], axis=1)
    ends = np.where(np.concatenate([disc > 0.0, disc > 0.0], axis=1), ends, 0.0)
    ends = np.clip(ends, 0.0, t_ground[:, None])
    ends = np.sort(np.concatenate([np.zeros((len(o), 1)), ends], axis=1), axis=1)
    lo, hi = ends[:, :-1], ends[:, 1:]
    mid = 0.5 * (lo + hi)
    r_mid = np.linalg.norm(o[:, None, :] + mid[..., None] * d[:, None, :], axis=-1)
    h_mid = r_mid - shell.radius_km
    k = np.clip(np.searchsorted(shell.boundaries_km, h_mid, side="right") - 1, 0, len(shell.extinction_per_km) - 1)
    sigma = np.where((h_mid >= 0.0) & (h_mid < shell.top_km), shell.extinction_per_km[k], 0.0)
    return lo, hi, sigma, t_ground


def free_flight(shell: Shell, o: np.ndarray, d: np.ndarray, tau_target: np.ndarray):
    """Distance along unit ``d`` from ``o`` ``(N, 3)`` at which the optical depth (true extinction, no delta
    scaling) reaches ``tau_target`` ``(N,)``, exactly through the layered spheres (:func:`_pieces`). Returns
    ``(t_km, t_ground_km)``: ``t`` is ``inf`` where the ray reaches the ground (at ``t_ground``, ``inf`` if none)
    or space first."""
    lo, hi, sigma, t_ground = _pieces(shell, o, d)
    piece_tau = sigma * (hi - lo)
    cum = np.cumsum(piece_tau, axis=1)
    j = np.argmax(cum >= tau_target[:, None], axis=1)
    reached = cum[np.arange(len(o)), j] >= tau_target
    before = np.where(j > 0, cum[np.arange(len(o)), np.maximum(j - 1, 0)], 0.0)
    s = sigma[np.arange(len(o)), j]
    t = lo[np.arange(len(o)), j] + (tau_target - before) / np.where(s > 0, s, 1.0)
    return np.where(reached & (s > 0), t, np.inf), t_ground


def sample_henyey_greenstein(d: np.ndarray, g: float, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Unit directions ``(N, 3)`` whose cosine to ``d`` follows HG of asymmetry ``g`` (inverse CDF)."""
    if abs(g) < 1e-4:
        cos_t = 1.0 - 2.0 * u1
    else:
        sq = (1.0 - g * g) / (1.0 - g + 2.0 * g * u1)
        cos_t = np.clip((1.0 + g * g - sq * sq) / (2.0 * g), -1.0, 1.0)
    return _around(d, cos_t, 2.0 * np.pi * u2)


def _around(axis: np.ndarray, cos_t: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Unit vectors at angle ``acos(cos_t)`` from ``axis`` ``(N, 3)``, azimuth ``phi`` (Duff et al. 2017 basis)."""
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    sign = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    t1 = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=1)
    t2 = np.stack([b, sign + y * y * a, -y], axis=1)
    sin_t = np.sqrt(np.maximum(1.0 - cos_t * cos_t, 0.0))
    return (sin_t * np.cos(phi))[:, None] * t1 + (sin_t * np.sin(phi))[:, None] * t2 + cos_t[:, None] * axis


def optical_depth_along(shell: Shell, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Optical depth (true extinction) from ``o`` ``(N, 3)`` along unit ``d`` to space, the sum of the free-flight
    pieces (:func:`_pieces`, independent of the estimator's chord differences); ``inf`` where the ray meets the
    ground (a ray leaving the ground does not)."""
    lo, hi, sigma, t_ground = _pieces(shell, o, d)
    return np.where(np.isfinite(t_ground), np.inf, np.sum(sigma * (hi - lo), axis=1))


def sun_transmittance(shell: Shell, p: np.ndarray, sun: np.ndarray) -> np.ndarray:
    """Exact transmittance from points ``p`` ``(N, 3)`` towards the Sun (0 in the planet's shadow), from the
    Monte Carlo's own layer crossings (:func:`optical_depth_along`)."""
    return np.exp(-optical_depth_along(shell, p, np.broadcast_to(sun, p.shape)))


def trace(
    shell: Shell,
    law,
    albedo: np.ndarray,
    origins_km: np.ndarray,
    directions: np.ndarray,
    sun: np.ndarray,
    rng: np.random.Generator,
    max_events: int = 64,
) -> Tally:
    """Radiance per unit solar irradiance (sr^-1) along rays ``(N, 3)`` from ``origins_km``, one path each
    (module docstring); ``albedo`` ``(N,)`` the law's albedo parameter per ray (one wavelength each); a shell of
    zero extinction is the airless sphere; ``max_events`` the most events a path keeps (the path tracer's
    ``max_depth - 1``). The shell must not be delta scaled (``forward_fraction`` 0): this is the exact medium."""
    if shell.forward_fraction != 0.0:
        raise ValueError(f"the Monte Carlo traces the exact medium: forward_fraction {shell.forward_fraction} != 0")
    o = np.array(origins_km, dtype=float)
    d = np.array(directions, dtype=float)
    d /= np.linalg.norm(d, axis=1)[:, None]
    sun = np.asarray(sun, dtype=float) / np.linalg.norm(sun)
    n = len(o)
    out = np.zeros(n)
    by_order = np.zeros((MAX_TALLIED + 1, MAX_TALLIED + 1))
    idx = np.arange(n)
    beta = np.ones(n)
    nv = np.zeros(n, dtype=int)
    ns = np.zeros(n, dtype=int)
    alb = np.asarray(albedo, dtype=float)
    omega, g = shell.single_scattering_albedo, shell.asymmetry
    for event in range(max_events):
        if len(idx) == 0:
            break
        t, t_ground = free_flight(shell, o, d, -np.log(1.0 - rng.random(len(idx))))
        scatter = np.isfinite(t)
        ground = ~scatter & np.isfinite(t_ground)
        # Volume scattering: next event towards the Sun, then a new direction from HG.
        sv = np.flatnonzero(scatter)
        p = o[sv] + t[sv, None] * d[sv]
        c = beta[sv] * omega * henyey_greenstein(d[sv] @ sun, g) / (4 * np.pi) * sun_transmittance(shell, p, sun)
        _tally(out, by_order, idx[sv], c, nv[sv] + 1, ns[sv])
        d_new = sample_henyey_greenstein(d[sv], g, rng.random(len(sv)), rng.random(len(sv)))
        # Ground: next event towards the Sun, then a cosine-weighted direction (weight pi f).
        sg = np.flatnonzero(ground)
        q = o[sg] + t_ground[sg, None] * d[sg]
        q *= shell.radius_km / np.linalg.norm(q, axis=1)[:, None]
        nrm = q / shell.radius_km
        view = -d[sg]
        mu = np.sum(nrm * view, axis=1)
        mu0 = nrm @ sun
        f_sun = law.brdf(np.clip(mu0, 0, 1), mu, view @ sun, alb[idx[sg]])
        c = beta[sg] * np.where(mu0 > 0, f_sun * mu0, 0.0) * sun_transmittance(shell, q, sun)
        _tally(out, by_order, idx[sg], c, nv[sg], ns[sg] + 1)
        u1, u2 = rng.random(len(sg)), rng.random(len(sg))
        w = _around(nrm, np.sqrt(u1), 2 * np.pi * u2)
        f_w = law.brdf(np.sum(w * nrm, axis=1), mu, np.sum(w * view, axis=1), alb[idx[sg]])
        # The survivors carry on.
        keep = np.concatenate([sv, sg])
        o = np.concatenate([p, q])
        d = np.concatenate([d_new, w])
        beta = np.concatenate([beta[sv] * omega, beta[sg] * np.pi * f_w])
        nv = np.concatenate([nv[sv] + 1, nv[sg]])
        ns = np.concatenate([ns[sv], ns[sg] + 1])
        idx = idx[keep]
        if event + 1 >= ROULETTE_AFTER:
            q_live = np.minimum(beta, 0.95)
            live = rng.random(len(idx)) < q_live
            beta = beta[live] / q_live[live]
            o, d, nv, ns, idx = o[live], d[live], nv[live], ns[live], idx[live]
    return Tally(out, by_order / n)


def _tally(out, by_order, ids, c, nv, ns):
    np.add.at(out, ids, c)
    np.add.at(by_order, (np.minimum(nv, MAX_TALLIED), np.minimum(ns, MAX_TALLIED)), c)


def cone_rays(camera_km: np.ndarray, half_angle_rad: float, n: int, rng: np.random.Generator):
    """``n`` directions drawn uniformly in the cone of half-angle ``half_angle_rad`` about the direction from
    ``camera_km`` to the origin; returns origins, directions ``(n, 3)`` and the cone's solid angle (sr)."""
    cam = np.asarray(camera_km, dtype=float)
    axis = -cam / np.linalg.norm(cam)
    cos_t = 1.0 - rng.random(n) * (1.0 - math.cos(half_angle_rad))
    d = _around(np.tile(axis, (n, 1)), cos_t, 2 * np.pi * rng.random(n))
    return np.tile(cam, (n, 1)), d, 2 * np.pi * (1.0 - math.cos(half_angle_rad))
