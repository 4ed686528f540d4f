"""Real-versus-render measurements of a Mars frame: what a twin must reproduce, one number per effect.

Every function takes plain arrays: images ``(H, W)`` or ``(3, H, W)`` (R, G, B) in DN, and the disk's circle
(:class:`marsopnav.fidelity.limb.Circle`, pixels as in :mod:`marsopnav.scenes.frames`). Distances from the limb
are in px, positive outwards; positions along the Sun line in units of the disk's radius, positive towards the
Sun's projected direction (the lit limb at +1).

* :func:`edge_spread`: the lit limb's 10-90 % width (a Gaussian-blurred step fitted along each scan).
* :func:`sun_line_profile`: intensity along the diameter through the Sun's projected direction, normalised at its
  maximum; summary ratios at 0.9 R against the centre and beyond the terminator.
* :func:`colour_ratios`: R/G and B/G over the disk's interior (demosaiced image, and at the mosaic's own sites).
* :func:`background`: sky level, noise, hot pixels, and the light in rings outside the limb (halo).
* :func:`albedo_detail`: band-pass detail of the disk (shading divided out), its rms, and the normalised
  cross-correlation of real and twin with the shift that maximises it.
"""

from __future__ import annotations

import numpy as np

from .limb import Circle, edge_scans

#: Rings outside the limb where the halo is measured, px from the limb.
HALO_RINGS_PX = ((5, 10), (10, 20), (20, 40), (40, 80), (80, 10_000))
#: Bin edges of the halo's radial profile (px from the limb; about logarithmic, for the figure).
HALO_PROFILE_EDGES_PX = (2, 3, 4, 6, 8, 11, 16, 23, 32, 45, 64, 90, 128, 180, 256, 360)
#: The frame's border left out of the sky statistics, px: the real VMC frame's sky is a flat 6 DN veil that falls
#: to 0 DN over its first ~22 columns and to 3 DN over its first ~18 rows (measured: column means over rows
#: 150-330 are 0, 0, 1, 2.8, ... 5.8, 6.0 DN at x = 0, 2, 4, 6, ... 22, 24), a shading of the frame's edge (the
#: field stop's shadow or the detector's edge pixels) that no PSF makes. Kept in the sky, it drags the dark level
#: (the median beyond 150 px from the limb, mostly border) from 6 to 3 DN and makes a far halo ring of it.
FRAME_BORDER_PX = 24


def radius_map(shape: tuple[int, int], circle: Circle) -> np.ndarray:
    """Distance of each pixel centre from the circle's centre, in units of its radius, ``(H, W)``."""
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return np.hypot(xx - circle.center_x_px, yy - circle.center_y_px) / circle.radius_px


def good_rows(image: np.ndarray, tolerance_dn: float = 10.0) -> np.ndarray:
    """``(H,)`` bool: False for rows whose median stands out from the median of their neighbours' medians by more
    than ``tolerance_dn`` (a line artefact, such as the real VMC frame's bright first row)."""
    med = np.median(np.asarray(image, dtype=float), axis=1)
    from scipy.ndimage import median_filter

    ref = median_filter(med, size=7, mode="nearest")
    return np.abs(med - ref) <= tolerance_dn


def edge_spread(image: np.ndarray, circle: Circle, angles_rad: np.ndarray) -> dict:
    """Lit-limb 10-90 % widths (px) along scans at ``angles_rad`` about ``circle``'s centre: the median, the 10th
    and 90th percentiles and the robust spread along the limb, the number of scans fitted, and the mean profile
    normalised to 0 (sky) .. 1 (inner level) at the offsets ``offsets_px``."""
    scans, offsets = edge_scans(np.asarray(image, dtype=np.float32), circle, np.asarray(angles_rad))
    rows = [s for s in scans if isinstance(s, tuple) and s[0] != "low"]
    if not rows:
        return {"n": 0, "width_10_90_px_median": float("nan")}
    w = np.array([r[1] for r in rows])
    prof = np.stack([(r[4] - r[3]) / max(r[2] - r[3], 1e-9) for r in rows])
    seen = np.isfinite(prof).sum(axis=0)
    return {
        "n": len(rows),
        "width_10_90_px_median": float(np.median(w)),
        "width_10_90_px_p10": float(np.percentile(w, 10)),
        "width_10_90_px_p90": float(np.percentile(w, 90)),
        "width_10_90_px_spread": float(1.4826 * np.median(np.abs(w - np.median(w)))),
        "offsets_px": offsets.tolist(),
        "mean_profile": np.where(seen > 0, np.nansum(prof, axis=0) / np.maximum(seen, 1), np.nan).tolist(),
    }


