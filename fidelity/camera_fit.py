"""The camera's fitted properties on a real frame, jointly, through the twin's own chain (issue 14).

:func:`fit_camera` takes a twin's pose (``twin.json`` of :func:`marsopnav.fidelity.report.make_twin`) and fits the
few camera and map properties that the frame constrains, all at once, by rendering the twin (Mitsuba, the camera
preset) and passing it through the noiseless chain of :func:`marsopnav.fidelity.twin.chain_signal`:

* ``response_gamma``: the sensor's response curve (:func:`marsopnav.renderer.sensor.response_curve`);
* ``psf_sigma_px``: the PSF's Gaussian core; ``halo_fraction``: its power-law halo's share of the energy (the halo's
  shape, scale, slope and cut, is the preset's, held); ``veiling_glare``: the uniform veil
  (:func:`marsopnav.renderer.optics.veiling_glare`, the camera's veiling glare index);
* ``albedo_map_contrast``: the map's contrast exponent (a property of the map, not the camera: the Viking mosaic is
  contrast-stretched), rendered per value;
* ``white_balance_rgb``: solved at each step so that the disk's R/G and B/G equal the frame's (the ratios go as the
  gains to the power gamma).

The cost is the sum of the squared normalised misses of issue 14's targets (:mod:`marsopnav.fidelity.realism`),
each divided by its tolerance: the halo rings (log ratio over log 1.2), the lit-limb width (log over log 1.2), the
Sun-line shape rms (over 0.03), the band-pass detail (log over log 1.3) and the lit-region IoU (1 - IoU over 0.02,
at :data:`marsopnav.fidelity.realism.IOU_THRESHOLD`).
Measurements are :mod:`marsopnav.fidelity.measure`'s on the real frame and on the model with the same masks and
scans. The exposure does not enter: every one of these numbers is a ratio, unchanged by the chain's amplitude.
The minimiser is Nelder-Mead over (gamma, core sigma, halo fraction, veil) at each map contrast of a grid (the map's
contrast needs a render; the rest is array arithmetic on cached convolutions), then the white balance is re-solved
and the best contrast refined. :func:`valley` scans the cost along gamma with the rest refitted, the degeneracy that
one frame leaves between the response curve and the halo.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from marsopnav.scenes.errors import UserInputError

from . import REAL_FRAME_MAP_CONTRAST, measure
from .limb import Circle
from .realism import DETAIL_FACTOR, EDGE_HALO_TOLERANCE, IOU_MIN, IOU_THRESHOLD, SUN_LINE_RMS_MAX

#: Every this many of the twin's limb scans measure the edge width in the fit (the median of ~45 scans moves by
#: under 0.1 px against all ~180 on the real frame; the scans' least squares are 80 % of an evaluation's time).
EDGE_SCAN_STRIDE = 4

#: The keys a twin record (``twin.json``) must hold for the fits, and the types they must have.
TWIN_RECORD_KEYS = {
    "frame_shape_px": list,
    "limb_angles_rad": list,
    "limb_circle_px": dict,
    "pose": dict,
    "epoch_utc": str,
    "image": str,
    "sun_direction_cam": list,
}


@dataclass(frozen=True)
class CameraFitOptions:
    """Options of :func:`fit_camera`: ``contrast_grid`` (map contrasts rendered), ``start`` (gamma, core sigma px,
    halo fraction, veil), ``bounds`` for each, ``max_evaluations`` per Nelder-Mead run, ``spp`` of the renders."""

    contrast_grid: tuple = (0.3, 0.35, 0.4, 0.45, 0.5)
    start: tuple = (1.2, 2.9, 0.25, 0.06)
    bounds: tuple = ((0.5, 3.0), (0.5, 8.0), (0.0, 0.95), (0.0, 0.5))
    max_evaluations: int = 160
    spp: int = 16

    def __post_init__(self):
        if not self.contrast_grid or any(not 0 <= c <= 4 for c in self.contrast_grid):
            raise UserInputError(f"CameraFitOptions.contrast_grid: contrasts in [0, 4] ({self.contrast_grid})")
        if len(self.start) != 4 or len(self.bounds) != 4 or self.max_evaluations < 10 or self.spp < 1:
            raise UserInputError(f"CameraFitOptions: 4 start values and bounds, max_evaluations >= 10 ({self})")


@dataclass(frozen=True)
class CameraProperties:
    """One set of the fitted properties (module docstring)."""

    response_gamma: float
    psf_sigma_px: float
    halo_fraction: float
    veiling_glare: float
    albedo_map_contrast: float
    white_balance_rgb: tuple = (1.0, 1.0, 1.0)

    @classmethod
    def of_setup(cls, cfg, sensor, albedo_map_contrast: float) -> CameraProperties:
        """The properties a render configuration ``cfg`` (its ``[optics]``) and its built ``sensor`` hold, with the
        map contrast given (the start of a fit, or a preset's values)."""
        return cls(
            float(sensor.response_gamma),
            float(cfg.optics.psf_sigma_px),
            float(cfg.optics.halo_fraction),
            float(cfg.optics.veiling_glare),
            float(albedo_map_contrast),
            tuple(sensor.white_balance_rgb),
        )

    def overrides(self) -> list[str]:
        """The ``--set`` strings that put these values into a render configuration."""
        wb = ", ".join(f"{g:.4g}" for g in self.white_balance_rgb)
        return [
            f"sensor.response_gamma={self.response_gamma:.4g}",
            f"sensor.white_balance_rgb=[{wb}]",
            f"optics.psf_sigma_px={self.psf_sigma_px:.4g}",
            f"optics.halo_fraction={self.halo_fraction:.4g}",
            f"optics.veiling_glare={self.veiling_glare:.4g}",
            f"scene.albedo_map_contrast={self.albedo_map_contrast:.4g}",
        ]


@dataclass
class FrameTargets:
    """The real frame's measured numbers the fit aims at, and the masks and scans they were measured with."""

    grey: np.ndarray
    rgb: np.ndarray
    rows_ok: np.ndarray
    circle: Circle
    angles_rad: np.ndarray
    sun_angle_deg: float
    black_dn: float
    interior: np.ndarray
    detail_mask: np.ndarray
    lit: np.ndarray
    numbers: dict = field(default_factory=dict)


def _numbers(t: FrameTargets, grey: np.ndarray, rgb: np.ndarray, black_dn: float) -> dict:
    """The fitted numbers of a frame ``grey`` ``(H, W)`` with channels ``rgb`` ``(3, H, W)`` (DN), with the real
    frame's masks and scans."""
    clean = np.where(t.rows_ok[:, None], grey, np.median(grey))
    sun = measure.sun_line_profile(clean, t.circle, t.sun_angle_deg)
    bg = measure.background(grey, t.circle, t.rows_ok, black_dn=black_dn)
    bp = measure.band_pass(clean, t.interior)
    sky = measure.radius_map(grey.shape, t.circle) > 1.5
    colour = measure.colour_ratios(rgb, t.interior, tuple(float(np.median(c[sky])) for c in rgb))
    lit = measure.lit_mask(clean, float(IOU_THRESHOLD)) & t.rows_ok[:, None]
    return {
        "edge_width_px": measure.edge_spread(clean, t.circle, t.angles_rad[::EDGE_SCAN_STRIDE])[
            "width_10_90_px_median"
        ],
        "sun_profile": np.array(sun["profile"], dtype=float),
        "sun_ratio_0p9": sun["ratio_0p9_to_centre"],
        "sun_m0p7": sun["past_terminator_m0p7"],
        "rings": bg["halo_fraction"],
        "detail_rms": float(bp[t.detail_mask].std()),
        "r_over_g": colour["r_over_g"],
        "b_over_g": colour["b_over_g"],
        "lit": lit,
    }


def check_twin_record(record, source: str = "the twin record") -> None:
    """:class:`UserInputError` (naming ``source``, the key and the value) unless ``record`` holds every key of
    :data:`TWIN_RECORD_KEYS` with its type, a limb circle and pose with their numbers, and an ``image`` that is a
    file: checked before any render or fit starts."""
    if not isinstance(record, dict):
        raise UserInputError(
            f"{source}: expected a JSON object (written by marsopnav twin), got {type(record).__name__}"
        )
    missing = [k for k in TWIN_RECORD_KEYS if k not in record]
    if missing:
        raise UserInputError(
            f"{source} lacks {', '.join(missing)} (written by an earlier marsopnav twin?): rerun marsopnav twin"
        )
    for k, kind in TWIN_RECORD_KEYS.items():
        if not isinstance(record[k], kind):
            raise UserInputError(f"{source}: {k} = {record[k]!r}: expected a JSON {kind.__name__}")
    for k, sub in (
        ("limb_circle_px", ("center_x_px", "center_y_px", "radius_px", "rms_px")),
        ("pose", ("position_km", "dcm_cn")),
    ):
        lacking = [x for x in sub if x not in record[k]]
        if lacking:
            raise UserInputError(f"{source}: {k} lacks {', '.join(lacking)}: rerun marsopnav twin")
    if len(record["frame_shape_px"]) != 2 or len(record["sun_direction_cam"]) != 3:
        raise UserInputError(
            f"{source}: frame_shape_px = {record['frame_shape_px']!r} (2 numbers), sun_direction_cam = "
            f"{record['sun_direction_cam']!r} (3): rerun marsopnav twin"
        )
    if not Path(record["image"]).is_file():
        raise UserInputError(f"{source}: image = {record['image']!r}: the real frame named in the record is not here")


#: The thickest haze :func:`fit_haze` accepts (a dust storm's optical depth; the fit's useful range is far below).
HAZE_FIT_MAX_DEPTH = 10.0


def check_optical_depths(depths, source: str = "optical depths") -> list[float]:
    """The haze optical depths ``depths`` as floats, sorted; :class:`UserInputError` naming ``source`` and the value
    unless there is at least one and each is finite with ``0 <= tau <= HAZE_FIT_MAX_DEPTH``."""
    try:
        taus = sorted(float(t) for t in depths)
    except (TypeError, ValueError):
        raise UserInputError(f"{source} {depths!r}: expected numbers") from None
    bad = [t for t in taus if not (np.isfinite(t) and 0.0 <= t <= HAZE_FIT_MAX_DEPTH)]
    if not taus or bad:
        raise UserInputError(
            f"{source} {list(depths)!r}: expected at least one, each finite and within 0-{HAZE_FIT_MAX_DEPTH:g}"
            + (f" (got {', '.join(map(repr, bad))})" if bad else "")
        )
    return taus


def frame_targets(record: dict, black_dn: float, checked: bool = False) -> FrameTargets:
    """The real frame of a twin record (its ``image``, pose and limb circle) and its numbers (the record checked by
    :func:`check_twin_record` first unless ``checked`` says the caller did)."""
    from scipy.ndimage import binary_erosion

    from .realframe import load_frame

    if not checked:
        check_twin_record(record)
    c = record["limb_circle_px"]
    circle = Circle(c["center_x_px"], c["center_y_px"], c["radius_px"], c["rms_px"])
    path = Path(record["image"])
    h, w = record["frame_shape_px"]
    frame = load_frame(path, w, h, 8)
    grey = frame.grey_dn.astype(np.float64)
    rows_ok = measure.good_rows(grey)
    clean = np.where(rows_ok[:, None], grey, np.median(grey))
    lit = measure.lit_mask(clean) & rows_ok[:, None]
    interior = measure.disk_interior(grey.shape, circle, lit)
    sun = np.asarray(record["sun_direction_cam"], dtype=float)
    t = FrameTargets(
        grey,
        frame.rgb_dn.astype(np.float64),
        rows_ok,
        circle,
        np.asarray(record["limb_angles_rad"], dtype=float),
        float(np.degrees(np.arctan2(sun[1], sun[0]))),
        float(black_dn),
        interior,
        binary_erosion(interior, iterations=14),
        lit,
    )
    t.numbers = _numbers(t, grey, t.rgb, black_dn)
    return t


def cost_terms(real: dict, model: dict) -> dict:
    """Each target's normalised miss (module docstring): squared, they sum to the cost."""
    rp, mp = real["sun_profile"], model["sun_profile"]
    pos = np.linspace(-1.2, 1.2, len(rp))
    on = (np.abs(pos) <= 0.95) & np.isfinite(rp) & np.isfinite(mp)
    shape = float(np.sqrt(np.mean((mp[on] - rp[on]) ** 2)))
    lit_r, lit_m = real["lit"], model["lit"]
    iou = float(np.sum(lit_r & lit_m) / max(np.sum(lit_r | lit_m), 1))
    ring = np.log(1.0 + EDGE_HALO_TOLERANCE)
    terms = {f"halo_{k}": float(np.log(max(model["rings"][k], 1e-6) / real["rings"][k]) / ring) for k in real["rings"]}
    terms["edge_width"] = float(np.log(model["edge_width_px"] / real["edge_width_px"]) / ring)
    terms["sun_line_shape"] = shape / SUN_LINE_RMS_MAX
    terms["detail"] = float(np.log(model["detail_rms"] / real["detail_rms"]) / np.log(DETAIL_FACTOR))
    terms["lit_iou"] = (1.0 - iou) / (1.0 - IOU_MIN)
    return {k: (v if np.isfinite(v) else 1e3) for k, v in terms.items()}


class TwinRenders:
    """The twin's render per map contrast (e-/s, ``(H, W, 3)``), its halo convolutions, cached."""

    def __init__(self, record: dict, camera: str, overrides: list[str], spp: int, psf):
        self.record, self.camera, self.overrides, self.spp, self.psf = record, camera, overrides, spp, psf
        self.cache: dict = {}

    def get(self, contrast: float):
        key = round(float(contrast), 4)
        if key not in self.cache:
            from marsopnav.renderer.camera import Pose
            from marsopnav.renderer.config_schema import RenderImageConfig
            from marsopnav.renderer.setup import build_setup

            from .report import twin_tables
            from .twin import rate_scale

            pose = Pose(np.array(self.record["pose"]["position_km"]), np.array(self.record["pose"]["dcm_cn"]))
            sets = [*self.overrides, f"scene.albedo_map_contrast={key}"]
            cfg = RenderImageConfig.model_validate(
                twin_tables(self.camera, self.record["epoch_utc"], sets, pose, spp=self.spp)
            )
            e = np.asarray(build_setup(cfg).render().electrons_per_s, dtype=np.float64)
            e = np.repeat(e[:, :, None], 3, axis=2) if e.ndim == 2 else e
            e = e / rate_scale(e)
            self.cache[key] = (e, [self.psf.halo_part(e[:, :, k]) for k in range(3)])
        return self.cache[key]


def model_frame(e: np.ndarray, halos: list, psf, props: CameraProperties, black_dn: float):
    """The noiseless twin ``(grey (H, W), rgb (3, H, W))`` of a render ``e`` ``(H, W, 3)`` (e-/s, before the white
    balance; any scale) for ``props``: :func:`marsopnav.fidelity.twin.chain_signal` at unit amplitude (the fit's
    numbers are ratios), the white balance applied to the channels and their halo convolutions."""
    from .twin import chain_signal

    p = dataclasses.replace(psf, halo_fraction=props.halo_fraction, veiling_glare=props.veiling_glare)
    wb = np.asarray(props.white_balance_rgb, dtype=np.float64)
    rgb = chain_signal(
        e * wb, p, props.psf_sigma_px, props.response_gamma, 1.0, None, [h * g for h, g in zip(halos, wb)]
    )
    rgb = 100.0 * rgb + black_dn
    return rgb.mean(axis=0), rgb


def solve_white_balance(t: FrameTargets, e, halos, psf, props: CameraProperties) -> CameraProperties:
    """Two fixed-point steps of the gains (G held) on the disk's R/G and B/G."""
    for _ in range(2):
        _, rgb = model_frame(e, halos, psf, props, t.black_dn)
        sky = measure.radius_map(rgb.shape[1:], t.circle) > 1.5
        c = measure.colour_ratios(rgb, t.interior, tuple(float(np.median(x[sky])) for x in rgb))
        wb = props.white_balance_rgb
        g = 1.0 / props.response_gamma
        props = dataclasses.replace(
            props,
            white_balance_rgb=(
                wb[0] * (t.numbers["r_over_g"] / c["r_over_g"]) ** g,
                wb[1],
                wb[2] * (t.numbers["b_over_g"] / c["b_over_g"]) ** g,
            ),
        )
    return props


def evaluate(t: FrameTargets, renders: TwinRenders, props: CameraProperties) -> tuple[float, dict, dict]:
    """``(cost, terms, numbers)`` of ``props`` against the frame."""
    e, halos = renders.get(props.albedo_map_contrast)
    grey, rgb = model_frame(e, halos, renders.psf, props, t.black_dn)
    num = _numbers(t, grey, rgb, t.black_dn)
    terms = cost_terms(t.numbers, num)
    return float(sum(v * v for v in terms.values())), terms, num


def _minimise(t, renders, props: CameraProperties, options: CameraFitOptions, fixed_gamma: float | None = None):
    """Nelder-Mead over (gamma, sigma, halo fraction, veil) at ``props``'s contrast and gains (gamma held at
    ``fixed_gamma`` when given); values outside the bounds cost 1e6."""
    from scipy.optimize import minimize

    names = ("response_gamma", "psf_sigma_px", "halo_fraction", "veiling_glare")
    free = [k for k in range(4) if not (fixed_gamma is not None and k == 0)]
    x0 = np.array([getattr(props, names[k]) for k in free])
    if fixed_gamma is not None:
        props = dataclasses.replace(props, response_gamma=float(fixed_gamma))

    def of(x):
        return dataclasses.replace(props, **{names[k]: float(v) for k, v in zip(free, x)})

    def cost(x):
        if any(not lo <= v <= hi for v, (lo, hi) in zip(x, (options.bounds[k] for k in free))):
            return 1e6
        return evaluate(t, renders, of(x))[0]

    step = np.array([0.15, 0.4, 0.08, 0.01])[free]
    simplex = np.vstack([x0, x0 + np.diag(step)])
    sol = minimize(
        cost,
        x0,
        method="Nelder-Mead",
        options={"initial_simplex": simplex, "maxfev": options.max_evaluations, "xatol": 1e-3, "fatol": 1e-3},
    )
    return of(sol.x), float(sol.fun)


@dataclass(frozen=True)
class FitSetup:
    """What a fit on a twin record needs that no scene parameter changes: the real frame's :class:`FrameTargets`,
    the camera preset's PSF (:class:`marsopnav.fidelity.twin.TwinPsf`), black level (DN) and white balance."""

    targets: FrameTargets
    psf: object
    black_dn: float
    white_balance_rgb: tuple


def fit_setup(record: dict, camera: str = "vmc", overrides: list[str] | None = None) -> FitSetup:
    """The :class:`FitSetup` of a twin ``record`` through camera preset ``camera`` with ``overrides`` (``--set``
    strings; only their camera, optics and sensor parts matter): the record checked first
    (:func:`check_twin_record`), before any render or fit."""
    from marsopnav.renderer.config_schema import RenderImageConfig
    from marsopnav.renderer.setup import build_setup

    from .report import twin_tables
    from .twin import twin_psf

    check_twin_record(record)
    cfg = RenderImageConfig.model_validate(twin_tables(camera, record["epoch_utc"], list(overrides or [])))
    setup = build_setup(cfg)
    psf = twin_psf(cfg.optics, setup.optics.psf_kernel)
    if psf.kind != "core-halo":
        raise UserInputError(f"fit_camera: the {camera!r} preset's PSF is {psf.kind!r}; the fit needs a core-halo PSF")
    sensor = setup.sensor
    black = float(getattr(sensor, "black_offset_dn", 0))
    wb = tuple(getattr(sensor, "white_balance_rgb", (1.0, 1.0, 1.0)))
    return FitSetup(frame_targets(record, black, checked=True), psf, black, wb)


def fit_camera(
    record: dict,
    camera: str = "vmc",
    overrides: list[str] | None = None,
    options: CameraFitOptions = CameraFitOptions(),
    log=None,
    prepared: FitSetup | None = None,
) -> dict:
    """Fit the properties of the module docstring to the real frame of a twin ``record`` (its pose held), through the
    camera preset ``camera`` (``overrides``: further ``--set`` strings, applied before the fitted values;
    ``prepared``: :func:`fit_setup` of the record, camera and the overrides' camera part, built here when None).
    Returns the best :class:`CameraProperties` (``best``), its cost and terms, the per-contrast results and the real
    and fitted numbers."""
    prepared = prepared or fit_setup(record, camera, overrides)
    t, psf, black, wb0 = prepared.targets, prepared.psf, prepared.black_dn, prepared.white_balance_rgb
    renders = TwinRenders(record, camera, list(overrides or []), options.spp, psf)
    g0, s0, f0, v0 = options.start
    say = log or (lambda *_: None)
    per_contrast = []
    best = None
    for c in options.contrast_grid:
        props = CameraProperties(g0, s0, f0, v0, float(c), wb0)
        props = solve_white_balance(t, *renders.get(c), psf, props)
        props, _ = _minimise(t, renders, props, options)
        props = solve_white_balance(t, *renders.get(c), psf, props)
        cost, terms, _ = evaluate(t, renders, props)
        per_contrast.append({"properties": dataclasses.asdict(props), "cost": cost, "terms": terms})
        say(f"contrast {c}: cost {cost:.3f} {props}")
        if best is None or cost < best[0]:
            best = (cost, props)
    props, _ = _minimise(t, renders, best[1], options)
    props = solve_white_balance(t, *renders.get(props.albedo_map_contrast), psf, props)
    cost, terms, num = evaluate(t, renders, props)
    return {
        "best": dataclasses.asdict(props),
        "overrides": props.overrides(),
        "cost": cost,
        "terms": terms,
        "per_contrast": per_contrast,
        "numbers": {"real": _public(t.numbers), "fitted": _public(num)},
        "halo_shape": psf.describe(props.psf_sigma_px),
        "black_dn": black,
        "_state": (t, renders, psf),
    }


def fit_state(fit: dict) -> tuple:
    """``(targets, renders, psf)`` of a :func:`fit_camera` result (its :class:`FrameTargets`, its
    :class:`TwinRenders` cache and its PSF): what :func:`evaluate` needs to measure other camera properties on it."""
    return fit["_state"]


def target_values(terms: dict) -> dict:
    """The Sun-line shape rms and the lit-region IoU back from :func:`cost_terms`' normalised terms (each term is
    its miss over the tolerance: ``SUN_LINE_RMS_MAX`` for the rms, ``1 - IOU_MIN`` for ``1 - IoU``)."""
    return {
        "sun_line_shape_rms": SUN_LINE_RMS_MAX * terms["sun_line_shape"],
        "lit_iou": 1.0 - (1.0 - IOU_MIN) * terms["lit_iou"],
    }


def valley(fit: dict, gammas, options: CameraFitOptions = CameraFitOptions()) -> list[dict]:
    """The cost along the response curve's exponent: for each of ``gammas``, the rest (core, halo, veil; contrast
    and gains of the best fit) refitted with gamma held."""
    t, renders, psf = fit_state(fit)
    best = CameraProperties(**{**fit["best"], "white_balance_rgb": tuple(fit["best"]["white_balance_rgb"])})
    out = []
    for g in gammas:
        props, _ = _minimise(t, renders, dataclasses.replace(best, response_gamma=float(g)), options, fixed_gamma=g)
        props = solve_white_balance(t, *renders.get(props.albedo_map_contrast), psf, props)
        cost, terms, num = evaluate(t, renders, props)
        out.append({"properties": dataclasses.asdict(props), "cost": cost, "terms": terms, "numbers": _public(num)})
    return out


def _public(numbers: dict) -> dict:
    """The numbers as JSON (the lit mask left out, the Sun-line profile as a list)."""
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in numbers.items() if k != "lit"}


