"""The ``paper-basilisk`` mode: Basilisk's camera corruptions, reproduced exactly, on an 8-bit tone-mapped image.

This exists so that the paper's noise parameters (Tables 6 and 7) mean here what they meant there; the physical
detector is :mod:`marsopnav.renderer.sensor`. Source: Basilisk's camera module,
``src/simulation/sensors/camera/camera.cpp`` (``Camera::applyFilters``), as REFERENCE section 2 reads it, checked
against the ``bsk`` 2.12.1 wheel for Linux.

Input: an 8-bit image, grey ``(H, W)`` or BGR ``(H, W, 3)``, indexed ``image[j, i]`` (row ``j``, column ``i``).
Steps, in Basilisk's order, each skipped when its parameter is 0:

1. ``gaussian`` g: integer noise of sigma ``2 g`` DN, independent per channel and pixel, added with saturation to
   0..255; then every value ``<= 6 g`` is set to 0 over the whole image (OpenCV ``THRESH_TOZERO``).
2. ``blur`` b: normalized box blur of size ``round(b)`` (half away from zero), an even size bumped to the next odd one
   (2 -> 3, and 0 -> 1, an identity), border reflect-101.
3. ``dark_current`` D: a constant ``rint(15 D)`` DN added with saturation (Basilisk adds a zero-sigma "Gaussian").
4. (Basilisk's HSV and BGR adjustments: not reproduced; they are zero in the paper.)
5. ``hot_dead`` p: ``int(W H p 2e-5)`` (in float32, as Basilisk computes it) dead pixels set to 0, then as many hot
   pixels set to 255 on every channel. Positions come from OpenCV's default ``cv::RNG`` (state ``0xffffffff``,
   multiply-with-carry), emulated here bit for bit, so they are Basilisk's own positions and the same in every frame
   (and in every camera). Each position draws the column first, then the row: Basilisk passes
   ``rng.uniform(0, rows), rng.uniform(0, cols)`` as two arguments, whose evaluation order C++ leaves open; GCC
   evaluates them right to left (verified on the Linux wheel). Positions may repeat, and a hot pixel may land on a
   dead one.
6. ``cosmic_rays`` N: ``n = round(N)`` tries, each drawing a 1-px white line (8-connected) with probability
   ``1 - 1/n^2`` from a random point ``(x, y)`` to ``(x + dx, y + dy)``, ``dx, dy`` integers in ``[-25, 24]``.

Known quirks, kept on purpose (this mode reproduces Basilisk, it does not fix it):

* ``cosmic_rays`` between 0.5 and 1.5 rounds to 1 try with probability ``1 - 1/1 = 0``: **no ray at all**, so the
  paper's Table 7 value 1 means "no cosmic rays"; N = 2 gives 2 tries at 3/4, about 1.5 rays a frame.
* The threshold of step 1 zeroes *every* value ``<= 6 g``, signal included: with g = 2 all pixels up to 12 DN go
  black, which erases the faint limb and terminator, not only the noise of the black sky.
* The ray's start ``x`` is drawn over the number of *rows* but used as a column (and ``y`` the other way round): on
  a non-square image rays start only in the first ``H`` columns and ``W`` rows.
* Hot and dead pixels are the same for every camera (a fixed seed, not a per-sensor serial).
* Basilisk seeds each ray from the simulation time plus the wall clock, so its rays are not reproducible; here the
  rays and the Gaussian noise come from the ``numpy.random.Generator`` passed in, so a seed fixes the whole frame.
  The noise has Basilisk's distribution (OpenCV ``randn`` rounded to integers), not its exact draws.
* Basilisk always works on three channels (a grey PNG is read as three equal channels that then get independent
  noise); a grey input here is treated as one channel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from marsopnav.scenes.errors import UserInputError

#: Basilisk's scale factors (camera.cpp): noise sigma per unit of ``gaussian``, the threshold per unit, the dark
#: offset per unit of ``dark_current``, the hot/dead fraction per unit of ``hot_dead``, the ray's offset range.
GAUSSIAN_SIGMA_PER_UNIT = 2.0
THRESHOLD_PER_UNIT = 6.0
DARK_DN_PER_UNIT = 15.0
HOT_DEAD_FRACTION_PER_UNIT = 0.00002
COSMIC_RAY_MAX_SIZE_PX = 50


class BasiliskError(UserInputError):
    """A bad ``paper-basilisk`` parameter or input; the message names the key and the value."""


@dataclass(frozen=True)
class BasiliskParams:
    """The paper's noise parameters (Basilisk's camera module fields ``gaussian``, ``blurParam``, ``darkCurrent``,
    ``saltPepper``, ``cosmicRays``). Defaults are all off; the paper's Table 7 is ``(2, 3, 1, 0.5, 1)``."""

    gaussian: float = 0.0
    blur: float = 0.0
    dark_current: float = 0.0
    hot_dead: float = 0.0
    cosmic_rays: float = 0.0

    def validate(self) -> BasiliskParams:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
                raise BasiliskError(f"sensor.{f.name} = {v!r}: expected a finite number")
            if v < 0:
                raise BasiliskError(f"sensor.{f.name} = {v!r}: must not be negative (0 turns the step off)")
        return self

    @classmethod
    def from_dict(cls, table: dict) -> BasiliskParams:
        """From a ``[sensor]`` table with ``mode = "basilisk"`` (e.g. the ``paper-basilisk`` preset)."""
        table = dict(table)
        mode = table.pop("mode", "basilisk")
        if mode != "basilisk":
            raise BasiliskError(f'sensor.mode = {mode!r}: the Basilisk corruptions need mode = "basilisk"')
        names = {f.name for f in fields(cls)}
        for key in table:
            if key not in names:
                raise BasiliskError(
                    f'sensor.{key} = {table[key]!r}: unknown key for mode "basilisk"; expected one of {sorted(names)}'
                )
        cls(**table).validate()  # before converting: "3" is not a number
        return cls(**{k: float(v) for k, v in table.items()})