def sun_line_profile(
    image: np.ndarray, circle: Circle, sun_angle_deg: float, samples: int = 201, half_width_px: int = 3
) -> dict:
    """The disk's intensity along the diameter at position angle ``sun_angle_deg`` (image +x towards +y), from
    -1.2 R (away from the Sun) to +1.2 R, averaged over ``2 half_width_px + 1`` parallel lines, normalised by its
    maximum; ``ratio_0p9_to_centre`` (intensity at +0.9 R over that at the centre) and ``past_terminator_m0p7``
    (at -0.7 R, as a fraction of the maximum). Samples outside the frame are NaN."""
    from scipy.ndimage import map_coordinates

    img = np.asarray(image, dtype=np.float64)
    sky = float(np.percentile(img, 5))
    t = np.linspace(-1.2, 1.2, samples)
    a = np.radians(sun_angle_deg)
    d = np.array([np.cos(a), np.sin(a)])
    n = np.array([-d[1], d[0]])
    vals = []
    for k in range(-half_width_px, half_width_px + 1):
        x = circle.center_x_px + t * circle.radius_px * d[0] + k * n[0]
        y = circle.center_y_px + t * circle.radius_px * d[1] + k * n[1]
        inside = (x >= 0) & (x <= img.shape[1] - 1) & (y >= 0) & (y <= img.shape[0] - 1)
        v = map_coordinates(img, [y, x], order=1, mode="nearest")
        vals.append(np.where(inside, v, np.nan))
    stack = np.stack(vals)
    seen = np.isfinite(stack).sum(axis=0)
    prof = np.where(seen > 0, np.nansum(stack, axis=0) / np.maximum(seen, 1), np.nan) - sky
    peak = np.nanmax(prof)
    prof = prof / peak if peak > 0 else prof

    def at(x):
        return float(np.interp(x, t, prof))

    centre = at(0.0)
    return {
        "position_r": t.tolist(),
        "profile": [None if not np.isfinite(v) else float(v) for v in prof],
        "ratio_0p9_to_centre": at(0.9) / centre if centre > 0 else float("nan"),
        "past_terminator_m0p7": at(-0.7),
        "sun_angle_deg": float(sun_angle_deg),
    }


def disk_interior(shape: tuple[int, int], circle: Circle, lit: np.ndarray, margin_px: float = 10.0) -> np.ndarray:
    """Pixels inside the disk by at least ``margin_px`` and lit (``lit`` ``(H, W)`` bool)."""
    return (radius_map(shape, circle) < 1.0 - margin_px / circle.radius_px) & lit


def lit_mask(image: np.ndarray, fraction: float = 0.25) -> np.ndarray:
    """Pixels brighter than ``fraction`` of the way from the sky's level (5th percentile) to the disk's (99th)."""
    img = np.asarray(image, dtype=np.float64)
    lo, hi = np.percentile(img, 5), np.percentile(img, 99)
    return img > lo + fraction * (hi - lo)


