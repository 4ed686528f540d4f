"""The lit limb as the twin measures it: the best circle through limb points, and the edge's spread.

The limb points themselves come from the navigation layer's limb method (:func:`marsopnav.nav.limb.lit_limb_points`,
sub-pixel, terminator rejected); this module adds what comparing a real frame with its twin needs:

* :func:`fit_circle`: the least-squares circle through limb points (Kasa's algebraic fit, then Gauss-Newton on the
  geometric distances), the ``limb_circle_px`` of ``twin.json``;
* :func:`edge_scans`: the intensity along rays from the disk's centre across the lit limb, each fitted with a
  Gaussian-blurred step (:func:`edge_model`), giving the edge's 10-90 % width. A scan counts only where the edge
  has sky beyond it inside the frame (not the frame's border cutting the disk) and a contrast of at least
  ``min_contrast`` of the disk's (a terminator or unlit limb has less).

Pixel conventions are those of :mod:`marsopnav.scenes.frames` (pixel centres at integer ``(x, y)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marsopnav.scenes.errors import UserInputError


class LimbError(UserInputError):
    """No usable lit limb in the frame (too few edge points, no disk)."""


@dataclass(frozen=True)
class EdgeOptions:
    """Options of :func:`edge_scans`: ``step_px`` profile sampling; ``inner_fraction``, ``outer_fraction`` the scan's
    range in units of the circle's radius; ``min_contrast`` the edge's contrast, as a fraction of the disk's
    (99th percentile over 5th), below which a scan is a terminator or unlit; ``edge_margin_px`` the frame border
    a scan may not cross."""

    step_px: float = 0.25
    inner_fraction: float = 0.75
    outer_fraction: float = 1.25
    min_contrast: float = 0.35
    edge_margin_px: float = 3.0

    def __post_init__(self):
        if not 0 < self.step_px <= 1 or not 0 < self.inner_fraction < 1 < self.outer_fraction:
            raise UserInputError(f"EdgeOptions: bad scan settings {self}")
        if not 0 < self.min_contrast < 1 or self.edge_margin_px < 0:
            raise UserInputError(f"EdgeOptions: bad thresholds {self}")


@dataclass(frozen=True)
class Circle:
    """A circle in the image (px) with the rms of the radial residuals of its fit and its standard deviations."""

    center_x_px: float
    center_y_px: float
    radius_px: float
    rms_px: float
    sigma_center_px: float = float("nan")
    sigma_radius_px: float = float("nan")
    points: int = 0

    def as_dict(self) -> dict:
        return {
            "center_x_px": self.center_x_px,
            "center_y_px": self.center_y_px,
            "radius_px": self.radius_px,
            "rms_px": self.rms_px,
            "sigma_center_px": self.sigma_center_px,
            "sigma_radius_px": self.sigma_radius_px,
            "points": self.points,
        }


def _circle_lsq(p: np.ndarray) -> np.ndarray:
    """Kasa's algebraic circle ``(cx, cy, r)`` through ``(N, 2)`` points, refined by Gauss-Newton on the geometric
    distances."""
    x, y = p[:, 0], p[:, 1]
    sol, *_ = np.linalg.lstsq(np.stack([x, y, np.ones_like(x)], axis=1), x * x + y * y, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    theta = np.array([cx, cy, np.sqrt(max(sol[2] + cx * cx + cy * cy, 1e-12))])
    for _ in range(20):
        dx, dy = x - theta[0], y - theta[1]
        d = np.hypot(dx, dy)
        jac = np.stack([-dx / d, -dy / d, -np.ones_like(d)], axis=1)
        step, *_ = np.linalg.lstsq(jac, -(d - theta[2]), rcond=None)
        theta = theta + step
        if np.max(np.abs(step)) < 1e-9:
            break
    return theta


def fit_circle(points_px: np.ndarray, clip_sigma: float = 3.0) -> Circle:
    """Least-squares circle through ``(N, 2)`` points (:func:`_circle_lsq`), points farther than ``clip_sigma``
    robust standard deviations (1.4826 x the median absolute residual) dropped until none is; the centre and
    radius standard deviations come from the residual rms and the Jacobian."""
    p = np.asarray(points_px, dtype=float)
    if p.shape[0] < 3:
        raise LimbError(f"a circle needs at least 3 limb points, got {p.shape[0]}")
    keep = np.ones(len(p), bool)
    for _ in range(10):
        theta = _circle_lsq(p[keep])
        res = np.hypot(p[:, 0] - theta[0], p[:, 1] - theta[1]) - theta[2]
        sig = 1.4826 * np.median(np.abs(res[keep]))
        new = np.abs(res) <= clip_sigma * max(sig, 1e-3)
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    q = p[keep]
    dx, dy = q[:, 0] - theta[0], q[:, 1] - theta[1]
    d = np.hypot(dx, dy)
    res = d - theta[2]
    rms = float(np.sqrt(np.mean(res**2)))
    jac = np.stack([-dx / d, -dy / d, -np.ones_like(d)], axis=1)
    cov = np.linalg.pinv(jac.T @ jac) * float(np.sum(res**2)) / max(len(q) - 3, 1)
    return Circle(
        float(theta[0]),
        float(theta[1]),
        float(theta[2]),
        rms,
        float(np.sqrt(0.5 * (cov[0, 0] + cov[1, 1]))),
        float(np.sqrt(cov[2, 2])),
        int(keep.sum()),
    )


def edge_model(
    offset_px: np.ndarray, edge_px: float, sigma_px: float, inner: float, outer: float, slope_per_px: float
) -> np.ndarray:
    """A blurred limb along a scan: a step at ``edge_px`` from ``inner`` (rising inwards by ``slope_per_px``) to
    ``outer``, convolved with a Gaussian of ``sigma_px`` (so its 10-90 % width is ``2.563 sigma_px``)."""
    from scipy.special import erfc

    t = np.asarray(offset_px, dtype=float) - edge_px
    return outer + (inner - outer - slope_per_px * np.minimum(t, 0.0)) * 0.5 * erfc(t / (np.sqrt(2.0) * sigma_px))


#: 10-90 % width of a Gaussian-blurred step, in units of its sigma: 2 x 1.28155 (the 90 % normal quantile).
WIDTH_10_90_PER_SIGMA = 2.5631


def fit_edge(offset_px: np.ndarray, values: np.ndarray) -> np.ndarray | None:
    """Least-squares :func:`edge_model` parameters ``(edge_px, sigma_px, inner, outer, slope_per_px)`` of one
    profile (NaN samples ignored), or None when the fit fails."""
    from scipy.optimize import least_squares

    ok = np.isfinite(values)
    x, y = offset_px[ok], values[ok]
    if len(x) < 12:
        return None
    inner0 = float(np.median(y[x < -6])) if np.any(x < -6) else float(y.max())
    outer0 = float(np.median(y[x > 6])) if np.any(x > 6) else float(y.min())
    p0 = np.array([0.0, 2.0, inner0, outer0, 0.0])
    try:
        sol = least_squares(lambda p: edge_model(x, *p) - y, p0, method="lm", x_scale=[1, 1, 10, 10, 0.1])
    except (ValueError, RuntimeError):
        return None
    p = sol.x
    if not (sol.success and abs(p[0]) < 8 and 0.05 < p[1] < 20 and p[2] > p[3]):
        return None
    return p


def edge_scans(
    image: np.ndarray,
    circle: Circle,
    angles: np.ndarray,
    opts: EdgeOptions = EdgeOptions(),
    disk_dn: float | None = None,
    sky_dn: float | None = None,
):
    """Edge measurements along rays from ``circle``'s centre: per angle, ``(r_edge, width_10_90, inner, outer,
    profile)`` for a sharp edge with sky beyond it, ``("low", k)`` for a faint or unlit one, None for no edge."""
    from scipy.ndimage import map_coordinates

    sky_dn = float(np.percentile(image, 5)) if sky_dn is None else sky_dn
    disk_dn = float(np.percentile(image, 99)) if disk_dn is None else disk_dn
    h, w = image.shape
    r = np.arange(opts.inner_fraction * circle.radius_px, opts.outer_fraction * circle.radius_px, opts.step_px)
    ca, sa = np.cos(angles), np.sin(angles)
    xs = circle.center_x_px + ca[:, None] * r[None, :]
    ys = circle.center_y_px + sa[:, None] * r[None, :]
    inside = (
        (xs >= opts.edge_margin_px)
        & (xs <= w - 1 - opts.edge_margin_px)
        & (ys >= opts.edge_margin_px)
        & (ys <= h - 1 - opts.edge_margin_px)
    )
    prof = map_coordinates(image, [ys.ravel(), xs.ravel()], order=1, mode="nearest").reshape(xs.shape)
    prof = np.where(inside, prof, np.nan)
    half = int(round(20.0 / opts.step_px))
    offsets = np.arange(-half, half + 1) * opts.step_px
    sky_span = int(round(15.0 / opts.step_px))
    contrast = disk_dn - sky_dn
    box = np.ones(9) / 9
    out = []
    for k in range(len(angles)):
        p = prof[k]
        valid = np.isfinite(p)
        smooth = np.convolve(np.where(valid, p, 0.0), box, mode="same") / np.maximum(
            np.convolve(valid.astype(float), box, mode="same"), 1e-9
        )
        smooth = np.where(valid, smooth, np.nan)
        bright = np.nonzero(smooth > sky_dn + 0.5 * contrast)[0]
        if len(bright) == 0:
            out.append(("low", k))
            continue
        last = int(bright[-1])
        # The edge must have sky beyond it inside the frame (not the frame's own edge cutting the disk).
        if last + sky_span >= len(p) or not valid[last : last + sky_span].all():
            out.append(None)
            continue
        lo, hi = max(last - half, 0), min(last + half + 1, len(p))
        seg_r = (np.arange(lo, hi) - last) * opts.step_px
        fit = fit_edge(seg_r, p[lo:hi])
        if fit is None:
            out.append(None)
            continue
        edge_idx = last + fit[0] / opts.step_px
        inner, outer = float(fit[2]), float(fit[3])
        if inner - outer < opts.min_contrast * contrast or outer > sky_dn + 0.25 * contrast:
            out.append(("low", k))
            continue
        r_edge = float(np.interp(edge_idx, np.arange(len(r)), r))
        seg = np.interp(edge_idx + offsets / opts.step_px, np.arange(len(p)), p, left=np.nan, right=np.nan)
        out.append((r_edge, float(WIDTH_10_90_PER_SIGMA * fit[1]), inner, outer, seg))
    return out, offsets
