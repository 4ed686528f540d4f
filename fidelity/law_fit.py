"""The surface's photometric law fitted to a real frame's resolved photometry, jointly with Mallama's phase curve
(issue 14: the law's shape across the disk, which a disk-integrated fit does not pin down).

The fast model is the twin's own render relit: one Mitsuba render of the twin (its scene, haze included, at the
fitted pose) gives the electron rate ``e_0``; for a trial law ``f`` (albedo parameter ``w`` solved for Mallama's
p_V through the haze, :func:`marsopnav.scenes.phase_curve.albedo_for_geometric`) each pixel is scaled by the ratio
of the law's reflectance to the render law's, ``e = e_0 R_f / R_0`` with ``R = mean over the pixel's sub-pixels of
mu0 f(mu0, mu, g; w)`` at each sub-pixel's exact geometry on the IAU ellipsoid (:class:`PixelGeometry`; the local
phase ``g`` spans about 49-75 deg over the real frame's disk). The map's modulation is law-independent to first
order (the renderer inverts the law per texel, issue 14 part 1), so it cancels in the ratio; the haze's own light
(the limb's path radiance, the twilight past the terminator, where ``R_0 = 0`` and ``e_0`` is kept) is carried at
the render law's value, a second-order error at the twin's optical depth 0.01. The model's error shows where a
fitted law is rendered in full (the README's Sim-to-real compares fit-law's Sun-line and IoU with the full twin's).

The camera is held (the ``vmc`` preset: response curve, PSF, veil; white balance re-solved per law), and the frame
is scored by :func:`marsopnav.fidelity.camera_fit.cost_terms` (issue 14's targets over their tolerances: Sun-line
shape, lit-region IoU, halo rings, edge width, detail). The phase curve enters as a hinge on a surrogate of the
*rendered* check ``phase_curve_real_frame_scene`` (the graded one, with the Viking map): the NumPy curve of the trial
law at the check's phases plus the rendered-minus-NumPy residual of the render law at the same phases
(:func:`rendered_minus_numpy`, from validate's rendered residuals), whose rms must stay below
:data:`MALLAMA_SURROGATE_LIMITS_MAG`. That residual is mostly the map's (the rendered check samples the Viking map
at one fixed sub-observer longitude; without the map the rendered and NumPy curves of the start law agree to about
0.007 mag): at the twin's scene it makes the rendered disk 0.04-0.07 mag brighter than the NumPy one from 40 deg
phase on, so a law fitted to the surrogate alone can pass the graded check while its map-free curve, the one that
stands for Mallama's longitude-averaged observations, misses (measured: 0.131 mag over 50-120 deg, README
Sim-to-real). The map-free NumPy curve is therefore held too, below :data:`MALLAMA_NUMPY_LIMITS_MAG`, on the 2-deg
grid :data:`MAP_FREE_PHASES_DEG` on which validate reports it (not at the 11 check phases, where the adopted law's
50-120 deg rms is 0.0798 against 0.0810 on the grid); ``map_free=False`` drops that hinge (:func:`row_penalty`).
"""

from __future__ import annotations

import dataclasses
import re
import time
from dataclasses import dataclass

import numpy as np

from marsopnav.scenes.errors import UserInputError

#: The phases (deg) of validate's rendered phase-curve check (:func:`marsopnav.fidelity.validate.check_phase_curve`).
CHECK_PHASES_DEG = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 75.0, 90.0, 105.0, 120.0)

#: The Hapke parameters :func:`fit_law` varies, with their bounds (the albedo ``w`` is solved, not free).
LAW_FIT_PARAMETERS = ("b", "c", "roughness_deg", "b0", "h")
LAW_FIT_BOUNDS = {"b": (0.0, 0.6), "c": (0.0, 1.0), "roughness_deg": (5.0, 45.0), "b0": (0.0, 1.0), "h": (0.02, 0.5)}