def colour_ratios(
    rgb: np.ndarray,
    mask: np.ndarray,
    sky_dn: tuple[float, float, float] = (0.0, 0.0, 0.0),
    mosaic: np.ndarray | None = None,
) -> dict:
    """Mean R/G and B/G over ``mask`` of the sky-subtracted ``(3, H, W)`` image; with ``mosaic`` ``(H, W)``, the same
    from the RGGB mosaic's own R, G and B sites (no demosaic)."""
    rgb = np.asarray(rgb, dtype=np.float64) - np.asarray(sky_dn, dtype=float)[:, None, None]
    m = [float(rgb[k][mask].mean()) for k in range(3)]
    out = {"r_over_g": m[0] / m[1], "b_over_g": m[2] / m[1], "mean_dn": m}
    if mosaic is not None:
        from marsopnav.renderer.sensor import bayer_masks

        sites = bayer_masks(mosaic.shape)
        ms = [float(np.mean(np.asarray(mosaic, dtype=float)[sites[k] & mask]) - sky_dn[k]) for k in range(3)]
        out.update(r_over_g_sites=ms[0] / ms[1], b_over_g_sites=ms[2] / ms[1])
    return out


def sky_pixels(shape: tuple[int, int], rows_ok: np.ndarray | None = None, border_px: int = FRAME_BORDER_PX):
    """``(H, W)`` bool: the pixels the sky statistics use, rows flagged by ``rows_ok`` ``(H,)`` and a border of
    ``border_px`` (:data:`FRAME_BORDER_PX`) excluded."""
    h, w = shape
    ok = np.ones((h, w), bool) if rows_ok is None else np.broadcast_to(np.asarray(rows_ok)[:, None], (h, w)).copy()
    b = int(border_px)
    if b > 0:
        ok[:b], ok[-b:], ok[:, :b], ok[:, -b:] = False, False, False, False
    return ok


def dark_sky_mask(
    shape: tuple[int, int], circle: Circle, rows_ok: np.ndarray | None = None, border_px: int = FRAME_BORDER_PX
) -> np.ndarray:
    """Where :func:`background` takes the dark level: sky beyond 150 px from the limb (beyond 40 px when that
    leaves fewer than 100 pixels), :func:`sky_pixels` only; ``(H, W)`` bool."""
    ok = sky_pixels(shape, rows_ok, border_px)
    dist_px = (radius_map(shape, circle) - 1.0) * circle.radius_px
    far = ok & (dist_px > 150)
    return far if far.sum() >= 100 else ok & (dist_px > 40)


def background(
    image: np.ndarray,
    circle: Circle,
    rows_ok: np.ndarray | None = None,
    hot_threshold_dn: float = 10.0,
    black_dn: float | None = None,
    border_px: int = FRAME_BORDER_PX,
) -> dict:
    """Sky statistics of a frame ``(H, W)`` (DN), over :func:`sky_pixels` (flagged rows and the frame's border
    left out): ``dark_dn`` the median sky beyond 150 px from the limb, ``noise_dn`` the standard deviation of its
    high-pass (pixel minus its 5 x 5 median, clipped at the hot threshold), ``hot_pixels`` the sky pixels above
    their 5 x 5 median by more than ``hot_threshold_dn``, and ``halo_dn`` the mean light in the rings of
    :data:`HALO_RINGS_PX` above the reference level ``reference_dn``: the camera's black level ``black_dn`` when
    given (all the stray light, the veil included), else ``dark_dn`` (the excess over the far sky); with
    ``halo_fraction`` each ring's light over the disk's 99th-percentile level (above the same reference), and
    ``halo_profile`` the same fraction in the finer bins of :data:`HALO_PROFILE_EDGES_PX` (``distance_px``: the
    bins' mean distances)."""
    from scipy.ndimage import median_filter

    img = np.asarray(image, dtype=np.float64)
    ok = sky_pixels(img.shape, rows_ok, border_px)
    dist_px = (radius_map(img.shape, circle) - 1.0) * circle.radius_px
    far = dark_sky_mask(img.shape, circle, rows_ok, border_px)
    dark = float(np.median(img[far])) if far.any() else float("nan")
    ref = dark if black_dn is None else float(black_dn)
    hp = img - median_filter(img, size=5, mode="nearest")
    sky = ok & (dist_px > 20)
    hot = sky & (hp > hot_threshold_dn)
    quiet = hp[sky & (np.abs(hp) <= hot_threshold_dn)]
    disk = float(np.percentile(img[ok & (dist_px < -10)], 99)) if np.any(ok & (dist_px < -10)) else float("nan")
    halo = {}
    for lo, hi in HALO_RINGS_PX:
        sel = ok & (dist_px > lo) & (dist_px <= hi)
        halo[f"{lo}-{hi if hi < 10_000 else 'inf'}"] = float(img[sel].mean() - ref) if sel.any() else None
    level = disk - ref if np.isfinite(disk) else float("nan")
    dist, frac = [], []
    for lo, hi in zip(HALO_PROFILE_EDGES_PX[:-1], HALO_PROFILE_EDGES_PX[1:]):
        sel = ok & (dist_px > lo) & (dist_px <= hi)
        if sel.sum() >= 20:
            dist.append(float(dist_px[sel].mean()))
            frac.append(float((img[sel].mean() - ref) / level))
    return {
        "dark_dn": dark,
        "reference_dn": ref,
        "reference_is": "dark_dn (the far sky)" if black_dn is None else "the camera's black level",
        "noise_dn": float(quiet.std()) if quiet.size else float("nan"),
        "hot_pixels": int(hot.sum()),
        "sky_pixels": int(sky.sum()),
        "halo_dn": halo,
        "halo_fraction": {k: (None if v is None or not np.isfinite(level) else v / level) for k, v in halo.items()},
        "halo_profile": {"distance_px": dist, "fraction": frac},
    }