def write_fit(path: Path, fit: dict) -> None:
    """``fit`` as JSON (its internal state left out)."""
    Path(path).write_text(json.dumps({k: v for k, v in fit.items() if not k.startswith("_")}, indent=1, default=float))


def law_set(law) -> str:
    """The ``--set`` string that makes ``law`` (a :class:`marsopnav.scenes.photometry.PhotometricLaw`) the scene's."""
    p = law.params()
    body = ", ".join(f"{k}={v:.6g}" for k, v in p.items() if k != "law")
    return f'scene.photometry={{law="{p["law"]}", {body}}}'


def haze_scene(optical_depth: float, law=None, albedo_v: float | None = None) -> list[str]:
    """The ``--set`` strings of the single-scatter haze of ``optical_depth`` (every other haze parameter
    :class:`marsopnav.scenes.atmosphere.DustHaze`'s literature value), the surface law ``law`` under it and the
    law's V albedo ``albedo_v`` (``scene.albedo``; None: the renderer's clear-sky solution)."""
    sets = (
        []
        if optical_depth <= 0
        else [f'scene.atmosphere={{optical_depth={optical_depth:.4g}, model="single-scatter"}}']
    )
    if law is not None:
        sets.append(law_set(law))
    if albedo_v is not None:
        sets.append(f"scene.albedo={albedo_v:.5g}")
    return sets