#: The camera properties :func:`fit_law` may free with the law (:class:`marsopnav.fidelity.camera_fit.CameraProperties`
#: names), their bounds (those of ``marsopnav fit-camera``) and the Nelder-Mead steps.
CAMERA_FIT_BOUNDS = {
    "response_gamma": (0.5, 3.0),
    "psf_sigma_px": (0.5, 8.0),
    "halo_fraction": (0.0, 0.95),
    "veiling_glare": (0.0, 0.5),
}
CAMERA_FIT_STEPS = {"response_gamma": 0.15, "psf_sigma_px": 0.4, "halo_fraction": 0.08, "veiling_glare": 0.01}

#: The surrogate's limits (rms, mag, 0-50 and 50-120 deg): issue 4's aims (0.05, 0.08) less a margin of 0.004 mag
#: for the surrogate's own error (the map's share of the rendered residual is taken as law-independent).
MALLAMA_SURROGATE_LIMITS_MAG = (0.046, 0.076)

#: The limits (rms, mag, 0-50 and 50-120 deg) of the map-free NumPy curve on :data:`MAP_FREE_PHASES_DEG` (the
#: grid of validate's reported "without the map" number): issue 4's aims (the curve is the law's own, no surrogate
#: error).
MALLAMA_NUMPY_LIMITS_MAG = (0.05, 0.08)


@dataclass(frozen=True)
class PixelGeometry:
    """The lit sub-pixels of a frame: ``flat`` (pixel index ``y W + x``), ``mu0``, ``mu``, ``cos_g`` (local phase)
    and ``weight`` (the natural fall-off ``cos^4`` over the sub-pixel count), frame ``shape`` ``(H, W)``."""

    flat: np.ndarray
    mu0: np.ndarray
    mu: np.ndarray
    cos_g: np.ndarray
    weight: np.ndarray
    shape: tuple

    def reflectance(self, law, albedo: float) -> np.ndarray:
        """``(H, W)``: each pixel's mean of ``mu0 f(mu0, mu, g; albedo)`` times the fall-off (0 off the lit disk)."""
        r = self.weight * self.mu0 * np.asarray(law.brdf(self.mu0, self.mu, self.cos_g, albedo), dtype=np.float64)
        h, w = self.shape
        return np.bincount(self.flat, r, minlength=h * w).reshape(h, w)