def band_pass(image: np.ndarray, mask: np.ndarray, low_sigma_px: float = 1.0, high_sigma_px: float = 8.0):
    """The disk's detail between ``low_sigma_px`` and ``high_sigma_px`` (difference of mask-normalised Gaussians),
    divided by the shading (the wide Gaussian) so that it is a relative reflectance contrast; 0 off ``mask``."""
    from scipy.ndimage import gaussian_filter

    img = np.asarray(image, dtype=np.float64)
    m = mask.astype(np.float64)

    def smooth(s):
        return gaussian_filter(img * m, s) / np.maximum(gaussian_filter(m, s), 1e-6)

    fine, coarse = smooth(low_sigma_px), smooth(high_sigma_px)
    return np.where(mask, (fine - coarse) / np.maximum(coarse, 1e-9), 0.0)


def albedo_detail(real: np.ndarray, twin: np.ndarray, mask: np.ndarray, max_shift_px: int = 12) -> dict:
    """Band-pass rms of real and twin over ``mask`` and their normalised cross-correlation: at zero shift, and
    its maximum over integer shifts up to ``max_shift_px`` (the shift ``(dx, dy)`` of the twin that best matches:
    how far the map is misplaced, px)."""
    from scipy.ndimage import binary_erosion

    inner = binary_erosion(mask, iterations=max_shift_px + 2)
    a = band_pass(real, mask)
    b = band_pass(twin, mask)

    def ncc(x, y, sel):
        x, y = x[sel], y[sel]
        x, y = x - x.mean(), y - y.mean()
        return float(np.sum(x * y) / np.sqrt(np.sum(x * x) * np.sum(y * y)))

    best = (-2.0, 0, 0)
    for dy in range(-max_shift_px, max_shift_px + 1, 1):
        for dx in range(-max_shift_px, max_shift_px + 1, 1):
            sb = np.roll(b, (dy, dx), axis=(0, 1))
            c = ncc(a, sb, inner)
            if c > best[0]:
                best = (c, dx, dy)
    return {
        "band_pass_rms_real": float(a[inner].std()),
        "band_pass_rms_twin": float(b[inner].std()),
        "ncc_zero_shift": ncc(a, b, inner),
        "ncc_best": best[0],
        "best_shift_px": [best[1], best[2]],
        "pixels": int(inner.sum()),
    }
