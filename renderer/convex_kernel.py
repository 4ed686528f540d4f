"""A fast exact render of an airless convex ellipsoid: analytic ray hits, stratified wavelengths, only the disk.

For Mars without relief or haze, each camera sample's radiance is the surface BSDF towards the Sun at the first
hit (a convex body neither shadows nor lights itself), so the render needs no scene graph. This kernel, written
in Dr.Jit on Mitsuba's types and evaluating the same surface BSDF (:mod:`marsopnav.scenes.surface_bsdf`):

* intersects each ray with the exact IAU ellipsoid ``(x/a)^2 + (y/b)^2 + (z/c)^2 = 1`` (frame B, km) in closed
  form, with the discriminant written as ``|d'|^2 - |o' x d'|^2`` (o', d' in the unit-sphere space) so that it
  keeps its precision at the limb, where the usual ``B^2 - A C`` cancels;
* renders only the pixels whose square the disk can reach: Mars' disk is convex, so a pixel whose four corners
  see Mars is fully covered (*interior*, ``spp`` samples), a pixel with some corners on Mars, or next to one, is on
  the limb (*edge*, ``edge_spp`` samples) and every other pixel sees empty space (0: the sky model is black);
  interior pixels deep in the night side are skipped too (:func:`classify_pixels`);
* stratifies the pixel square on an ``nx x ny`` jittered grid and the wavelengths over all of a pixel's samples:
  with ``n = spp`` samples of 4 wavelengths each, the pixel's ``4 n`` wavelength variates ``u`` fill the ``4 n``
  strata ``[j, j + 1) / (4 n)`` once each, matched to the spatial strata through a random cyclic shift per
  pixel (so the estimate stays unbiased; a fixed pairing would correlate position and wavelength).

Wavelengths: the target is ``integral f mu0 E S_c dlambda`` with ``E`` (solar irradiance at 1 au) and ``S_c`` (the
film channel's sensitivity) constant over each 1 nm bin of :data:`marsopnav.scenes.spectra.GRID_NM`, as the project
integrates spectra. A variate ``u`` picks the bin ``b`` with ``P_b <= u < P_{b+1}`` (``P`` the cumulative bin masses
of ``omega = E R rho (lambda / lambda_ref)^k``: ``R`` the summed responses, ``rho`` a reference shape of the
reflected light, ``k`` from ``render.spectral_importance``, as the Monte-Carlo film samples) and the wavelength ``(u
- P_b) / (P_{b+1} - P_b)`` of the way through it; the sample adds ``f mu0 E_b S_cb dlambda / (P_{b+1} - P_b)``: an
unbiased estimate, and a monotone map from ``u`` to wavelength, so stratified ``u`` give stratified wavelengths. The
bin is found with a guide table (Chen and Asau 1974): the first and last bin of each of :data:`GUIDE_CELLS` equal
steps of ``u``, then an unrolled bisection between them (as many halvings as the widest step needs, known when the
table is built).
Every sample's random numbers come from (seed, pixel, sample index): a pixel's value does not depend on which
pixels were rendered around it.

Dust haze (``scene.atmosphere.model = "single-scatter"``): the estimator of
:mod:`marsopnav.scenes.haze_single_scatter`. The pixels rendered grow to every pixel whose square the haze shell
(the ellipsoid grown by the haze's top height) can reach, and the night side is kept (the twilight haze lights it).
Each camera sample adds, to the surface's BSDF term times the two slant transmittances ``T(0, mu0) T(0, mu)``, the
sky's light on the surface (the sky irradiance ``E_sky(mu0)`` times one cosine-weighted BSDF sample, times
``T(0, mu)``) and the haze along its ray: :data:`HAZE_NODES` nodes evenly spaced over the ray's segment in the shell,
offset together by one variate stratified over the pixel's samples (as the wavelengths are), each adding
``omega sigma T_c [T_s P / (4 pi) + (1 - f) Psi] dt`` from the tables (``T`` bilinear in height and cosine, ``Psi``
multilinear in height, the Sun's cosine, the cosine towards the camera and its azimuth from the Sun; ``f`` the
delta scaling's forward fraction). Heights are along the
radius above the ellipsoid and cosines against the radial direction (the tables are for the sphere of the
ellipsoid's mean radius); the surface terms take the ellipsoid's normal.

Pixels follow :mod:`marsopnav.scenes.frames`: pixel (i, j) covers ``[i - 0.5, i + 0.5] x [j - 0.5, j + 0.5]``;
camera +z is the boresight, +x right, +y down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from marsopnav.scenes.spectra import GRID_NM, GRID_STEP_NM, solar_irradiance_1au

#: A disk whose bounding sphere's radius is under this many pixels is rendered over a box around it at
#: ``edge_spp``: the corner test needs the disk to cover pixel corners.
TINY_DISK_PX = 2.0


ONE_MINUS_ULP = float(np.nextafter(np.float32(1.0), np.float32(0.0)))  #: largest float32 below 1


def _height_km(position_km, radii_km) -> float:
    """Height (km) of a point above the ellipsoid along its radius (the kernel's heights)."""
    p = np.asarray(position_km, dtype=float)
    return float(np.linalg.norm(p) * (1.0 - 1.0 / np.linalg.norm(p / np.asarray(radii_km, dtype=float))))


def sobol_02_points(n: int) -> np.ndarray:
    """The first ``n`` points of the (0, 2)-sequence (van der Corput in x, Sobol's second dimension in y) as
    32-bit integers ``(n, 2)`` (the point is ``value / 2^32``). For ``n = 2^m`` they form a (0, m, 2)-net: every
    elementary box of area ``1 / n`` (``n x 1``, ..., ``1 x n`` strata) holds one point (Sobol 1967; Niederreiter,
    Random Number Generation and Quasi-Monte Carlo Methods, 1992, ch. 4). XOR with one random integer pair per
    pixel (a random digital shift) keeps that property and makes each point uniform, so the estimate is unbiased."""
    out = np.zeros((n, 2), np.uint64)
    v = np.uint64(1 << 31)
    for bit in range(max(int(n - 1).bit_length(), 1)):
        has = ((np.arange(n) >> bit) & 1).astype(bool)
        out[has, 0] ^= np.uint64(1 << (31 - bit))
        out[has, 1] ^= v
        v ^= v >> np.uint64(1)
    return out.astype(np.uint32)


#: Steps of the guide table over the cumulative distribution of wavelengths.
GUIDE_CELLS = 16384
#: Quadrature nodes along each camera sample's ray through the haze (module docstring).
HAZE_NODES = 8


@dataclass(frozen=True)
class WavelengthTables:
    """The wavelength sampler of the module docstring, over the bins of non-zero weight (``M`` of them)."""

    cdf: np.ndarray  #: ``(M + 1,)`` cumulative probability at the bins' lower edges, then 1
    lower_nm: np.ndarray  #: ``(M,)`` lower edge of each bin, nm
    guide: np.ndarray  #: ``(2, GUIDE_CELLS)`` first and last bin for ``u`` in ``[j, j + 1) / GUIDE_CELLS``
    steps: int  #: bisection steps after the guide look-up
    #: ``(2 K, M)``: ``E_b S_cb dlambda / p_b``, radiance and photons (the latter before ``lambda / lambda_ref``)
    weights: np.ndarray


def wavelength_tables(
    responses: np.ndarray, reference_shape: np.ndarray, lambda_ref_nm: float, exponent: float = 1.0
) -> WavelengthTables:
    """Tables for the sampler of the module docstring; ``responses`` ``(N,)`` or ``(K, N)`` on ``GRID_NM``."""
    stack = np.atleast_2d(np.asarray(responses, dtype=float))
    sun = solar_irradiance_1au()
    target = sun * stack.sum(axis=0)
    nz = np.flatnonzero(target > 0)
    if len(nz) == 0:
        raise ValueError("the camera response times the solar spectrum is zero at every wavelength")
    rho = np.maximum(np.asarray(reference_shape, dtype=float), 1e-3) * (GRID_NM / lambda_ref_nm) ** exponent
    omega = (target * rho)[nz]
    p = omega / omega.sum()
    cdf = np.concatenate([[0.0], np.cumsum(p)])
    cdf[-1] = 1.0
    cdf32 = cdf.astype(np.float32)  # the kernel compares in float32
    first = np.searchsorted(cdf32[1:], np.arange(GUIDE_CELLS, dtype=np.float32) / GUIDE_CELLS, side="right")
    last = np.searchsorted(cdf32[1:], (np.arange(GUIDE_CELLS) + 1).astype(np.float32) / GUIDE_CELLS, side="left")
    guide = np.minimum(np.stack([first, last]), len(nz) - 1)
    steps = int(np.max(guide[1] - guide[0])).bit_length()
    weights = np.repeat((sun * stack)[:, nz] * GRID_STEP_NM / p, 2, axis=0)
    return WavelengthTables(cdf32, GRID_NM[nz] - 0.5 * GRID_STEP_NM, guide.astype(np.uint32), steps, weights)


def _grow(mask: np.ndarray) -> np.ndarray:
    """``mask`` dilated by one pixel (3 x 3)."""
    rows = mask.copy()
    rows[1:] |= mask[:-1]
    rows[:-1] |= mask[1:]
    out = rows.copy()
    out[:, 1:] |= rows[:, :-1]
    out[:, :-1] |= rows[:, 1:]
    return out


def classify_pixels(
    hit_corners: np.ndarray,
    lit_corners: np.ndarray | None = None,
    tiny_box_px: tuple[int, int, int, int] | None = None,
    shell_corners: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Interior and edge pixel indices (flat, row-major) from the corner maps ``(H + 1, W + 1)`` (corner ``(j, i)``
    is the point ``(i - 0.5, j - 0.5)``; ``hit``: the ray meets Mars, ``lit``: there ``mu0 > 0``).

    Interior pixels have four corners on Mars (the disk is convex, so all of the pixel is); edge pixels are the
    others with a corner on Mars within one pixel. Interior pixels on the night side are dropped (they are 0) when
    none of their corners, nor any corner of their eight neighbours, is lit: the terminator is a smooth curve
    across the disk, so a pixel that far from every lit corner holds no lit surface. ``tiny_box_px`` ``(i0, j0,
    i1, j1)`` (half-open) marks a disk too small to cover corners reliably: those pixels are edges.

    With ``shell_corners`` (``(H + 1, W + 1)``: the ray meets the haze shell) the first set also holds every other
    pixel within one pixel of a corner in the shell (the sky the haze lights), and no pixel is dropped as night."""

    def corners(c, op):
        return op(op(c[:-1, :-1], c[:-1, 1:]), op(c[1:, :-1], c[1:, 1:]))

    all4 = corners(hit_corners, np.logical_and)
    any4 = corners(hit_corners, np.logical_or)
    if tiny_box_px is not None:
        i0, j0, i1, j1 = tiny_box_px
        any4[j0:j1, i0:i1] = True
    edge = _grow(any4) & ~all4
    if shell_corners is not None:
        return np.flatnonzero(_grow(corners(shell_corners, np.logical_or)) & ~edge), np.flatnonzero(edge)
    if lit_corners is not None:
        all4 &= _grow(corners(lit_corners, np.logical_or) | ~all4)
    return np.flatnonzero(all4), np.flatnonzero(edge)


def tiny_disk_box(intr, camera_position_b_km, dcm_bc, radius_km: float) -> tuple[int, int, int, int] | None:
    """Pixel box ``(i0, j0, i1, j1)`` (half-open, clipped to the frame) around a disk whose bounding sphere
    (``radius_km``) spans under :data:`TINY_DISK_PX` pixels, or ``None`` for a larger disk (or one behind the
    camera). The box is three times the sphere's radius plus two pixels each way: generous for the off-axis
    stretch of a small disk."""
    centre_c = np.asarray(dcm_bc, float).T @ -np.asarray(camera_position_b_km, float)
    distance = float(np.linalg.norm(centre_c))
    radius_px = intr.fx_px * math.tan(math.asin(min(radius_km / distance, 1.0)))
    if radius_px >= TINY_DISK_PX or centre_c[2] <= 0:
        return None
    x = intr.fx_px * centre_c[0] / centre_c[2] + intr.cx_px
    y = intr.fy_px * centre_c[1] / centre_c[2] + intr.cy_px
    half = 3.0 * radius_px + 2.0
    box = (math.floor(x - half), math.floor(y - half), math.ceil(x + half) + 1, math.ceil(y + half) + 1)
    return (max(box[0], 0), max(box[1], 0), min(box[2], intr.width_px), min(box[3], intr.height_px))


class ConvexDiskKernel:
    """The render of the module docstring for one scene (resolution, sample counts, BSDF, spectra fixed).

    Per-frame values enter the kernels as opaque Dr.Jit variables, so every frame after the first reuses the
    two compiled kernels (interior and edge) whatever the pose, Sun and number of pixels.
    """

    def __init__(
        self,
        mi,
        bsdf,
        radii_km,
        width_px: int,
        height_px: int,
        spp: int,
        edge_spp: int,
        responses: np.ndarray,
        reference_shape: np.ndarray,
        lambda_ref_nm: float,
        importance_exponent: float = 1.0,
        haze=None,
    ):
        """``haze``: :class:`marsopnav.scenes.haze_single_scatter.HazeTables` to render the haze with, or ``None``."""
        import drjit as dr

        self.mi, self.dr, self.bsdf = mi, dr, bsdf
        self.radii_km = tuple(float(r) for r in radii_km)
        self.width_px, self.height_px = int(width_px), int(height_px)
        self.spp, self.edge_spp = int(spp), int(edge_spp)
        self.lambda_ref_nm = float(lambda_ref_nm)
        tab = wavelength_tables(responses, reference_shape, lambda_ref_nm, importance_exponent)
        self.n_channels = tab.weights.shape[0]
        self._steps, self._n_bins = tab.steps, len(tab.lower_nm)
        self._cdf = mi.Float(tab.cdf.astype(np.float32))
        self._lower_nm = mi.Float(tab.lower_nm.astype(np.float32))
        self._guide = [mi.UInt32(np.ascontiguousarray(g)) for g in tab.guide]
        self._weights = [mi.Float(np.ascontiguousarray(w, dtype=np.float32)) for w in tab.weights]
        self._nets: dict = {}
        self._haze = None if haze is None else self._upload_haze(haze)

    def _upload_haze(self, tables) -> dict:
        """The haze tables as Dr.Jit arrays, with the grid constants the look-ups need."""
        mi = self.mi
        shell = tables.shell

        def grid(t):
            return {
                "values": mi.Float(np.ascontiguousarray(t.values, dtype=np.float32).ravel()),
                "n_h": t.values.shape[0],
                "n_mu": t.values.shape[1],
                "h_scale": (t.values.shape[0] - 1) / float(t.h_km[-1] - t.h_km[0]),
                "mu0": float(t.mu[0]),
                "mu_scale": (t.values.shape[1] - 1) / float(t.mu[-1] - t.mu[0]),
            }

        ms = tables.multiple
        return {
            "T": grid(tables.transmittance),
            "Psi": {
                "values": mi.Float(np.ascontiguousarray(ms.values, dtype=np.float32).ravel()),
                "shape": ms.values.shape,
                "h_scale": (ms.values.shape[0] - 1) / float(ms.h_km[-1] - ms.h_km[0]),
                "mu0": float(ms.mu_s[0]),
                "mu_scale": (ms.values.shape[1] - 1) / float(ms.mu_s[-1] - ms.mu_s[0]),
                "v_scale": (ms.values.shape[2] - 1) / float(ms.mu_v[-1] - ms.mu_v[0]),
                "phi_scale": (ms.values.shape[3] - 1) / math.pi,
            },
            "sky": mi.Float(np.asarray(tables.sky_irradiance, dtype=np.float32)),
            "sky_mu0": float(tables.sky_mu[0]),
            "sky_scale": (len(tables.sky_mu) - 1) / float(tables.sky_mu[-1] - tables.sky_mu[0]),
            "sigma": mi.Float(np.asarray(shell.extinction_per_km, dtype=np.float32)),
            "layers": len(shell.extinction_per_km),
            "top_km": shell.top_km,
            "omega": shell.single_scattering_albedo,
            "kept": 1.0 - shell.forward_fraction,
            "g": shell.asymmetry,
            "radius_km": shell.radius_km,
            "shell_radii_km": tuple(r + shell.top_km for r in self.radii_km),
        }

    # -- per-frame values ---------------------------------------------------------------------------------------
    def _frame(self, intr, camera_position_b_km, dcm_bc, sun_direction_b, seed):
        dr, mi = self.dr, self.mi
        s = np.asarray(sun_direction_b, dtype=float)
        s = s / np.linalg.norm(s)

        def op(x, t=mi.Float):
            return dr.opaque(t, x)

        return {
            "o": [op(float(v)) for v in camera_position_b_km],
            "m": [[op(float(dcm_bc[r, c])) for c in range(3)] for r in range(3)],
            "sun": [op(float(v)) for v in s],
            "k": [op(1.0 / intr.fx_px), op(1.0 / intr.fy_px), op(float(intr.cx_px)), op(float(intr.cy_px))],
            "seed": op(int(seed) & 0xFFFFFFFF, mi.UInt32),
            "inside_shell": self._haze is not None
            and _height_km(camera_position_b_km, self.radii_km) < self._haze["top_km"],
        }

    def _ray(self, f, x_px, y_px):
        """Ray (body frame, unnormalized direction) through image point ``(x_px, y_px)``."""
        mi = self.mi
        inv_fx, inv_fy, cx, cy = f["k"]
        dc = [(x_px - cx) * inv_fx, (y_px - cy) * inv_fy, mi.Float(1.0)]
        m = f["m"]
        d = mi.Vector3f(*[m[r][0] * dc[0] + m[r][1] * dc[1] + m[r][2] for r in range(3)])
        return mi.Vector3f(*f["o"]), d

    def _intersect(self, o, d, radii_km):
        """Distances along ``d`` (in units of ``|d|``) to the near and far sides of the ellipsoid ``radii_km`` and
        whether the line meets it."""
        dr, mi = self.dr, self.mi
        inv_r = mi.Vector3f(*[1.0 / r for r in radii_km])
        os_, ds_ = o * inv_r, d * inv_r
        a = dr.squared_norm(ds_)
        b = dr.dot(os_, ds_)
        disc = a - dr.squared_norm(dr.cross(os_, ds_))
        root = dr.sqrt(dr.maximum(disc, 0.0))
        return (-b - root) / a, (-b + root) / a, disc > 0

    def _hit(self, o, d):
        """Distance along ``d`` to the ellipsoid's near side (in units of ``|d|``) and whether it hits."""
        t, t_far, meets = self._intersect(o, d, self.radii_km)
        return t, meets & (t > 0)

    def _normal(self, p):
        """Outward unit normal of the ellipsoid at surface point ``p`` (frame B)."""
        dr, mi = self.dr, self.mi
        a, b, c = (r * r for r in self.radii_km)
        return dr.normalize(mi.Vector3f(p.x / a, p.y / b, p.z / c))

    def _corners(self, f) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Whether the ray through each pixel corner meets Mars, meets it lit (``mu0 > 0``), and (with haze) meets
        the haze shell: ``(H + 1, W + 1)`` each (the last ``None`` without haze)."""
        dr, mi = self.dr, self.mi
        w1 = self.width_px + 1
        idx = dr.arange(mi.UInt32, w1 * (self.height_px + 1))
        j = idx // w1
        i = idx - j * w1
        o, d = self._ray(f, mi.Float(i) - 0.5, mi.Float(j) - 0.5)
        t, hit = self._hit(o, d)
        lit = hit & (dr.dot(self._normal(o + t * d), mi.Vector3f(*f["sun"])) > 0)
        shell = None
        if self._haze is not None:
            _, t_far, meets = self._intersect(o, d, self._haze["shell_radii_km"])
            shell = meets & (t_far > 0)
        dr.eval(hit, lit, *([] if shell is None else [shell]))
        shape = (self.height_px + 1, w1)
        maps = [np.asarray(m, dtype=bool).reshape(shape) for m in (hit, lit)]
        return maps[0], maps[1], None if shell is None else np.asarray(shell, dtype=bool).reshape(shape)

    def wavelengths(self, u):
        """Wavelength (nm, Float) and bin (index into the tables' bins, UInt32) for variates ``u`` in [0, 1)."""
        dr, mi = self.dr, self.mi
        # (stratum + variate) / n rounds up to exactly 1.0 in float32 now and then; past the CDF's last entry the
        # search would leave an empty bin (0 / 0 below). The largest float32 below 1 keeps u inside [0, 1).
        u = dr.minimum(u, ONE_MINUS_ULP)
        cell = mi.UInt32(dr.minimum(u * GUIDE_CELLS, GUIDE_CELLS - 1.0))
        b, last = dr.gather(mi.UInt32, self._guide[0], cell), dr.gather(mi.UInt32, self._guide[1], cell)
        for _ in range(self._steps):  # invariant: cdf[b] <= u < cdf[last + 1]
            mid = (b + last) // 2
            right = dr.gather(mi.Float, self._cdf, mid + 1) <= u
            b, last = dr.select(right, mid + 1, b), dr.select(right, last, mid)
        lo, hi = dr.gather(mi.Float, self._cdf, b), dr.gather(mi.Float, self._cdf, b + 1)
        frac = dr.clip((u - lo) / dr.maximum(hi - lo, 1e-30), 0.0, 1.0)
        return dr.gather(mi.Float, self._lower_nm, b) + frac * GRID_STEP_NM, b

    def _pixels(self, f, pixel_ids: np.ndarray, spp: int):
        """Channel means of the given pixels, ``(len(pixel_ids), C)`` float32, at ``spp`` samples each."""
        dr, mi = self.dr, self.mi
        n = len(pixel_ids)
        if n == 0:
            return np.zeros((0, self.n_channels), np.float32)
        idx = dr.arange(mi.UInt32, n * spp)
        slot = idx // spp
        s = idx - slot * spp
        pid = dr.gather(mi.UInt32, mi.UInt32(pixel_ids.astype(np.uint32)), slot)
        # Random numbers from (seed, pixel, sample), decorrelated by the TEA hash (as Mitsuba seeds its samplers).
        v0, v1 = mi.sample_tea_32(f["seed"], pid * spp + s)
        rng = mi.PCG32()
        rng.seed(mi.UInt64(v0), mi.UInt64(v1))
        shift_x, shift_y = mi.sample_tea_32(pid, f["seed"] ^ 0x5BD1E995)
        net = self._nets.setdefault(spp, [mi.UInt32(np.ascontiguousarray(c)) for c in sobol_02_points(spp).T])
        # The net fixes a point's top m = ceil(log2 spp) bits; the bits below are drawn per sample (a jitter inside
        # the finest stratum: with the shift alone every point would sit at the same spot of its stratum).
        high = (0xFFFFFFFF << (32 - max(int(spp - 1).bit_length(), 1))) & 0xFFFFFFFF

        def coordinate(column, shift):
            bits = ((dr.gather(mi.UInt32, column, s) ^ shift) & high) | (rng.next_uint32() & (high ^ 0xFFFFFFFF))
            return mi.Float(bits >> 8) * 2.0**-24

        ux, uy = coordinate(net[0], shift_x), coordinate(net[1], shift_y)
        py = pid // self.width_px
        px = pid - py * self.width_px
        x = mi.Float(px) - 0.5 + ux
        y = mi.Float(py) - 0.5 + uy
        o, d = self._ray(f, x, y)
        t, hit = self._hit(o, d)
        p = o + t * d
        n_b = self._normal(p)
        si = dr.zeros(mi.SurfaceInteraction3f, dr.width(p))
        si.p = p
        si.n = n_b
        si.sh_frame = mi.Frame3f(n_b)
        si.t = t * dr.norm(d)
        si.wi = si.sh_frame.to_local(-dr.normalize(d))
        # Wavelength strata: lane k of sample s takes stratum k * spp + (s + shift) mod spp.
        strat = (s + shift_x % spp) % spp
        lam, bins = zip(
            *[self.wavelengths((mi.Float(strat + k * spp) + rng.next_float32()) * (1.0 / (4 * spp))) for k in range(4)]
        )
        si.wavelengths = mi.Spectrum(*lam)
        wo = si.sh_frame.to_local(mi.Vector3f(*f["sun"]))
        value = self.bsdf.eval(mi.BSDFContext(), si, wo, hit)
        active = hit
        if self._haze is not None:
            u_haze = (mi.Float((s + shift_y % spp) % spp) + rng.next_float32()) * (1.0 / spp)
            value, active = self._hazy(f, o, d, t, hit, n_b, si, value, rng, u_haze)
        acc = []
        for c in range(self.n_channels):
            total = mi.Float(0.0)
            for k in range(4):
                w = dr.gather(mi.Float, self._weights[c], bins[k], active)
                if c % 2 == 1:
                    w = w * lam[k] * (1.0 / self.lambda_ref_nm)
                total += value[k] * w
            acc.append(dr.select(active, total, 0.0))
        dr.eval(*acc)  # one kernel for all channels
        out = [dr.block_sum(a, spp) * (1.0 / (4 * spp)) for a in acc]
        dr.eval(*out)
        return np.stack([np.asarray(v, dtype=np.float32) for v in out], axis=-1)

    def _lookup(self, tab: dict, h_km, mu):
        """Bilinear look-up of a ``(h, mu)`` table (:func:`marsopnav.scenes.haze_single_scatter.bilinear`)."""
        dr, mi = self.dr, self.mi
        nh, nm = tab["n_h"], tab["n_mu"]
        fh = dr.clip(h_km * tab["h_scale"], 0.0, nh - 1.0)
        fm = dr.clip((mu - tab["mu0"]) * tab["mu_scale"], 0.0, nm - 1.0)
        i0 = dr.minimum(mi.UInt32(fh), nh - 2)
        j0 = dr.minimum(mi.UInt32(fm), nm - 2)
        a, b = fh - mi.Float(i0), fm - mi.Float(j0)
        idx = i0 * nm + j0
        v = tab["values"]
        v00, v01 = dr.gather(mi.Float, v, idx), dr.gather(mi.Float, v, idx + 1)
        v10, v11 = dr.gather(mi.Float, v, idx + nm), dr.gather(mi.Float, v, idx + nm + 1)
        return (1.0 - a) * (v00 + b * (v01 - v00)) + a * (v10 + b * (v11 - v10))

    def _lookup_diffuse(self, tab: dict, h_km, mu_s, mu_v, cos_phi):
        """Multilinear look-up of the diffuse source ``Psi(h, mu_s, mu_v, phi)``
        (:class:`marsopnav.scenes.haze_single_scatter.DiffuseTable`, the same scheme)."""
        dr, mi = self.dr, self.mi
        shape = tab["shape"]
        coords = (
            h_km * tab["h_scale"],
            (mu_s - tab["mu0"]) * tab["mu_scale"],
            (mu_v + 1.0) * tab["v_scale"],
            dr.acos(dr.clip(cos_phi, -1.0, 1.0)) * tab["phi_scale"],
        )
        base, fracs, strides = mi.UInt32(0), [], []
        stride = 1
        for axis in (3, 2, 1, 0):
            strides.insert(0, stride)
            stride *= shape[axis]
        for axis, x in enumerate(coords):
            fx = dr.clip(x, 0.0, shape[axis] - 1.0)
            i0 = dr.minimum(mi.UInt32(fx), shape[axis] - 2)
            fracs.append(fx - mi.Float(i0))
            base = base + i0 * strides[axis]
        total = mi.Float(0.0)
        for corner in range(16):
            w, off = mi.Float(1.0), 0
            for axis in range(4):
                if (corner >> axis) & 1:
                    w, off = w * fracs[axis], off + strides[axis]
                else:
                    w = w * (1.0 - fracs[axis])
            total += w * dr.gather(mi.Float, tab["values"], base + off)
        # No diffuse source deeper in the night than the table's first Sun cosine (MU_MIN), as in NumPy.
        return dr.select(mu_s >= tab["mu0"], total, 0.0)

    def _lookup_sky(self, mu0):
        """The sky irradiance ``E_sky(mu0)``, linear in ``mu0``, 0 below the table's first cosine
        (:meth:`marsopnav.scenes.haze_single_scatter.HazeTables.sky`)."""
        dr, mi, hz = self.dr, self.mi, self._haze
        fs = dr.clip((mu0 - hz["sky_mu0"]) * hz["sky_scale"], 0.0, dr.width(hz["sky"]) - 1.0)
        k0 = dr.minimum(mi.UInt32(fs), dr.width(hz["sky"]) - 2)
        e0, e1 = dr.gather(mi.Float, hz["sky"], k0), dr.gather(mi.Float, hz["sky"], k0 + 1)
        return dr.select(mu0 >= hz["sky_mu0"], e0 + (fs - mi.Float(k0)) * (e1 - e0), 0.0)

    def _camera_path(self, f, o, dh, inv_r):
        """The transmittance from a point of the ray (height, cosine of the direction back to the camera) to the
        camera: ``T(y, -d)`` to space for a camera above the shell; for a camera inside it, the part of that path
        between the two, ``T(y, -d) / T(c, -d)``, or, where the path behind the camera meets the planet (a camera
        looking up), ``T(c, d) / T(y, d)`` along the ray's other sense (a line cannot meet the planet on both sides
        of a camera outside it)."""
        dr, hz = self.dr, self._haze
        tab = hz["T"]
        if not f["inside_shell"]:
            return lambda h, mu_c: self._lookup(tab, h, mu_c)
        r_o = dr.norm(o)
        h_o = r_o * (1.0 - 1.0 / dr.norm(o * inv_r))
        mu_back = -dr.dot(o, dh) / r_o
        back_open = (mu_back >= 0.0) | (r_o * r_o * (1.0 - mu_back * mu_back) >= hz["radius_km"] ** 2)
        t_back = dr.maximum(self._lookup(tab, h_o, mu_back), 1e-30)
        t_ahead = self._lookup(tab, h_o, -mu_back)

        def path(h, mu_c):
            # One look-up per node: T(y, -d) where the path behind the camera is open, T(y, d) where it is not.
            t_node = self._lookup(tab, h, dr.select(back_open, mu_c, -mu_c))
            ahead = t_ahead / dr.maximum(t_node, 1e-30)
            return dr.minimum(dr.select(back_open, t_node / t_back, ahead), 1.0)

        return path

    def _hazy(self, f, o, d, t, hit, n_b, si, value, rng, u):
        """The haze of the module docstring for one sample per lane: the surface's value (``f mu0``, Spectrum)
        attenuated and sky-lit, plus the haze along the ray (``u``: the nodes' offset variate). Returns the lane's
        radiance per unit irradiance and the lanes that see something (the surface or the shell)."""
        dr, mi = self.dr, self.mi
        hz = self._haze
        sun = mi.Vector3f(*f["sun"])
        d_len = dr.norm(d)
        dh = d / d_len
        mu0, mu = dr.dot(n_b, sun), -dr.dot(n_b, dh)
        tab_t = hz["T"]
        # The sky's light on the surface: an isotropic sky of irradiance E_sky(mu0) on a cosine-weighted BSDF sample
        # (the sample's weight is pi f).
        _, weight = self.bsdf.sample(
            mi.BSDFContext(), si, rng.next_float32(), mi.Point2f(rng.next_float32(), rng.next_float32()), hit
        )
        e_sky = self._lookup_sky(mu0)
        inv_r = mi.Vector3f(*[1.0 / r for r in self.radii_km])
        camera_path = self._camera_path(f, o, dh, inv_r)
        surface = (value * self._lookup(tab_t, 0.0, mu0) + weight * (e_sky * (1.0 / math.pi))) * camera_path(0.0, mu)
        t_in, t_out, meets = self._intersect(o, d, hz["shell_radii_km"])
        t_in = dr.maximum(t_in, 0.0)
        length_km = dr.maximum(dr.select(hit, t, t_out) - t_in, 0.0) * d_len
        meets = meets & (length_km > 0)
        g = hz["g"]
        cos_sv = -dr.dot(dh, sun)
        den = 1.0 + g * g + 2.0 * g * cos_sv
        phase = (1.0 - g * g) / (4.0 * math.pi) / (den * dr.sqrt(den))
        step_km = length_km * (1.0 / HAZE_NODES)
        start_km = t_in * d_len
        layers, top = hz["layers"], hz["top_km"]
        total = mi.Float(0.0)
        for k in range(HAZE_NODES):
            p = o + dh * (start_km + (k + u) * step_km)
            r = dr.norm(p)
            h = r * (1.0 - 1.0 / dr.norm(p * inv_r))
            mu_s, mu_c = dr.dot(p, sun) / r, -dr.dot(p, dh) / r
            layer = dr.minimum(mi.UInt32(dr.maximum(h, 0.0) * (layers / top)), layers - 1)
            sigma = dr.select(h < top, dr.gather(mi.Float, hz["sigma"], layer), 0.0)
            # The azimuth between the Sun and the direction towards the camera about the local vertical.
            horiz = dr.sqrt(dr.maximum((1.0 - mu_s * mu_s) * (1.0 - mu_c * mu_c), 1e-12))
            cos_phi = dr.select(horiz > 1e-6, (cos_sv - mu_s * mu_c) / horiz, 1.0)
            psi = self._lookup_diffuse(hz["Psi"], h, mu_s, mu_c, cos_phi)
            source = self._lookup(tab_t, h, mu_s) * phase + psi * hz["kept"]
            total += sigma * source * camera_path(h, mu_c)
        haze = dr.select(meets, total * (hz["omega"] * step_km), 0.0)
        return dr.select(hit, surface, 0.0) + haze, hit | meets

    def render(self, intr, camera_position_b_km, dcm_bc, sun_direction_b, seed: int) -> np.ndarray:
        """Film channels ``(H, W, C)`` float32 (radiance and photon channel of each response, Sun at 1 au); the
        pixel counts of the last render are kept in :attr:`last_counts`."""
        f = self._frame(intr, camera_position_b_km, dcm_bc, sun_direction_b, seed)
        hit, lit, shell = self._corners(f)
        reach_km = max(self.radii_km) + (0.0 if self._haze is None else self._haze["top_km"])
        tiny = tiny_disk_box(intr, camera_position_b_km, dcm_bc, reach_km)
        interior, edge = classify_pixels(hit, lit, tiny, shell)
        img = np.zeros((self.height_px * self.width_px, self.n_channels), np.float32)
        img[interior] = self._pixels(f, interior, self.spp)
        img[edge] = self._pixels(f, edge, self.edge_spp)
        self.last_counts = {"interior": len(interior), "edge": len(edge)}
        return img.reshape(self.height_px, self.width_px, self.n_channels)