def pixel_geometry(intr, pose, surface, supersample: int = 2) -> PixelGeometry:
    """The lit sub-pixels (``supersample^2`` per pixel) of the ellipsoid seen from ``pose`` through ``intr``
    (:class:`marsopnav.fidelity.forward.Surface` for the shape, frames and Sun), traced by
    :func:`marsopnav.fidelity.forward.subpixel_hits` as :func:`marsopnav.fidelity.forward.reflectance_image` is."""
    from .forward import subpixel_hits

    n = int(supersample)
    if n < 1:
        raise UserInputError(f"pixel_geometry: supersample must be >= 1, got {supersample!r}")
    h, w = intr.height_px, intr.width_px
    t = subpixel_hits(intr, pose, surface, n)
    flat = (np.arange(h * n)[:, None] // n) * w + (np.arange(w * n)[None, :] // n)
    mu0 = t.normal_b @ t.sun_b
    lit = mu0 > 0
    return PixelGeometry(
        flat[t.hit][lit],
        mu0[lit],
        np.sum(t.normal_b * t.view_b, axis=1)[lit],
        (t.view_b @ t.sun_b)[lit],
        (t.cos4[t.hit][lit]) / (n * n),
        (h, w),
    )


@dataclass
class RelitTwin:
    """A render ``e0`` ``(H, W, 3)`` (e-/s, any scale) of ``law0`` at albedo ``w0`` relit to other laws (module
    docstring)."""

    e0: np.ndarray
    geometry: PixelGeometry
    law0: object
    w0: float

    def __post_init__(self):
        self.r0 = self.geometry.reflectance(self.law0, self.w0)

    def ratio(self, law, w: float) -> np.ndarray:
        """``R_law / R_0`` per pixel, 1 where the render law's reflectance is 0 (sky, night side)."""
        r = self.geometry.reflectance(law, w)
        return np.where(self.r0 > 0, r / np.where(self.r0 > 0, self.r0, 1.0), 1.0)

    def frame(self, law, w: float) -> np.ndarray:
        """The relit electron rate ``(H, W, 3)``."""
        return self.e0 * self.ratio(law, w)[:, :, None]


def _rms_low_high(res: np.ndarray) -> tuple[float, float]:
    """The rms (mag) of residuals at :data:`CHECK_PHASES_DEG` over 0-50 and 50-120 deg."""
    a = np.asarray(CHECK_PHASES_DEG)
    return float(np.sqrt(np.mean(res[a <= 50] ** 2))), float(np.sqrt(np.mean(res[a > 50] ** 2)))


#: The phases (deg) of the map-free NumPy curve's rms, 0-120 by 2: the default grid of
#: :func:`marsopnav.scenes.phase_curve.phase_curve_residuals`, on which validate reports
#: ``phase_curve_real_frame_scene``'s "without the map" number.
MAP_FREE_PHASES_DEG = tuple(float(a) for a in np.arange(0.0, 120.1, 2.0))


def mallama_numpy_and_surrogate(law, w: float, tables, rendered_minus_numpy: np.ndarray):
    """``((low, high), (low, high))``: the rms (0-50, 50-120 deg) of ``law``'s map-free NumPy curve through the
    haze ``tables`` against Mallama's on :data:`MAP_FREE_PHASES_DEG` (validate's reported "without the map"
    statistic, :func:`marsopnav.scenes.phase_curve.phase_curve_residuals` at ``n`` 32), and of the rendered check
    predicted for it at :data:`CHECK_PHASES_DEG` (that curve there plus ``rendered_minus_numpy``, mag per phase).
    One disk integral over the union of the two phase sets."""
    from marsopnav.scenes.phase_curve import disk_integrated_reflectance, mallama_v, v_magnitude

    a = np.union1d(MAP_FREE_PHASES_DEG, CHECK_PHASES_DEG)
    res = v_magnitude(disk_integrated_reflectance(law, a, w, 32, tables)) - mallama_v(a)
    grid = res[np.searchsorted(a, MAP_FREE_PHASES_DEG)]
    g = np.asarray(MAP_FREE_PHASES_DEG)
    numpy_rms = float(np.sqrt(np.mean(grid[g <= 50] ** 2))), float(np.sqrt(np.mean(grid[g > 50] ** 2)))
    return numpy_rms, _rms_low_high(res[np.searchsorted(a, CHECK_PHASES_DEG)] + rendered_minus_numpy)


def row_penalty(numpy_rms, surrogate_rms, map_free: bool) -> float:
    """The phase-curve penalty of one trial law: the surrogate's hinge at :data:`MALLAMA_SURROGATE_LIMITS_MAG`
    plus, with ``map_free``, the map-free NumPy curve's at :data:`MALLAMA_NUMPY_LIMITS_MAG`
    (:func:`mallama_numpy_and_surrogate`'s two pairs)."""
    penalty = hinge_penalty(surrogate_rms, MALLAMA_SURROGATE_LIMITS_MAG)
    if map_free:
        penalty += hinge_penalty(numpy_rms, MALLAMA_NUMPY_LIMITS_MAG)
    return penalty


def hinge_penalty(rms_mag, limits_mag) -> float:
    """``100 (excess / 0.01 mag)^2`` summed over the two phase ranges' rms above their limits."""
    return 100.0 * sum((max(0.0, r - lim) / 0.01) ** 2 for r, lim in zip(rms_mag, limits_mag))


def rendered_minus_numpy(rendered_residual_mag, law, w: float, tables) -> np.ndarray:
    """Per phase of :data:`CHECK_PHASES_DEG`: a rendered check's residual (validate's
    ``phase_curve_real_frame_scene`` details) minus the NumPy residual of the law it rendered."""
    from marsopnav.scenes.phase_curve import disk_integrated_reflectance, mallama_v, v_magnitude

    a = np.asarray(CHECK_PHASES_DEG)
    r = np.asarray(rendered_residual_mag, dtype=float)
    if r.shape != a.shape:
        raise UserInputError(f"rendered residual: expected {len(a)} values at {CHECK_PHASES_DEG} deg, got {r.shape}")
    return r - (v_magnitude(disk_integrated_reflectance(law, a, w, 32, tables)) - mallama_v(a))


def rendered_check_of_report(data, what: str) -> dict:
    """The ``phase_curve_real_frame_scene`` check of a validate report.json ``data``, its contents checked before
    any render: ``details`` a table, ``residual_mag`` :data:`CHECK_PHASES_DEG`'s count of finite numbers,
    ``phase_deg`` (where recorded) those phases; else :class:`UserInputError` naming ``what`` and the key."""
    checks = data.get("checks") if isinstance(data, dict) else None
    checks = checks if isinstance(checks, list) else []
    found = [c for c in checks if isinstance(c, dict) and c.get("name") == "phase_curve_real_frame_scene"]
    if not found:
        raise UserInputError(f"{what}: no phase_curve_real_frame_scene check (run marsopnav validate without --quick)")
    check, key = found[0], f"{what}: phase_curve_real_frame_scene"
    details = check.get("details")
    if not isinstance(details, dict):
        raise UserInputError(f"{key} details: expected a table, got {details!r}")

    def numbers(name):
        v = details.get(name)
        ok = isinstance(v, list) and len(v) == len(CHECK_PHASES_DEG)
        ok = ok and all(isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in v)
        if not ok:
            raise UserInputError(
                f"{key} details.{name}: expected {len(CHECK_PHASES_DEG)} finite numbers (one per phase of "
                f"{list(CHECK_PHASES_DEG)} deg), got {v!r}"
            )
        return v

    if "residual_mag" not in details:
        raise UserInputError(f"{key}: no residual_mag in its details (run marsopnav validate without --quick)")
    numbers("residual_mag")
    if "phase_deg" in details and any(abs(a - b) > 1e-6 for a, b in zip(numbers("phase_deg"), CHECK_PHASES_DEG)):
        raise UserInputError(f"{key} details.phase_deg {details['phase_deg']!r}: expected {list(CHECK_PHASES_DEG)}")
    return check


def report_scene_sets(check: dict) -> list[str] | None:
    """The ``--set`` strings a validate ``phase_curve_real_frame_scene`` check (its report.json entry) rendered:
    ``details["scene_sets"]`` (recorded since fit-law's scene guard), else the ``; scene: ...`` tail of its
    ``target`` (older reports); None when neither is there."""
    details = check.get("details")
    sets = details.get("scene_sets") if isinstance(details, dict) else None
    if isinstance(sets, list) and all(isinstance(x, str) for x in sets):
        return list(sets)
    target = check.get("target")
    if not isinstance(target, str) or "; scene: " not in target:
        return None
    return re.split(r", (?=scene\.)", target.split("; scene: ", 1)[1])


def require_same_scene(report_sets, fit_sets, what: str) -> None:
    """Raise :class:`UserInputError` naming ``what`` (the report) unless the ``scene`` the ``--set`` strings
    ``report_sets`` give (the report's rendered check) is the one ``fit_sets`` give (the scene fit-law starts from):
    the surrogate's offset is the report's rendered residual minus the *start* law's NumPy residual (module
    docstring), which is that law's only if the report rendered it."""
    from marsopnav.renderer.config_load import apply_overrides

    if report_sets is None:
        raise UserInputError(
            f"{what}: its phase_curve_real_frame_scene check does not record the scene it rendered (no "
            "details.scene_sets, no '; scene: ' in its target)"
        )
    got = apply_overrides({}, list(report_sets)).get("scene", {})
    want = apply_overrides({}, list(fit_sets)).get("scene", {})
    if got != want:
        keys = sorted(k for k in set(got) | set(want) if got.get(k) != want.get(k))
        diff = "; ".join(f"scene.{k}: report {got.get(k)!r}, fit-law's start {want.get(k)!r}" for k in keys)
        raise UserInputError(
            f"{what}: rendered with another scene than the one fit-law starts from ({diff}); run marsopnav validate "
            "with the start scene, or pass --set to start from the report's"
        )


def fit_law(
    record: dict,
    rendered_residual_mag,
    camera: str = "vmc",
    overrides: list[str] | None = None,
    free: tuple = LAW_FIT_PARAMETERS,
    camera_free: tuple = (),
    max_evaluations: int = 150,
    spp: int = 16,
    log=None,
    map_free: bool = True,
) -> dict:
    """Fit the Hapke parameters ``free`` (of :data:`LAW_FIT_PARAMETERS`) of the twin scene ``overrides`` (its
    ``scene.photometry`` the start, its haze held) to the real frame of a twin ``record``, the camera preset held
    but for ``camera_free`` (of :data:`CAMERA_FIT_BOUNDS`: the response curve trades with the law's shape),
    jointly with the phase-curve surrogate (module docstring; ``rendered_residual_mag``: validate's rendered
    residuals of the start law). Nelder-Mead on the frame cost plus ``100 (excess / 0.01)^2`` for each surrogate
    rms above its limit and, with ``map_free``, for each rms of the map-free NumPy curve above
    :data:`MALLAMA_NUMPY_LIMITS_MAG` (module docstring). Returns the start's and the best law's rows (cost, terms,
    Sun-line rms, IoU, surrogate and NumPy Mallama rms) and the scan of evaluations."""
    from scipy.optimize import minimize

    from marsopnav.renderer.camera import Pose
    from marsopnav.renderer.config_schema import RenderImageConfig
    from marsopnav.renderer.setup import build_setup
    from marsopnav.scenes import phase_curve as pc
    from marsopnav.scenes.atmosphere import DustHaze

    from . import camera_fit as cf
    from .report import surface_of, twin_tables
    from .twin import twin_psf

    say = log or (lambda *_: None)
    unknown = [k for k in free if k not in LAW_FIT_PARAMETERS] + [k for k in camera_free if k not in CAMERA_FIT_BOUNDS]
    dup = sorted({k for k in (*free, *camera_free) if (*free, *camera_free).count(k) > 1})
    if dup:
        raise UserInputError(f"fit_law: {', '.join(dup)} named twice in the free parameters {free!r}, {camera_free!r}")
    if unknown or not free:
        raise UserInputError(
            f"fit_law: free parameters from {LAW_FIT_PARAMETERS} and {tuple(CAMERA_FIT_BOUNDS)}, got {free!r}, "
            f"{camera_free!r}"
        )
    t0 = time.perf_counter()
    overrides = list(overrides or [])
    pose = Pose(np.array(record["pose"]["position_km"]), np.array(record["pose"]["dcm_cn"]))
    cfg = RenderImageConfig.model_validate(twin_tables(camera, record["epoch_utc"], overrides, pose, spp))
    setup = build_setup(cfg)
    law0 = cfg.scene.photometry.build()
    if law0.name != "hapke":
        raise UserInputError(f"fit_law: the scene's law is {law0.name!r}; the fit varies Hapke's parameters")
    atm = cfg.scene.atmosphere
    tau = 0.0 if atm is None else float(atm.optical_depth)
    tables = pc.mars_haze_tables(DustHaze(optical_depth=tau, model="single-scatter")) if tau > 0 else None
    psf = twin_psf(cfg.optics, setup.optics.psf_kernel)
    sensor = setup.sensor
    t = cf.frame_targets(record, float(getattr(sensor, "black_offset_dn", 0)))
    contrast = float(cfg.scene.albedo_map_contrast)
    props0 = cf.CameraProperties.of_setup(cfg, sensor, contrast)
    renders = cf.TwinRenders(record, camera, overrides, spp, psf)
    e0, _ = renders.get(contrast)
    w_of = _memo_by_params(lambda law: pc.albedo_for_geometric(law, pc.MARS_GEOMETRIC_ALBEDO["V"], 32, haze=tables))
    w0 = w_of(law0)
    relit = RelitTwin(e0, pixel_geometry(setup.intrinsics, pose, surface_of(setup)), law0, w0)
    offset = rendered_minus_numpy(rendered_residual_mag, law0, w0, tables)
    say(f"fit_law: render and geometry {time.perf_counter() - t0:.0f} s")
    bounds = [LAW_FIT_BOUNDS[k] for k in free] + [CAMERA_FIT_BOUNDS[k] for k in camera_free]
    scan = []

    def row(law, camera_values=()):
        w = w_of(law)
        e = relit.frame(law, w)
        halos = [psf.halo_part(e[:, :, k]) for k in range(3)]
        fake = _Renders(e, halos, psf)
        props = dataclasses.replace(props0, **dict(zip(camera_free, map(float, camera_values))))
        props = cf.solve_white_balance(t, e, halos, psf, props)
        cost, terms, num = cf.evaluate(t, fake, props)
        numpy_rms, surrogate_rms = mallama_numpy_and_surrogate(law, w, tables, offset)
        penalty = row_penalty(numpy_rms, surrogate_rms, map_free)
        return {
            "law": law.params(),
            "w_v": w,
            "cost": cost,
            "penalty": penalty,
            "terms": terms,
            **cf.target_values(terms),
            "sun_ratio_0p9": num["sun_ratio_0p9"],
            "mallama_surrogate_rms_mag": list(surrogate_rms),
            "mallama_numpy_rms_mag": list(numpy_rms),
            "white_balance_rgb": list(props.white_balance_rgb),
            "camera": {k: getattr(props, k) for k in camera_free},
        }

    def law_of(x):
        return dataclasses.replace(law0, **{k: float(v) for k, v in zip(free, x[: len(free)])})

    def objective(x):
        if any(not lo <= v <= hi for v, (lo, hi) in zip(x, bounds)):
            return 1e6
        try:
            r = row(law_of(x), x[len(free) :])
        except ValueError:  # p_V out of the law's reach
            return 1e6
        scan.append(r)
        if len(scan) % 10 == 0:
            best = min(scan, key=lambda s: s["cost"] + s["penalty"])
            say(
                f"  {len(scan)} evaluations ({time.perf_counter() - t0:.0f} s): best cost {best['cost']:.3f} + "
                f"{best['penalty']:.3f}, Sun line {best['sun_line_shape_rms']:.4f}, IoU {best['lit_iou']:.4f}"
            )
        return r["cost"] + r["penalty"]

    start = row(law0)
    say(f"start: cost {start['cost']:.3f}, Sun line {start['sun_line_shape_rms']:.4f}, IoU {start['lit_iou']:.4f}")
    x0 = np.array([getattr(law0, k) for k in free] + [getattr(props0, k) for k in camera_free], dtype=float)
    steps = {"b": 0.05, "c": 0.15, "roughness_deg": 4.0, "b0": 0.15, "h": 0.03, **CAMERA_FIT_STEPS}
    step = np.array([steps[k] for k in (*free, *camera_free)])
    simplex = np.vstack([x0, x0 + np.diag(step)])
    for j, (lo, hi) in enumerate(bounds):  # keep the initial simplex inside the bounds
        simplex[:, j] = np.clip(simplex[:, j], lo, hi)
        if simplex[j + 1, j] == x0[j]:
            simplex[j + 1, j] = x0[j] - step[j]
    sol = minimize(
        objective,
        x0,
        method="Nelder-Mead",
        options={"initial_simplex": simplex, "maxfev": int(max_evaluations), "xatol": 1e-3, "fatol": 1e-3},
    )
    best = row(law_of(sol.x), sol.x[len(free) :])
    return {
        "start": start,
        "best": best,
        "free": list(free),
        "camera_free": list(camera_free),
        "optical_depth": tau,
        "map_free": bool(map_free),
        "evaluations": len(scan),
        "seconds": time.perf_counter() - t0,
        "camera_held": dataclasses.asdict(props0),
        "scan": scan,
        "_relit": relit,
    }


class _Renders:
    """A :class:`marsopnav.fidelity.camera_fit.TwinRenders` stand-in holding one relit frame."""

    def __init__(self, e, halos, psf):
        self.e, self.halos, self.psf = e, halos, psf

    def get(self, _contrast):
        return self.e, self.halos


def _memo_by_params(fn):
    """``fn(law)`` memoised on the law's parameters."""
    memo = {}

    def wrapped(law):
        key = tuple(sorted(law.params().items()))
        if key not in memo:
            memo[key] = fn(law)
        return memo[key]

    return wrapped
