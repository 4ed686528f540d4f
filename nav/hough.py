"""CAD circles from OpenCV's Hough circle transform, with Basilisk's flight-software settings or a tuned set.

Images are indexed ``image[row, column]``; circle centres come back in the pixel convention of
:mod:`marsopnav.scenes.frames` (OpenCV's pixel centres sit at integer coordinates too).

``basilisk`` reproduces Basilisk's ``houghCircles`` module as the paper ran it (``BSK_OpNavFsw.py``
``SetImageProcessing``: expected circles 1, Canny 200, votes 25, minimum distance 50, minimum radius 20, blur 9,
dp 1): grey image -> ``threshold(15, 255, THRESH_BINARY_INV)`` -> ``blur(9 x 9)`` box filter ->
``HoughCircles(HOUGH_GRADIENT, dp, minDist, Canny, votes, minRadius, maxRadius = 0)``; the first circle is kept.
Its binary mask holds the whole lit crescent, so the terminator pulls the circle in at large phase angles.

``tuned``: the image is smoothed with a Gaussian, the Hough accumulator runs at a fine ``dp`` on the grey image
(no binary mask, Canny's threshold from Otsu's level) and the circle is refined by a least-squares fit to the
Canny edge points within 3 px of it whose outward normal faces the Sun (the terminator's edges are left out).

Covariance: both sets report ``sigma_px^2 I`` (``HoughOptions.sigma_px``) on (x, y, radius). Basilisk's module
reports ``noiseSF votes / voteThresh`` px^2 on each instead (``houghCircles.cpp``, the accumulator count of the
circle, ``noiseSF = 1`` in the paper's flight software); OpenCV's Python binding returns no vote counts, so
:func:`hough_votes` counts them again the way OpenCV's radius estimate does: the Canny edge pixels of the image
Hough saw (thresholds ``Canny / 2, Canny``) within half a pixel of the circle (measured within about 5 % of
Basilisk's own counts on the reference frames, ``bench/nav.py --peer``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from marsopnav.scenes.errors import UserInputError


class NavOptionsError(UserInputError):
    """An option of a navigation component that is impossible."""


@dataclass(frozen=True)
class HoughOptions:
    """Settings of :func:`hough_circle`; :data:`HOUGH_SETS` names the two shipped sets."""

    name: str = "basilisk"
    binary_threshold_dn: float | None = 15.0
    blur_px: int = 9
    gaussian_sigma_px: float = 0.0
    dp: float = 1.0
    min_dist_px: float = 50.0
    canny: float | None = 200.0
    votes: int = 25
    min_radius_px: int = 20
    max_radius_px: int = 0
    refine: bool = False
    sigma_px: float = 2.0

    def check(self) -> HoughOptions:
        for key in ("dp", "min_dist_px", "sigma_px"):
            if not getattr(self, key) > 0:
                raise NavOptionsError(f"HoughOptions.{key} = {getattr(self, key)} must be positive")
        if self.blur_px < 0 or self.votes < 1 or self.min_radius_px < 0 or self.max_radius_px < 0:
            raise NavOptionsError("HoughOptions: blur_px, min_radius_px, max_radius_px must be >= 0 and votes >= 1")
        return self


HOUGH_SETS: dict[str, HoughOptions] = {
    "basilisk": HoughOptions(),
    "tuned": HoughOptions(
        name="tuned",
        binary_threshold_dn=None,
        blur_px=0,
        gaussian_sigma_px=1.5,
        dp=1.0,
        min_dist_px=1000.0,
        canny=None,
        votes=30,
        min_radius_px=8,
        refine=True,
        sigma_px=0.7,
    ),
}


def hough_options(name: str) -> HoughOptions:
    """One of :data:`HOUGH_SETS` by name (``basilisk`` or ``tuned``)."""
    try:
        return HOUGH_SETS[name]
    except KeyError:
        raise NavOptionsError(f"unknown Hough set {name!r}; expected one of {', '.join(HOUGH_SETS)}") from None


def to_gray8(image: np.ndarray) -> np.ndarray:
    """An 8-bit grey image: uint8 as is (colour averaged as OpenCV's BGR2GRAY does), other types scaled so the
    99.9th percentile maps to 255 (a physical sensor's DN or e-/s)."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.dtype == np.uint8 else img.mean(axis=2)
    if img.dtype == np.uint8:
        return img
    f = img.astype(np.float64)
    f = f - np.percentile(f, 1.0)
    top = np.percentile(f, 99.9)
    return np.clip(255.0 * f / top if top > 0 else f, 0, 255).astype(np.uint8)


def hough_circle(
    image: np.ndarray, options: HoughOptions = HOUGH_SETS["basilisk"], sun_direction_image: np.ndarray | None = None
) -> np.ndarray | None:
    """The strongest circle ``(x, y, radius)`` px of ``image`` ``(H, W)`` (or ``(H, W, 3)``), or None.

    ``sun_direction_image`` (unit 2-vector, +x right, +y down: the Sun's direction projected into the image) lets
    the ``refine`` step keep only lit-limb edges; without it every edge near the circle is used.
    """
    work, canny = _hough_input(image, options)
    circles = cv2.HoughCircles(
        work,
        cv2.HOUGH_GRADIENT,
        options.dp,
        options.min_dist_px,
        param1=canny,
        param2=options.votes,
        minRadius=options.min_radius_px,
        maxRadius=options.max_radius_px,
    )
    if circles is None or len(circles[0]) == 0:
        return None
    circle = np.asarray(circles[0][0], dtype=float)
    if options.refine:
        circle = _refine(work, circle, canny, sun_direction_image)
    return circle


def _hough_input(image: np.ndarray, options: HoughOptions) -> tuple[np.ndarray, float]:
    """The 8-bit image OpenCV's Hough transform is given (thresholded and blurred per ``options``) and its Canny
    threshold."""
    options.check()
    gray = to_gray8(image)
    if options.binary_threshold_dn is not None:
        _, work = cv2.threshold(gray, options.binary_threshold_dn, 255, cv2.THRESH_BINARY_INV)
    else:
        work = gray
    if options.gaussian_sigma_px > 0:
        work = cv2.GaussianBlur(work, (0, 0), options.gaussian_sigma_px)
    if options.blur_px > 0:
        work = cv2.blur(work, (options.blur_px, options.blur_px))
    canny = options.canny
    if canny is None:
        otsu, _ = cv2.threshold(work, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        canny = float(max(2.0 * otsu, 20.0))
    return work, canny


def hough_votes(image: np.ndarray, circle: np.ndarray, options: HoughOptions = HOUGH_SETS["basilisk"]) -> int:
    """The accumulator votes of ``circle`` ``(x, y, radius)`` px found in ``image`` with ``options``: the Canny
    edge pixels within 0.5 px of it (module docstring)."""
    work, canny = _hough_input(image, options)
    rows, cols = np.nonzero(cv2.Canny(work, max(canny / 2.0, 1.0), canny))
    dist = np.hypot(cols - float(circle[0]), rows - float(circle[1]))
    return int(np.count_nonzero(np.abs(dist - float(circle[2])) <= 0.5))


def _refine(work: np.ndarray, circle: np.ndarray, canny: float, sun_xy: np.ndarray | None) -> np.ndarray:
    """Algebraic (Kasa) least-squares circle through the Canny edges within 3 px of ``circle`` facing the Sun."""
    edges = cv2.Canny(work, canny / 2.0, canny)
    rows, cols = np.nonzero(edges)
    pts = np.column_stack([cols, rows]).astype(float)
    rel = pts - circle[:2]
    dist = np.linalg.norm(rel, axis=1)
    keep = np.abs(dist - circle[2]) < 3.0
    if sun_xy is not None and np.linalg.norm(sun_xy) > 1e-6:
        s = np.asarray(sun_xy, dtype=float) / np.linalg.norm(sun_xy)
        keep &= (rel @ s) / np.maximum(dist, 1e-9) > 0.2
    if np.count_nonzero(keep) < 10:
        return circle
    p = pts[keep]
    a = np.column_stack([2 * p[:, 0], 2 * p[:, 1], np.ones(len(p))])
    b = np.sum(p * p, axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    r2 = sol[2] + sol[0] ** 2 + sol[1] ** 2
    if not r2 > 0:
        return circle
    return np.array([sol[0], sol[1], np.sqrt(r2)])


def with_overrides(options: HoughOptions, **kw) -> HoughOptions:
    """A copy of ``options`` with some fields replaced, validated."""
    return replace(options, **kw).check()
