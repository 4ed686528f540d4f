"""The detector: photo-electron rate image in, digital-number image out (EMVA 1288 linear model).

Everything here is a pure function of NumPy arrays, a :class:`SensorParams` and a ``numpy.random.Generator``
passed in by the caller; nothing reads files except :func:`load_preset` / :func:`list_presets`, which read the
TOML presets shipped in ``marsopnav.renderer.presets``.

Conventions
-----------
* Images are ``(H, W)`` arrays indexed ``image[j, i]`` (row ``j`` along +y, column ``i`` along +x), pixel
  ``(i, j)`` centred at ``(x, y) = (i, j)`` (:mod:`marsopnav.scenes.frames`). A *column* is ``image[:, i]``;
  blooming runs along it (the CCD / CMOS readout column direction is taken to be +y).
* Charges are in electrons (e-), signals out of the ADC in digital numbers (DN), times in seconds, temperatures
  in degrees Celsius. ``gain_e_per_dn`` is the inverse of EMVA 1288's system gain ``K`` (DN/e-).

Signal chain (REFERENCE section 5; EMVA 1288 Release 4.0 Linear, section 2; Janesick, *Photon Transfer*, 2007):

1. mean photo-electrons ``mu_e = rate * t * PRNU``;
2. shot noise: a Poisson draw *on* that mean (never added to it), and thermal electrons drawn as Poisson with
   their own mean ``mu_I(T) * f_hot * t`` (never a draw scaled by ``t``). The two are independent Poisson variables,
   so one draw with the summed mean is the same distribution (additivity of the Poisson law); that is what is done,
   at half the cost;
3. + DSNU (additive fixed pattern, e-);
4. + cosmic-ray charge (tracks, see :func:`draw_cosmic_rays`);
5. + read noise (Gaussian, e- rms);
6. full-well clip, with optional blooming (excess charge spills up and down the column);
7. dead pixels hold no charge;
8. white balance, on a colour (Bayer) sensor: the charge signal of each site times its channel's gain
   (``white_balance_rgb``, R, G, B), as the per-channel programmable-gain amplifier of a colour camera's analogue
   front end scales the signal before the ADC (so read noise and shot noise scale with it, the black offset does
   not, and a gain above 1 can drive a site to the ADC's top code before its well is full);
9. response curve (``response_gamma``, a fitted camera property for a camera whose response is not published as
   linear): the signal ``s`` (e-, after the gains) becomes ``FW sign(s) (|s| / FW)^gamma`` with ``FW`` the full
   well, so the curve is scale-free (full well maps to full well) and dark noise stays two-sided; ``gamma = 1`` (the
   default) skips the step, bit for bit;
10. ``x 1 / gain_e_per_dn``, quantization by rounding to the nearest DN (``floor(v + 1/2)``; the rounding error
   is the uniform 1/12 DN^2 of EMVA 1288's model and the mean carries no half-DN bias), + black offset,
   clip to ``0 .. 2^bit_depth - 1``, ``uint16``.

No clipping at zero happens before the ADC: negative excursions of read noise survive into the DN image on top of
the black offset, so dark noise stays two-sided (the "clipping into uint8" bug of REFERENCE section 5).

Fixed patterns (PRNU, DSNU, hot and dead pixels) are drawn once from ``serial`` by :func:`fixed_pattern`,
independently of the per-frame generator, so a sensor keeps its pattern in every frame.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from dataclasses import dataclass
from importlib import resources

import numpy as np

from marsopnav.scenes.errors import UserInputError

#: Euler-Mascheroni constant plus ln 2: the mean of the standard Moyal distribution.
_MOYAL_MEAN_STANDARD = 0.5772156649015329 + math.log(2.0)
#: Moyal scale over most probable value of the cosmic-ray deposit per um. Generic: it gives a most probable
#: deposit of ``cosmic_ray_e_per_um / 1.32`` (76 e-/um for the default mean 100 e-/um), close to the most probable
#: ionization of a minimum-ionizing particle in ~10 um of silicon (about 70-80 e-/um, Bichsel 1988, Rev. Mod. Phys.
#: 60, 663), with a long upper tail.
_MOYAL_WIDTH_OVER_MODE = 0.25
#: Sub-samples per pixel of projected track length when rasterizing cosmic rays.
_TRACK_SAMPLES_PER_PX = 8
#: Below this uniform mean (e-) a Poisson image is drawn as a Poisson total scattered over the pixels (exact for a
#: Poisson process); above it numpy's per-pixel sampler is cheaper.
_SCATTER_MAX_MEAN_E = 2.0


class SensorError(UserInputError):
    """A bad sensor parameter or input; the message names the key (``sensor.NAME``) and the value."""


@dataclass(frozen=True)
class SensorParams:
    """Detector parameters. Defaults describe a generic 12-bit space CMOS (see ``presets/cmos-space.toml``).

    Field names are the ``[sensor]`` configuration keys.
    """

    #: Exposure time, s; ``None`` selects auto-exposure (:func:`auto_exposure`).
    exposure_s: float | None = None
    #: Auto-exposure target: fraction of full well reached by the brightest lit pixels.
    auto_exposure_fill: float = 0.8
    #: Percentile of the lit (non-zero) pixels' rates that auto-exposure puts at the target, so hot spots and single
    #: bright pixels do not rule it.
    auto_exposure_percentile: float = 99.9
    #: Longest exposure auto-exposure may choose, s (also its choice for an image with no lit pixel).
    auto_exposure_max_s: float = 1.0
    #: What ``auto_exposure_fill`` is a fraction of: ``"well"``, the raw sites' full well (a detector's view), or
    #: ``"output"``, the ADC's range above the black offset after the white-balance gains and the response curve (a
    #: camera's own auto-exposure, which meters its output). :func:`auto_exposure` gives both.
    auto_exposure_reference: str = "well"
    gain_e_per_dn: float = 3.5
    read_noise_e: float = 13.0
    full_well_e: float = 13500.0
    bit_depth: int = 12
    black_offset_dn: int = 64
    #: Mean dark current at ``dark_ref_temperature_c``, e-/s per pixel.
    dark_current_e_per_s: float = 125.0
    dark_ref_temperature_c: float = 25.0
    #: Temperature rise that doubles the dark current, C.
    dark_doubling_c: float = 7.0
    temperature_c: float = 20.0
    #: Dark-signal non-uniformity: rms of the additive fixed pattern, e-.
    dsnu_e: float = 5.0
    #: Photo-response non-uniformity: rms of the multiplicative fixed pattern (mean 1).
    prnu_fraction: float = 0.01
    hot_pixel_fraction: float = 1e-4
    #: Median dark-current multiple of a hot pixel (log-normal spread ``hot_pixel_sigma``).
    hot_pixel_dark_factor: float = 30.0
    hot_pixel_sigma: float = 0.7
    dead_pixel_fraction: float = 1e-5
    #: Particles crossing the detector plane per cm^2 per s.
    cosmic_ray_flux_per_cm2_s: float = 4.0
    pixel_pitch_um: float = 5.5
    #: Charge-collection depth, um: a track at incidence theta projects to ``depth tan(theta)``.
    pixel_depth_um: float = 10.0
    #: Mean ionization charge per um of track, e- (Moyal-distributed per track, see :func:`draw_cosmic_rays`).
    cosmic_ray_e_per_um: float = 100.0
    #: Excess charge above full well spills along the column instead of being lost.
    blooming: bool = True
    #: Per-channel gains (R, G, B) of a colour camera's analogue front end before the ADC (white balance); all 1 for
    #: a camera whose channel responses are modelled; unused (must be 1) on a monochrome sensor.
    white_balance_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    #: Exponent of the response curve before the ADC (module docstring, step 9); 1 is the linear EMVA 1288 sensor.
    response_gamma: float = 1.0
    #: Seed of this sensor's fixed patterns.
    serial: int = 0

    @property
    def max_dn(self) -> int:
        """Largest output value, ``2^bit_depth - 1``."""
        return (1 << int(self.bit_depth)) - 1

    def validate(self) -> SensorParams:
        """Raise :class:`SensorError` naming the first bad key and its value; return ``self`` when all are valid."""
        _validate(self)
        return self


def _bad(key: str, value, expected: str) -> SensorError:
    return SensorError(f"sensor.{key} = {value!r}: {expected}")


def _validate(p: SensorParams) -> None:
    def real(key):
        v = getattr(p, key)
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
            raise _bad(key, v, "expected a finite number")
        return float(v)

    def integer(key):
        v = getattr(p, key)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise _bad(key, v, "expected an integer")
        return int(v)

    def positive(key):
        if real(key) <= 0:
            raise _bad(key, getattr(p, key), "must be positive")

    def non_negative(key):
        if real(key) < 0:
            raise _bad(key, getattr(p, key), "must not be negative")

    def fraction(key, open_low=False):
        v = real(key)
        if v < 0 or v > 1 or (open_low and v == 0):
            raise _bad(key, getattr(p, key), "must be a fraction in " + ("(0, 1]" if open_low else "[0, 1]"))

    if p.exposure_s is not None:
        non_negative("exposure_s")
    fraction("auto_exposure_fill", open_low=True)
    v = real("auto_exposure_percentile")
    if not 0 < v <= 100:
        raise _bad("auto_exposure_percentile", p.auto_exposure_percentile, "must be a percentile in (0, 100]")
    positive("auto_exposure_max_s")
    if p.auto_exposure_reference not in AUTO_EXPOSURE_REFERENCES:
        raise _bad(
            "auto_exposure_reference",
            p.auto_exposure_reference,
            f"expected one of {', '.join(AUTO_EXPOSURE_REFERENCES)}",
        )
    positive("gain_e_per_dn")
    non_negative("read_noise_e")
    positive("full_well_e")
    if p.full_well_e <= p.read_noise_e:
        raise _bad("full_well_e", p.full_well_e, f"must exceed sensor.read_noise_e = {p.read_noise_e!r}")
    bits = integer("bit_depth")
    if not 8 <= bits <= 16:
        raise _bad("bit_depth", p.bit_depth, "must be an integer from 8 to 16")
    offset = integer("black_offset_dn")
    if not 0 <= offset < p.max_dn:
        raise _bad("black_offset_dn", p.black_offset_dn, f"must be in 0 .. {p.max_dn - 1} for {bits} bits")
    non_negative("dark_current_e_per_s")
    real("dark_ref_temperature_c")
    positive("dark_doubling_c")
    real("temperature_c")
    non_negative("dsnu_e")
    fraction("prnu_fraction")
    fraction("hot_pixel_fraction")
    non_negative("hot_pixel_dark_factor")
    non_negative("hot_pixel_sigma")
    fraction("dead_pixel_fraction")
    non_negative("cosmic_ray_flux_per_cm2_s")
    positive("pixel_pitch_um")
    non_negative("pixel_depth_um")
    non_negative("cosmic_ray_e_per_um")
    if not isinstance(p.blooming, (bool, np.bool_)):
        raise _bad("blooming", p.blooming, "expected true or false")
    if integer("serial") < 0:
        raise _bad("serial", p.serial, "must be a non-negative integer")
    if not 0.2 <= real("response_gamma") <= 5.0:
        raise _bad("response_gamma", p.response_gamma, "must be in [0.2, 5] (1: a linear response)")
    wb = p.white_balance_rgb
    if (
        not isinstance(wb, (tuple, list))
        or len(wb) != 3
        or not all(not isinstance(g, bool) and isinstance(g, (int, float)) and math.isfinite(g) and g > 0 for g in wb)
    ):
        raise _bad("white_balance_rgb", wb, "expected three positive gains [R, G, B]")


_FIELDS = {f.name for f in dataclasses.fields(SensorParams)}


def sensor_params_from_dict(table: dict) -> SensorParams:
    """A validated :class:`SensorParams` from a ``[sensor]`` table.

    ``preset = "NAME"`` starts from :func:`load_preset` and the other keys override it. Unknown keys, and the
    ``paper-basilisk`` mode (``mode = "basilisk"``, not a physical sensor: see
    :mod:`marsopnav.renderer.basilisk_camera`), raise :class:`SensorError`.
    """
    table = dict(table)
    name = table.pop("preset", None)
    if name is not None:
        table = {**load_preset(name), **table}
    mode = table.pop("mode", "physical")
    if mode != "physical":
        raise _bad(
            "mode",
            mode,
            'a physical sensor has mode "physical"; the "basilisk" mode is marsopnav.renderer.basilisk_camera',
        )
    unknown = sorted(set(table) - _FIELDS)
    if unknown:
        raise _bad(unknown[0], table[unknown[0]], f"unknown key; expected one of {sorted(_FIELDS)}")
    if isinstance(table.get("white_balance_rgb"), list):
        table["white_balance_rgb"] = tuple(table["white_balance_rgb"])
    return SensorParams(**table).validate()


def list_presets() -> list[str]:
    """Names of the shipped sensor presets (``renderer/presets/NAME.toml``)."""
    folder = resources.files("marsopnav.renderer.presets")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_preset(name: str) -> dict:
    """The ``[sensor]`` table of the preset ``name`` as a dict (keys as in :class:`SensorParams`, or the
    ``paper-basilisk`` mode's keys); a fresh copy of a cached read."""
    return dict(_load_preset(name))


@functools.lru_cache(maxsize=16)
def _load_preset(name: str) -> dict:
    names = list_presets()
    if name not in names:
        raise _bad("preset", name, f"unknown preset; expected one of {names}")
    text = resources.files("marsopnav.renderer.presets").joinpath(f"{name}.toml").read_text(encoding="utf-8")
    data = tomllib.loads(text)
    if "sensor" not in data:
        raise SensorError(f"preset {name!r} has no [sensor] table")
    return dict(data["sensor"])


@dataclass(frozen=True, eq=False)
class FixedPattern:
    """One sensor's fixed patterns, ``(H, W)`` read-only arrays.

    ``prnu``: multiplicative response (mean 1, rms ``prnu_fraction``); ``dsnu_e``: additive offset (mean 0, rms
    ``dsnu_e``); ``hot``: hot-pixel mask; ``dark_factor``: dark-current multiple per pixel (1 except hot pixels);
    ``dead``: dead-pixel mask.
    """

    prnu: np.ndarray
    dsnu_e: np.ndarray
    hot: np.ndarray
    dark_factor: np.ndarray
    dead: np.ndarray
    serial: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.prnu.shape

    @functools.cached_property
    def dead_index(self) -> np.ndarray:
        """Flat indices of the dead pixels (cheaper to assign through than the mask)."""
        return np.flatnonzero(self.dead)


def fixed_pattern(params: SensorParams, shape: tuple[int, int]) -> FixedPattern:
    """The fixed patterns of sensor ``params.serial`` for an image of ``shape`` (cached, deterministic).

    Each map has its own stream spawned from ``SeedSequence(serial)``, so changing one fraction leaves the other maps
    unchanged. The Gaussian PRNU and DSNU maps are standardized to exactly the configured mean and rms (a finite draw
    would miss them by about ``1 / sqrt(2 N)``), so the sensor's EMVA 1288 PRNU and DSNU equal its parameters. Hot and
    dead pixels are ``round(fraction N)`` distinct positions; a hot pixel's dark current is the mean times a
    log-normal factor of median ``hot_pixel_dark_factor`` and log-sigma ``hot_pixel_sigma``.
    """
    h, w = (int(shape[0]), int(shape[1]))
    return _fixed_pattern(
        int(params.serial),
        float(params.prnu_fraction),
        float(params.dsnu_e),
        float(params.hot_pixel_fraction),
        float(params.hot_pixel_dark_factor),
        float(params.hot_pixel_sigma),
        float(params.dead_pixel_fraction),
        h,
        w,
    )


@functools.lru_cache(maxsize=8)
def _fixed_pattern(serial, prnu_fraction, dsnu_e, hot_fraction, hot_factor, hot_sigma, dead_fraction, h, w):
    prnu_ss, dsnu_ss, hot_ss, dead_ss = np.random.SeedSequence(serial).spawn(4)
    n = h * w

    def standardized(ss):
        z = np.random.Generator(np.random.PCG64(ss)).standard_normal((h, w))
        std = z.std()
        return (z - z.mean()) / std if std > 0 else np.zeros_like(z)

    # A Gaussian response can only go negative beyond 1 / prnu_fraction sigmas; the clip guards absurd inputs.
    prnu = np.clip(1.0 + prnu_fraction * standardized(prnu_ss), 0.0, None).astype(np.float32)
    dsnu = (dsnu_e * standardized(dsnu_ss)).astype(np.float32)
    hot_rng = np.random.Generator(np.random.PCG64(hot_ss))
    hot_idx = hot_rng.choice(n, size=int(round(hot_fraction * n)), replace=False)
    hot = np.zeros(n, bool)
    hot[hot_idx] = True
    factor = np.ones(n, np.float32)
    if hot_idx.size:
        factor[hot_idx] = hot_rng.lognormal(np.log(max(hot_factor, 1e-300)), hot_sigma, hot_idx.size)
    dead_rng = np.random.Generator(np.random.PCG64(dead_ss))
    dead = np.zeros(n, bool)
    dead[dead_rng.choice(n, size=int(round(dead_fraction * n)), replace=False)] = True
    arrays = [prnu, dsnu, hot.reshape(h, w), factor.reshape(h, w), dead.reshape(h, w)]
    for a in arrays:
        a.flags.writeable = False
    return FixedPattern(*arrays, serial=serial)


def dark_current_at(params: SensorParams, temperature_c: float | None = None) -> float:
    """Mean dark current at ``temperature_c`` (default ``params.temperature_c``), e-/s per pixel.

    ``mu_I(T) = mu_I,ref 2^((T - T_ref) / T_d)`` (REFERENCE section 5; Janesick, *Photon Transfer*, 2007: the dark
    current of silicon doubles every 6-8 C near room temperature).
    """
    t_c = params.temperature_c if temperature_c is None else temperature_c
    return float(params.dark_current_e_per_s * 2.0 ** ((t_c - params.dark_ref_temperature_c) / params.dark_doubling_c))


#: The values of ``sensor.auto_exposure_reference``.
AUTO_EXPOSURE_REFERENCES = ("well", "output")


#: Sites below this fraction of the frame's brightest (its 99.99th percentile) are not metered by the
#: ``"output"`` auto-exposure: a stray-light veil or a halo's far wings light every site a little (the vmc preset's
#: veil spreads 12 % of the light over the whole frame), and metering them would make the exposure depend on how
#: much of the frame the disk fills.
AUTO_EXPOSURE_LIT_FLOOR = 0.05


def auto_exposure(rate_e_per_s: np.ndarray, params: SensorParams, cfa: str | None = None) -> float:
    """Exposure, s, that brings the brightest lit pixels to ``auto_exposure_fill`` of the reference level.

    ``rate_e_per_s`` is ``(H, W)`` (monochrome, or an RGGB mosaic when ``cfa = "rggb"``) or ``(H, W, 3)`` (R, G, B
    before the mosaic). "Brightest" is the ``auto_exposure_percentile`` of the lit sites, so a few hot spots do not
    rule. The dark current counts towards the fill.

    ``auto_exposure_reference = "well"``: the level is ``fill FW`` in raw charge, ``t = fill FW / (r_p + mu_I(T))``,
    ``r_p`` the percentile of the non-zero rates (of an ``(H, W, 3)`` input's values, each channel once).

    ``"output"``: the level is ``fill`` of the ADC's range above the black offset, ``D = fill (2^bits - 1 - black)``
    DN, carried back through the chain of :func:`expose` (steps 8-10, noise-free). The response curve's inverse gives
    the signal ``s = FW (D K^-1 / FW)^(1 / gamma)`` (``K^-1 = gain_e_per_dn``); a site of channel gain ``g`` needs the
    charge ``q = s / g`` and reaches the level at ``t_i = q / (r_i + mu_I)``; the percentile ``p`` of the output sits
    at ``D`` for ``t`` = the ``100 - p`` percentile of the ``t_i``. Metered are the sites (an ``(H, W, 3)`` input as
    the mosaic samples it: G twice) above :data:`AUTO_EXPOSURE_LIT_FLOOR` of the brightest, and of those the ones
    that can reach ``D`` (``q <= FW``): a channel whose gain cannot reach it plateaus below ``D`` at a full well, as
    a camera metering its output sees it, while the others are metered. When no site can reach it, the sites' wells
    are filled to ``fill FW``.

    The result is capped at ``auto_exposure_max_s``, which is also the choice when no pixel is lit; :func:`expose`
    records the cap in its ``info`` (``auto_exposure_capped``).
    """
    rate = np.asarray(rate_e_per_s)
    p = params
    if rate.ndim == 3 and rate.shape[-1] != 3:
        raise SensorError(f"a colour electron-rate image must be (H, W, 3), got shape {rate.shape}")
    if rate.ndim == 2 and cfa is None and tuple(p.white_balance_rgb) != (1.0, 1.0, 1.0):
        raise _bad("white_balance_rgb", p.white_balance_rgb, "a monochrome image has no channels to balance")
    dark = dark_current_at(p)
    if p.auto_exposure_reference == "well":
        lit = rate[rate > 0]
        if lit.size == 0:
            return float(p.auto_exposure_max_s)
        r_p = float(np.percentile(lit, p.auto_exposure_percentile))
        return float(min(p.auto_exposure_fill * p.full_well_e / (r_p + dark), p.auto_exposure_max_s))
    gains = np.asarray(p.white_balance_rgb, np.float64)
    if rate.ndim == 3:
        sites = np.concatenate([rate[..., c].ravel() for c in (0, 1, 1, 2)])
        site_gain = np.repeat(gains[[0, 1, 1, 2]], rate.shape[0] * rate.shape[1])
    elif cfa == "rggb":
        sites, site_gain = rate.ravel(), _site_gains(tuple(p.white_balance_rgb), rate.shape).ravel()
    else:
        sites, site_gain = rate.ravel(), np.ones(rate.size)
    if not np.any(sites > 0):
        return float(p.auto_exposure_max_s)
    lit = sites > AUTO_EXPOSURE_LIT_FLOOR * float(np.percentile(sites, 99.99))
    level_e = p.auto_exposure_fill * (p.max_dn - p.black_offset_dn) * p.gain_e_per_dn
    signal_e = p.full_well_e * (level_e / p.full_well_e) ** (1.0 / p.response_gamma)
    charge_e = signal_e / site_gain[lit]
    reachable = charge_e <= p.full_well_e
    rates = sites[lit].astype(np.float64) + dark
    if np.any(reachable):
        t_i = charge_e[reachable] / rates[reachable]
    else:
        t_i = p.auto_exposure_fill * p.full_well_e / rates
    return float(min(np.percentile(t_i, 100.0 - p.auto_exposure_percentile), p.auto_exposure_max_s))


@dataclass(frozen=True)
class CosmicRays:
    """Cosmic-ray tracks of one exposure (arrays of equal length, one entry per particle).

    ``x_px``, ``y_px``: where the particle enters the charge-collection layer (image coordinates);
    ``theta_rad``: incidence from the detector normal; ``azimuth_rad``: direction of the projected track from +x
    towards +y; ``charge_e``: charge the whole track would free in the layer.
    """

    x_px: np.ndarray
    y_px: np.ndarray
    theta_rad: np.ndarray
    azimuth_rad: np.ndarray
    charge_e: np.ndarray
    pixel_depth_um: float
    pixel_pitch_um: float

    @property
    def count(self) -> int:
        return int(self.x_px.size)

    @property
    def length_px(self) -> np.ndarray:
        """Projected track lengths on the detector, ``depth tan(theta) / pitch``, px."""
        return self.pixel_depth_um * np.tan(self.theta_rad) / self.pixel_pitch_um


def cosmic_ray_count_mean(params: SensorParams, shape: tuple[int, int], exposure_s: float) -> float:
    """Expected number of particles, ``flux * area * t`` with ``area = H W pitch^2``."""
    area_cm2 = shape[0] * shape[1] * (params.pixel_pitch_um * 1e-4) ** 2
    return float(params.cosmic_ray_flux_per_cm2_s * area_cm2 * exposure_s)


def draw_cosmic_rays(
    params: SensorParams, shape: tuple[int, int], exposure_s: float, rng: np.random.Generator
) -> CosmicRays:
    """The particles crossing the detector during one exposure.

    * Count ~ Poisson(``flux * area * t``).
    * Entry points uniform over the array.
    * Incidence: the particle field is isotropic over the hemisphere above the detector; the particles that cross a
      plane are then cosine-weighted, ``p(theta) = 2 sin(theta) cos(theta)`` (Lambert), i.e. ``cos(theta) = sqrt(U)``.
      Azimuth uniform.
    * Charge: ``q = dE/dx * depth / cos(theta)`` with ``dE/dx`` per track drawn from Moyal's closed-form
      approximation of the Landau straggling distribution (J. E. Moyal, Phil. Mag. 46, 263, 1955), sampled exactly as
      ``mode - 2 s ln|Z|`` with ``Z ~ N(0, 1)``; its mean is ``cosmic_ray_e_per_um`` and its scale ``s`` is
      ``0.25 mode`` (generic: a most probable deposit of ~76 e-/um for the default mean, and an exponential upper tail
      much heavier than a Gaussian's). Heavy ions (charge Z deposits Z^2 times more) are not separated out.
    """
    h, w = shape
    n = int(rng.poisson(cosmic_ray_count_mean(params, shape, exposure_s)))
    x = rng.uniform(-0.5, w - 0.5, n)
    y = rng.uniform(-0.5, h - 0.5, n)
    theta = np.arccos(np.sqrt(rng.random(n)))
    azimuth = rng.uniform(0.0, 2.0 * np.pi, n)
    mode = params.cosmic_ray_e_per_um / (1.0 + _MOYAL_WIDTH_OVER_MODE * _MOYAL_MEAN_STANDARD)
    z = np.abs(rng.standard_normal(n))
    e_per_um = np.maximum(mode - 2.0 * _MOYAL_WIDTH_OVER_MODE * mode * np.log(np.maximum(z, 1e-300)), 0.0)
    charge = e_per_um * params.pixel_depth_um / np.maximum(np.cos(theta), 1e-12)
    return CosmicRays(x, y, theta, azimuth, charge, float(params.pixel_depth_um), float(params.pixel_pitch_um))


def cosmic_ray_image(rays: CosmicRays, shape: tuple[int, int]) -> np.ndarray:
    """The tracks' charge, ``(H, W)`` float32 e-.

    The charge is spread uniformly along each projected track (a straight track ionizes uniformly with depth), which
    is rasterized by ``8`` sub-samples per pixel of length, each given to the pixel containing it: every pixel receives
    the charge of the length of track inside it, to 1/8 px. Tracks are cut at the array's diagonal (the part beyond
    cannot be on the array); charge falling outside the array is lost. Lateral charge diffusion is not modelled.
    """
    h, w = shape
    img = np.zeros(h * w, np.float64)
    if rays.count == 0:
        return img.reshape(h, w).astype(np.float32)
    length = rays.length_px
    cap = math.hypot(h, w) + 2.0
    kept = np.minimum(length, cap)
    charge = rays.charge_e * np.where(length > cap, cap / np.maximum(length, 1e-300), 1.0)
    n_sub = np.ceil(kept * _TRACK_SAMPLES_PER_PX).astype(np.int64) + 1
    ray = np.repeat(np.arange(rays.count), n_sub)
    starts = np.cumsum(n_sub) - n_sub
    frac = (np.arange(ray.size) - starts[ray] + 0.5) / n_sub[ray]
    xs = rays.x_px[ray] + frac * kept[ray] * np.cos(rays.azimuth_rad[ray])
    ys = rays.y_px[ray] + frac * kept[ray] * np.sin(rays.azimuth_rad[ray])
    i = np.floor(xs + 0.5).astype(np.int64)
    j = np.floor(ys + 0.5).astype(np.int64)
    inside = (i >= 0) & (i < w) & (j >= 0) & (j < h)
    np.add.at(img, j[inside] * w + i[inside], (charge / n_sub)[ray[inside]])
    return img.reshape(h, w).astype(np.float32)


def bloom(electrons: np.ndarray, full_well_e: float) -> tuple[np.ndarray, float]:
    """Clip at full well, spilling the excess charge along the column (axis 0); returns (image, charge lost, e-).

    Each run of over-full pixels in a column sends half its excess to the pixels above it and half to those below,
    filling the nearest non-full pixels in turn up to full well (blooming along the channel stops: Janesick,
    *Scientific Charge-Coupled Devices*, 2001). Charge that would leave the column's end goes the other
    way; runs whose spill meets fill the gap between them and merge. Only when a whole column is full is charge lost;
    otherwise charge is conserved (to float64 rounding). Vectorized over the overflowing columns: each pass resolves
    every run at once, and a pass is repeated only where gaps filled up and runs merged.
    """
    out = np.array(electrons, dtype=np.float32, copy=True)
    fw = float(full_well_e)
    cols = np.flatnonzero((out > fw).any(axis=0))
    if cols.size == 0:
        return out, 0.0
    q = np.ascontiguousarray(out[:, cols].T, dtype=np.float64)  # one overflowing column per row
    lost = _bloom_columns(q, fw)
    out[:, cols] = q.T
    return out, lost


def _bloom_columns(q: np.ndarray, fw: float) -> float:
    """Blooming of the columns ``q[c, :]`` in place (see :func:`bloom`); returns the charge lost, e-."""
    n_col, h = q.shape
    flat = q.reshape(-1)
    row = np.tile(np.arange(h), n_col)
    col_start = row == 0
    # Charge within this relative margin of full well counts as full, so rounding cannot keep a pass going.
    limit = fw * (1.0 + 1e-9)
    lost = 0.0
    for _ in range(4 * h + 4):
        over = flat > limit
        if not over.any():
            break
        seg_first = col_start.copy()
        seg_first[1:] |= over[1:] != over[:-1]
        starts = np.flatnonzero(seg_first)
        ends = np.r_[starts[1:], flat.size] - 1
        seg = np.cumsum(seg_first) - 1
        n_seg = starts.size
        is_run = over[starts]
        first_in_col = col_start[starts]
        last_in_col = row[ends] == h - 1
        free = np.where(over, 0.0, fw - flat)
        cs = np.cumsum(free)
        cs_before = cs[starts] - free[starts]
        cap = np.where(is_run, 0.0, cs[ends] - cs_before)
        sums = np.add.reduceat(flat, starts)
        excess = np.where(is_run, sums - fw * (ends - starts + 1), 0.0)

        s_idx = np.arange(n_seg)
        above = np.maximum(s_idx - 1, 0)
        below = np.minimum(s_idx + 1, n_seg - 1)
        # An interior gap always takes spill (if it overflows, the runs merge); an edge gap only while it has room.
        up_open = is_run & ~first_in_col & (~first_in_col[above] | (cap[above] > 0))
        down_open = is_run & ~last_in_col & (~last_in_col[below] | (cap[below] > 0))
        both = up_open & down_open
        s_up = excess * np.where(both, 0.5, np.where(up_open, 1.0, 0.0))
        s_down = excess * np.where(both, 0.5, np.where(down_open, 1.0, 0.0))
        lost += float(excess[is_run & ~up_open & ~down_open].sum())

        in_top = np.where(~is_run & ~first_in_col, s_down[above], 0.0)
        in_bot = np.where(~is_run & ~last_in_col, s_up[below], 0.0)
        overflow = np.maximum(in_top + in_bot - cap, 0.0)
        flat[over] = fw

        gap_px = ~over
        g = seg[gap_px]
        f = free[gap_px]
        cum_top = cs[gap_px] - cs_before[g]
        cum_bot = cap[g] - cum_top + f
        fill = np.clip(in_top[g] - (cum_top - f), 0.0, f) + np.clip(in_bot[g] - (cum_bot - f), 0.0, f)
        flat[gap_px] += np.where(overflow[g] > 0, f, fill)

        spilled = np.flatnonzero(overflow > 0)
        if spilled.size:
            # The leftover stays next to its source for the next pass: at the run end of an edge gap (so that it
            # then flows the other way), anywhere in an interior gap (now one run with its neighbours).
            at = np.where(first_in_col[spilled], ends[spilled], starts[spilled])
            np.add.at(flat, at, overflow[spilled])
    excess = np.maximum(flat - fw, 0.0)
    lost += float(excess.sum())
    np.minimum(flat, fw, out=flat)
    return lost


def _poisson(
    mean_e: np.ndarray, uniform_mask: np.ndarray, uniform_mean_e: float, rng: np.random.Generator
) -> np.ndarray:
    """Poisson counts of ``mean_e`` as float32; the pixels of ``uniform_mask`` all have mean ``uniform_mean_e``.

    Those (the black sky, which only sees dark current) are drawn cheaply: for a small mean, as a Poisson total
    ``K ~ Poisson(n mu)`` scattered uniformly over the ``n`` pixels, which is exactly the Poisson process's law (given
    the total, the counts are multinomial with equal probabilities); otherwise with numpy's sampler at one mean.
    """
    n = int(np.count_nonzero(uniform_mask))
    if n == 0:
        return rng.poisson(mean_e).astype(np.float32)
    out = np.empty(mean_e.shape, np.float32)
    if n < mean_e.size:
        varying = ~uniform_mask
        out[varying] = rng.poisson(mean_e[varying])
    if uniform_mean_e <= _SCATTER_MAX_MEAN_E:
        total = int(rng.poisson(n * uniform_mean_e))
        counts = np.bincount(rng.integers(0, n, total), minlength=n)
    else:
        counts = rng.poisson(uniform_mean_e, n)
    if n == mean_e.size:
        out.reshape(-1)[:] = counts
    else:
        out[uniform_mask] = counts
    return out


def expose(
    rate_e_per_s: np.ndarray,
    params: SensorParams,
    rng: np.random.Generator,
    fixed: FixedPattern | None = None,
    exposure_s: float | None = None,
    cfa: str | None = None,
) -> tuple[np.ndarray, dict]:
    """One exposure of the photo-electron rate image ``rate_e_per_s`` ``(H, W)`` (e-/s per pixel, after the optics).

    Returns the DN image (``uint16``, values in ``0 .. 2^bit_depth - 1``) and an ``info`` dict: ``exposure_s``,
    ``auto_exposure`` (bool), ``auto_exposure_capped``, ``dark_current_e_per_s`` (at ``temperature_c``),
    ``temperature_c``, ``cosmic_rays`` (count), ``cosmic_ray_charge_e``, ``saturated_pixels`` (at full well),
    ``adc_saturated_pixels`` (at ``2^bits - 1``), ``bloom_lost_e``, ``hot_pixels``, ``dead_pixels``, ``serial``.

    The chain and its sources are in the module docstring. ``exposure_s`` overrides ``params.exposure_s``; with
    neither, :func:`auto_exposure` chooses. ``fixed`` defaults to :func:`fixed_pattern` of ``params`` for this shape.
    ``cfa = "rggb"`` says the image is a Bayer mosaic (:func:`bayer_mosaic`), whose sites get their channel's
    ``white_balance_rgb`` gain; ``None`` is a monochrome sensor.
    """
    params.validate()
    rate = np.asarray(rate_e_per_s, dtype=np.float32)
    if rate.ndim != 2:
        raise SensorError(f"the electron-rate image must be 2-D (H, W), got shape {rate.shape}")
    balanced = tuple(params.white_balance_rgb) != (1.0, 1.0, 1.0)
    if cfa not in (None, "rggb"):
        raise SensorError(f'cfa = {cfa!r}: expected "rggb" or None (monochrome)')
    if balanced and cfa is None:
        raise _bad(
            "white_balance_rgb",
            params.white_balance_rgb,
            "a monochrome sensor has no channels to balance (camera.cfa is none): leave it at [1, 1, 1]",
        )
    # min and max propagate NaN: one pass each instead of an isfinite mask.
    if rate.size and not (float(rate.min()) >= 0 and math.isfinite(float(rate.max()))):
        raise SensorError("the electron-rate image must be finite and non-negative (e-/s)")
    shape = rate.shape
    if fixed is None:
        fixed = fixed_pattern(params, shape)
    elif fixed.shape != shape:
        raise SensorError(f"fixed pattern shape {fixed.shape} does not match the image shape {shape}")
    t = params.exposure_s if exposure_s is None else exposure_s
    auto = t is None
    if auto:
        t = auto_exposure(rate, params, cfa)
    elif not (math.isfinite(t) and t >= 0):
        raise _bad("exposure_s", t, "must be a non-negative number of seconds")
    t = float(t)
    dark_e_per_s = dark_current_at(params)

    photo_mean = rate * np.float32(t) * fixed.prnu
    dark_mean = np.float32(dark_e_per_s * t)
    mean = photo_mean + dark_mean * fixed.dark_factor
    electrons = _poisson(mean, (photo_mean == 0) & ~fixed.hot, float(dark_mean), rng)
    electrons += fixed.dsnu_e

    rays = draw_cosmic_rays(params, shape, t, rng)
    if rays.count:
        electrons += cosmic_ray_image(rays, shape)
    if params.read_noise_e > 0:
        electrons += np.float32(params.read_noise_e) * rng.standard_normal(shape, dtype=np.float32)

    fw = np.float32(params.full_well_e)
    lost = 0.0
    if params.blooming and float(electrons.max(initial=0.0)) > fw:
        electrons, lost = bloom(electrons, fw)
    else:
        np.minimum(electrons, fw, out=electrons)
    saturated = int(np.count_nonzero(electrons >= fw))
    electrons.reshape(-1)[fixed.dead_index] = 0.0
    if balanced:
        electrons *= _site_gains(tuple(params.white_balance_rgb), shape)
    if params.response_gamma != 1.0:
        electrons = response_curve(electrons, params.response_gamma, params.full_well_e)

    dn = np.floor(electrons * np.float32(1.0 / params.gain_e_per_dn) + np.float32(0.5 + params.black_offset_dn))
    np.clip(dn, 0, params.max_dn, out=dn)
    image = dn.astype(np.uint16)
    info = {
        "exposure_s": t,
        "auto_exposure": auto,
        "auto_exposure_capped": bool(auto and t >= params.auto_exposure_max_s),
        "dark_current_e_per_s": dark_e_per_s,
        "temperature_c": float(params.temperature_c),
        "cosmic_rays": rays.count,
        "cosmic_ray_charge_e": float(rays.charge_e.sum()),
        "saturated_pixels": saturated,
        "adc_saturated_pixels": int(np.count_nonzero(image == params.max_dn)),
        "bloom_lost_e": float(lost),
        "hot_pixels": int(np.count_nonzero(fixed.hot)),
        "dead_pixels": int(np.count_nonzero(fixed.dead)),
        "serial": int(params.serial),
    }
    return image, info


def response_curve(signal_e: np.ndarray, gamma: float, full_well_e: float) -> np.ndarray:
    """The response curve of step 9 (module docstring): ``FW sign(s) (|s| / FW)^gamma``, e- in and out, float32."""
    s = np.asarray(signal_e, dtype=np.float32)
    fw = np.float32(full_well_e)
    return (np.sign(s) * fw * np.power(np.abs(s) / fw, np.float32(gamma))).astype(np.float32)


#: RGGB colour filter array: the channel (0 = R, 1 = G, 2 = B) at (row parity, column parity).
BAYER_RGGB = np.array([[0, 1], [1, 2]])


@functools.lru_cache(maxsize=4)
def _site_gains(gains_rgb: tuple[float, float, float], shape: tuple[int, int]) -> np.ndarray:
    """``(H, W)`` float32: each RGGB site's channel gain (cached, read-only)."""
    h, w = shape
    jj, ii = np.meshgrid(np.arange(h) % 2, np.arange(w) % 2, indexing="ij")
    out = np.asarray(gains_rgb, np.float32)[BAYER_RGGB[jj, ii]]
    out.flags.writeable = False
    return out


def bayer_masks(shape: tuple[int, int]) -> np.ndarray:
    """``(3, H, W)`` bool: where the RGGB mosaic samples R, G and B (R at even row and even column)."""
    h, w = shape
    jj, ii = np.meshgrid(np.arange(h) % 2, np.arange(w) % 2, indexing="ij")
    ch = BAYER_RGGB[jj, ii]
    return np.stack([ch == k for k in range(3)])


def bayer_mosaic(channels) -> np.ndarray:
    """The RGGB mosaic ``(H, W)`` of three response-weighted channels: a ``(3, H, W)`` array (R, G, B) or a dict
    with keys ``"R"``, ``"G"``, ``"B"`` of ``(H, W)`` arrays (e.g. electron rates per channel)."""
    if isinstance(channels, dict):
        channels = np.stack([np.asarray(channels[k]) for k in ("R", "G", "B")])
    channels = np.asarray(channels)
    if channels.ndim != 3 or channels.shape[0] != 3:
        raise SensorError(f"bayer_mosaic needs (3, H, W) channels, got shape {channels.shape}")
    masks = bayer_masks(channels.shape[1:])
    return np.where(masks[0], channels[0], np.where(masks[1], channels[1], channels[2]))


def bayer_split(mosaic: np.ndarray) -> np.ndarray:
    """Inverse of :func:`bayer_mosaic` where it exists: ``(3, H, W)`` with each channel's samples and 0 elsewhere."""
    mosaic = np.asarray(mosaic)
    return np.where(bayer_masks(mosaic.shape), mosaic[None], 0).astype(mosaic.dtype)


def demosaic_bilinear(mosaic: np.ndarray) -> np.ndarray:
    """Bilinear demosaic of an RGGB mosaic: ``(3, H, W)`` float32, each missing sample the mean of its nearest
    same-colour neighbours (normalized convolution with a 3 x 3 tent; measured samples are kept)."""
    import cv2

    mosaic = np.asarray(mosaic, dtype=np.float32)
    masks = bayer_masks(mosaic.shape)
    tent = np.array([[0.25, 0.5, 0.25], [0.5, 1.0, 0.5], [0.25, 0.5, 0.25]], np.float32)
    out = np.empty((3,) + mosaic.shape, np.float32)
    for k in range(3):
        m = masks[k].astype(np.float32)
        num = cv2.filter2D(mosaic * m, -1, tent, borderType=cv2.BORDER_REFLECT_101)
        den = cv2.filter2D(m, -1, tent, borderType=cv2.BORDER_REFLECT_101)
        out[k] = np.where(masks[k], mosaic, num / den)
    return out