def mallama_under_haze(law, tables, n: int = 32):
    """``(w, residuals)``: the single-scattering albedo that gives ``law`` Mallama's p_V seen through the haze
    ``tables`` (None: clear) and its phase-curve residuals there (``albedo_for_geometric`` and
    ``phase_curve_residuals`` of :mod:`marsopnav.scenes.phase_curve`; ``n`` the disk integral's resolution)."""
    from marsopnav.scenes import phase_curve as pc

    w = pc.albedo_for_geometric(law, pc.MARS_GEOMETRIC_ALBEDO["V"], n, haze=tables)
    return w, pc.phase_curve_residuals(law, w, n=n, haze=tables)


def surface_under_haze(optical_depth: float, roughness_deg: float | None = None, n: int = 32):
    """``(law, albedo_v, rms_0_50_mag, rms_50_120_mag)``: the Hapke surface that keeps Mallama's curve seen through
    the haze of ``optical_depth`` (0: clear), its roughness held at ``roughness_deg`` when given
    (:func:`marsopnav.scenes.phase_curve.fit_hapke` with ``haze`` and ``fixed``; the tabulated
    :data:`marsopnav.scenes.phase_curve.MARS_SURFACE_UNDER_HAZE` where it holds the pair, else fitted: minutes under a
    haze), and its V albedo for the renderer (None when clear): the renderer's clear-sky V node of that law
    (:func:`marsopnav.scenes.reflectance.mars_albedo_v`) times the ratio of the single-wavelength V albedos with and
    without the haze (the haze dims the surface, so the same geometric albedo needs a brighter one)."""
    from marsopnav.scenes import phase_curve as pc
    from marsopnav.scenes.atmosphere import DustHaze
    from marsopnav.scenes.reflectance import mars_albedo_v

    tau = round(float(optical_depth), 4)
    held = None if roughness_deg is None else round(float(roughness_deg), 2)
    if tau <= 0 and held is None:
        law = pc.default_mars_law()
        r = pc.phase_curve_residuals(law, pc.MARS_HAPKE_W_V, n=n)
        return law, None, r.rms_0_50_mag, r.rms_50_120_mag
    tables = pc.mars_haze_tables(DustHaze(optical_depth=tau, model="single-scatter")) if tau > 0 else None
    if (tau, held) in pc.MARS_SURFACE_UNDER_HAZE:
        law = pc.MARS_SURFACE_UNDER_HAZE[(tau, held)]
        w, r = mallama_under_haze(law, tables, n)
    else:
        fixed = {} if held is None else {"roughness_deg": held}
        fit = pc.fit_hapke(start=pc.MARS_HAPKE_UNDER_HAZE, n=n, fixed=fixed, haze=tables)
        law, w, r = fit.law, fit.w_v, fit.residuals
    if tables is None:
        return law, None, r.rms_0_50_mag, r.rms_50_120_mag
    clear_w = pc.albedo_for_geometric(law, pc.MARS_GEOMETRIC_ALBEDO["V"], n)
    return law, mars_albedo_v(law) * w / clear_w, r.rms_0_50_mag, r.rms_50_120_mag