class CvRng:
    """OpenCV's ``cv::RNG``: a 64-bit multiply-with-carry generator (``state = low32(state) * 4164903690 +
    high32(state)``, output ``low32(state)``), with ``uniform(a, b) = a + next() % (b - a)`` for integers.
    The default constructor's state is ``0xffffffff``."""

    _COEFF = 4164903690
    _MASK32 = 0xFFFFFFFF
    _MASK64 = 0xFFFFFFFFFFFFFFFF

    def __init__(self, state: int = 0xFFFFFFFF):
        self.state = int(state) & self._MASK64 or 0xFFFFFFFF

    def next(self) -> int:
        self.state = ((self.state & self._MASK32) * self._COEFF + (self.state >> 32)) & self._MASK64
        return self.state & self._MASK32

    def uniform(self, a: int, b: int) -> int:
        """An integer in ``[a, b)``."""
        return a if a == b else a + self.next() % (b - a)


def _check_image(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise BasiliskError(
            f"the paper-basilisk mode needs an 8-bit grey (H, W) or BGR (H, W, 3) image, got {img.dtype} {img.shape}"
        )
    return img


def gaussian_noise(image: np.ndarray, gaussian: float, rng: np.random.Generator) -> np.ndarray:
    """Step 1: ``+ rint(N(0, 2 g))`` per channel with saturation, then values ``<= 6 g`` set to 0."""
    img = _check_image(image)
    noise = np.rint(rng.normal(0.0, GAUSSIAN_SIGMA_PER_UNIT * gaussian, img.shape))
    noisy = np.clip(img.astype(np.int32) + np.clip(noise, -32768, 32767).astype(np.int32), 0, 255)
    return np.where(noisy > THRESHOLD_PER_UNIT * gaussian, noisy, 0).astype(np.uint8)


def blur_size_px(blur: float) -> int:
    """Step 2's box size: ``round(b)`` half away from zero, an even size bumped to the next odd one."""
    size = int(math.floor(blur + 0.5))
    return size + 1 if size % 2 == 0 else size


def box_blur(image: np.ndarray, blur: float) -> np.ndarray:
    """Step 2: OpenCV's normalized box blur of :func:`blur_size_px`, border reflect-101."""
    import cv2

    img = _check_image(image)
    k = blur_size_px(blur)
    return cv2.blur(img, (k, k), borderType=cv2.BORDER_REFLECT_101)


def dark_offset(image: np.ndarray, dark_current: float) -> np.ndarray:
    """Step 3: ``+ rint(15 D)`` DN with saturation (ties to even, like OpenCV's ``cvRound``)."""
    img = _check_image(image)
    return np.clip(img.astype(np.int32) + int(np.rint(DARK_DN_PER_UNIT * dark_current)), 0, 255).astype(np.uint8)


def hot_dead_count(shape: tuple[int, int], hot_dead: float) -> int:
    """Number of dead (and of hot) pixels: ``int(float32(H) float32(W) float32(p 2e-5))``."""
    h, w = shape[:2]
    return int(np.float32(h) * np.float32(w) * np.float32(hot_dead * HOT_DEAD_FRACTION_PER_UNIT))


def hot_dead_positions(shape: tuple[int, int], hot_dead: float) -> tuple[np.ndarray, np.ndarray]:
    """Basilisk's dead and hot pixel positions, each ``(n, 2)`` integer ``(row j, column i)``, in drawing order."""
    h, w = shape[:2]
    n = hot_dead_count(shape, hot_dead)
    rng = CvRng()
    pts = []
    for _ in range(2 * n):
        col = rng.uniform(0, w)
        row = rng.uniform(0, h)
        pts.append((row, col))
    pts = np.array(pts, dtype=np.int64).reshape(-1, 2)
    return pts[:n], pts[n:]


def hot_dead_pixels(image: np.ndarray, hot_dead: float) -> np.ndarray:
    """Step 5: dead pixels to 0, then hot pixels to 255 (all channels), at :func:`hot_dead_positions`."""
    img = _check_image(image).copy()
    dead, hot = hot_dead_positions(img.shape, hot_dead)
    img[dead[:, 0], dead[:, 1]] = 0
    img[hot[:, 0], hot[:, 1]] = 255
    return img


def cosmic_ray_tries(cosmic_rays: float) -> int:
    """Step 6's number of tries, ``round(N)`` half away from zero."""
    return int(math.floor(cosmic_rays + 0.5))


def cosmic_ray_lines(image: np.ndarray, cosmic_rays: float, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """Step 6: returns the image and the number of rays drawn."""
    import cv2

    img = _check_image(image).copy()
    n = cosmic_ray_tries(cosmic_rays)
    if n == 0:
        return img, 0
    h, w = img.shape[:2]
    threshold = np.float32(1.0 / n**2)
    half = COSMIC_RAY_MAX_SIZE_PX // 2
    colour = 255 if img.ndim == 2 else (255, 255, 255)
    drawn = 0
    for _ in range(n):
        if np.float32(rng.random()) > threshold:
            x = int(rng.integers(0, h))  # Basilisk draws the point's x over the rows (module docstring)
            y = int(rng.integers(0, w))
            dx, dy = (int(v) for v in rng.integers(-half, half, 2))
            cv2.line(img, (x, y), (x + dx, y + dy), colour, 1, cv2.LINE_8)
            drawn += 1
    return img, drawn


def corrupt(image: np.ndarray, params: BasiliskParams, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Apply the ``paper-basilisk`` corruptions (module docstring) in Basilisk's order; returns the uint8 image and
    ``info`` (``cosmic_rays`` drawn, ``hot_pixels`` and ``dead_pixels`` placed, ``blur_size_px``)."""
    params.validate()
    img = _check_image(image).copy()
    if params.gaussian > 0:
        img = gaussian_noise(img, params.gaussian, rng)
    if params.blur > 0:
        img = box_blur(img, params.blur)
    if params.dark_current > 0:
        img = dark_offset(img, params.dark_current)
    n_hot_dead = 0
    if params.hot_dead > 0:
        img = hot_dead_pixels(img, params.hot_dead)
        n_hot_dead = hot_dead_count(img.shape, params.hot_dead)
    rays = 0
    if params.cosmic_rays > 0:
        img, rays = cosmic_ray_lines(img, params.cosmic_rays, rng)
    info = {
        "cosmic_rays": rays,
        "hot_pixels": n_hot_dead,
        "dead_pixels": n_hot_dead,
        "blur_size_px": blur_size_px(params.blur) if params.blur > 0 else 0,
    }
    return img, info