def fit_haze(
    record: dict,
    depths,
    camera: str = "vmc",
    overrides: list[str] | None = None,
    options: CameraFitOptions = CameraFitOptions(contrast_grid=(REAL_FRAME_MAP_CONTRAST,)),
    log=None,
    roughnesses=(None,),
) -> dict:
    """The haze's optical depth fitted to the real frame of a twin ``record`` through the twin's own chain: at each
    of ``depths`` (and each surface roughness of ``roughnesses``, None: fitted with the rest), the surface law
    refitted under that haze to keep Mallama's curve (:func:`surface_under_haze`), the twin rendered with both, and
    the camera refitted on it (:func:`fit_camera`, ``options``); the cost is :func:`fit_camera`'s, issue 14's
    targets, among them the limb (the Sun line's rim and the light just outside the limb) and the twilight band (the
    lit region's cusps, the light past the terminator) that the haze moves. Returns every case's row (its camera,
    cost, terms, the limb and twilight numbers and the law's phase-curve rms), ``best`` (the lowest cost),
    ``best_keeping_mallama_numpy`` (the lowest among the cases whose surface law meets issue 4's aims, 0.05 / 0.08
    mag, in the NumPy disk integral without the albedo map: ``keeps_mallama_numpy``; a necessary condition only. The
    twin's depth is chosen after it by the rendered check with the map, validate's ``phase_curve_real_frame_scene``,
    which 0.02 misses although its NumPy curve keeps the aims; see
    :data:`marsopnav.fidelity.validate.REAL_FRAME_SCENE`) and ``parabola_depth`` (the vertex of a parabola through
    the three lowest costs over the depths
    of the first roughness, where it lies inside the grid)."""
    from marsopnav.scenes.phase_curve import AIM_RMS_0_50_MAG, AIM_RMS_50_120_MAG

    say = log or (lambda *_: None)
    taus = check_optical_depths(depths, "fit_haze: optical depths")
    prepared = fit_setup(record, camera, overrides)  # checks the record; the same for every depth
    rows = []
    real = {}
    for theta in roughnesses:
        for tau in taus:
            law, albedo_v, rms_low, rms_high = surface_under_haze(tau, theta)
            clear_default = tau <= 0 and theta is None
            sets = haze_scene(tau, None if clear_default else law, albedo_v)
            fit = fit_camera(record, camera, [*(overrides or []), *sets], options, log, prepared)
            num, real = fit["numbers"]["fitted"], fit["numbers"]["real"]
            keeps = rms_low <= AIM_RMS_0_50_MAG and rms_high <= AIM_RMS_50_120_MAG
            terms = fit["terms"]
            rows.append(
                {
                    "optical_depth": tau,
                    "roughness_held_deg": theta,
                    "scene": sets,
                    "law": law.params(),
                    "albedo_v": albedo_v,
                    "mallama_rms_mag": [rms_low, rms_high],
                    "keeps_mallama_numpy": bool(keeps),
                    "camera": fit["best"],
                    "camera_overrides": fit["overrides"],
                    "cost": fit["cost"],
                    "terms": terms,
                    **target_values(terms),
                    "limb_twilight": {k: num[k] for k in ("sun_ratio_0p9", "sun_m0p7", "edge_width_px")}
                    | {"ring_5-10": num["rings"].get("5-10")},
                }
            )
            r = rows[-1]
            say(
                f"tau {tau:g}, roughness {'fitted' if theta is None else theta}: cost {r['cost']:.3f}, Mallama "
                f"{rms_low:.4f} / {rms_high:.4f} mag ({'kept' if keeps else 'missed'}), IoU {r['lit_iou']:.4f}, "
                f"Sun line {r['sun_line_shape_rms']:.4f}"
            )
    kept = [r for r in rows if r["keeps_mallama_numpy"]]
    first = [r for r in rows if r["roughness_held_deg"] == roughnesses[0]]
    return {
        "rows": rows,
        "best": min(rows, key=lambda r: r["cost"]),
        "best_keeping_mallama_numpy": min(kept, key=lambda r: r["cost"]) if kept else None,
        "parabola_depth": _parabola_vertex([(r["optical_depth"], r["cost"]) for r in first]),
        "real": {k: real.get(k) for k in ("sun_ratio_0p9", "sun_m0p7", "edge_width_px")}
        | {"ring_5-10": real.get("rings", {}).get("5-10")},
    }


def _parabola_vertex(points) -> float | None:
    """The vertex of the parabola through the three lowest of ``points`` ``(x, y)``, or None where it is no
    minimum or lies outside their span."""
    if len(points) < 3:
        return None
    low = sorted(points, key=lambda p: p[1])[:3]
    x, y = np.array([p[0] for p in low]), np.array([p[1] for p in low])
    a, b, _ = np.polyfit(x, y, 2)
    if a <= 0:
        return None
    v = float(-b / (2 * a))
    return v if x.min() <= v <= x.max() else None
