"""``marsopnav validate``: the project's fidelity checks in one run, each with its target, pass or fail visibly.

Each check is a function returning a :class:`Check` (value, target, passed, details); :func:`run_checks` runs them
(a reduced size with ``quick``) and :func:`write_report` writes ``report.md`` with a table and the figures. The
checks and where their targets come from:

* ``radiometry``: the sub-solar pixel of a uniform Lambert sphere at zero phase against ``L = A E_band / pi``
  (REFERENCE section 4; the render tests' 0.5 %).
* ``label_geometry``: the navigation layer's lit-limb points of a PSF-free render against the exact limb conic of
  the labels (:func:`marsopnav.nav.limb.limb_offsets_px`): median absolute offset below 0.5 px (a sub-pixel limb).
* ``phase_curve``: the rendered V(1, alpha) of the default law against Mallama and Hilton (2018), rms 0.05 mag over
  0-50 deg and 0.08 over 50-120 deg, and the geometric albedos (V only when quick) within 5 % of Mallama et al.
  (2017) (the phase-curve command's aims).
* ``phase_curve_real_frame_scene``: the same with the real frame's twin scene (:data:`REAL_FRAME_SCENE`: its haze,
  the surface law fitted under it, the map and its contrast): issue 14's "the same fitted scene parameters keep
  the phase curve (Mallama) and UBVRI albedos within their current tolerances" (not in quick mode, like the twin);
  the same law and haze without the map (NumPy disk integral) is reported beside it, not graded.
* ``emva_<preset>``: the EMVA 1288 characterisation of each physical sensor preset recovers its gain and read
  noise within 3 % (the EMVA tests' tolerance; 6 % for the smaller quick measurement), the read noise only where
  it exceeds 1 DN (below that the quantisation hides it).
* ``mc_noise``: the Monte-Carlo noise of a uniform sphere falls at least as ``1 / sqrt(spp)`` (ratio >= 1.6 from 4
  to 16 spp; stratified sampling does better) and at 16 spp lies below the photon shot noise of a pixel filled to
  80 % of a 13,500 e- well (the cmos-space preset), so that a render's noise is the camera's.
* ``twin_*``: the twin of the real VMC frame (``../shared/data/real``; not in quick mode) with the scene of
  :data:`REAL_FRAME_SCENE`: one check per issue 14 target (:mod:`marsopnav.fidelity.realism`: band-pass detail
  within a factor 1.3, edge width and each halo ring within 20 %, Sun-line shape rms <= 0.03, R/G and B/G within
  5 %, lit-region IoU >= 0.98), real and twin side by side; the pose and the measurement methods' errors (the
  sim-to-real gap, issue 10 part 4) are reported.
* ``relief_limb``: a 20 km mountain on the limb moves the rendered limb as its label says, within 0.3 px.
* ``haze_attenuation``: an absorbing haze dims the surface by ``exp(-2 tau)`` seen and lit from overhead, within
  2 % (the haze's limb glow is measured by ``twin``'s halo rings, not checked here).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from marsopnav.renderer.config_schema import RenderImageConfig
from marsopnav.renderer.setup import build_setup
from marsopnav.scenes.errors import UserInputError

from . import REAL_FRAME_SCENE_TABLE


@dataclass
class Check:
    """One check's outcome: ``status`` is ``pass``, ``fail``, ``skipped`` (with the reason in ``details``) or
    ``reported`` (a number with no target of its own)."""

    name: str
    target: str
    value: str
    status: str
    seconds: float = 0.0
    details: dict = field(default_factory=dict)
    figure: str | None = None


def _setup(scene: dict, camera: dict, spp: int, seed: int = 0, sampler: str = "multijitter"):
    data = {
        "scene": scene,
        "camera": camera,
        "render": {"spp": spp, "seed": seed, "sampler": sampler},
        "sensor": {"mode": "none"},
    }
    return build_setup(RenderImageConfig.model_validate(data))


def _lambert_sphere(
    res: int, spp: int, seed: int, sun=(1.0, 0.0, 0.0), albedo: float = 0.3, sampler: str = "multijitter"
):
    r = 3396.19
    return _setup(
        {
            "albedo_map": "none",
            "reflectance_spectrum": "flat",
            "albedo": albedo,
            "radii_km": [r] * 3,
            "photometry": "lambert",
            "sun_direction": list(sun),
            "sun_distance_au": 1.0,
            "mesh_level": 6,
        },
        {
            "position_km": [20000.0, 0.0, 0.0],
            "resolution_px": [res, res],
            "sensor_size_mm": [10.0, 10.0],
            "fov_deg": 55.0,
            "spectral_response": "flat:500:600",
        },
        spp,
        seed,
        sampler,
    )


def check_radiometry(quick: bool) -> Check:
    from marsopnav.scenes.spectra import solar_irradiance_1au, spectral_response

    res = 33 if quick else 65
    img = _lambert_sphere(res, 16 if quick else 64, 11).render().radiance_w_per_m2_sr
    e_band = float(np.sum(spectral_response("flat:500:600") * solar_irradiance_1au()))
    expected = 0.3 * e_band / np.pi
    c = res // 2
    err = float(img[c, c] / expected - 1.0)
    return Check(
        "radiometry",
        "abs(L / (A E / pi) - 1) <= 0.5 %",
        f"{100 * err:+.3f} %",
        "pass" if abs(err) <= 0.005 else "fail",
        details={"rendered": float(img[c, c]), "expected": expected},
    )


def check_label_geometry(quick: bool) -> Check:
    from marsopnav.nav.limb import LimbOptions, limb_offsets_px, lit_limb_points
    from marsopnav.nav.measurement import CameraModel

    res = 96 if quick else 256
    setup = _setup(
        {"albedo_map": "none", "photometry": "lambert", "sun_direction": [0.8, 0.6, 0.0], "sun_distance_au": 1.5},
        {"position_km": [12000.0, 0.0, 0.0], "resolution_px": [res, res], "fov_deg": 45.0},
        16,
    )
    result = setup.render()
    intr = setup.intrinsics
    cam = CameraModel(intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px, intr.width_px, intr.height_px)
    sun_cam = setup.pose.dcm_cn @ setup.sun_direction_inertial
    pts = lit_limb_points(result.electrons_per_s, cam, sun_cam, LimbOptions())
    r_true = -setup.pose.dcm_cn @ setup.pose.position_km
    off = limb_offsets_px(pts, cam, r_true, setup.dcm_bn @ setup.pose.dcm_cn.T, setup.inputs.spec.radii_km)
    med = float(np.median(np.abs(off))) if len(off) else float("nan")
    return Check(
        "label_geometry",
        "median abs(limb point - label conic) <= 0.5 px",
        f"{med:.3f} px ({len(off)} points)",
        "pass" if np.isfinite(med) and med <= 0.5 else "fail",
        details={"median_signed_px": float(np.median(off)) if len(off) else None},
    )


def check_phase_curve(quick: bool, out_dir: Path, scene_sets=(), name: str = "phase_curve") -> Check:
    """The rendered V(1, alpha) and UBVRI geometric albedos against Mallama's; ``scene_sets`` (``--set`` strings)
    change the scene (then the default Viking map is kept, as in the twin; without them the disk mean is rendered,
    as the fit)."""
    from marsopnav.renderer.config_load import apply_overrides
    from marsopnav.renderer.disk_photometry import render_disk_reflectance
    from marsopnav.scenes.phase_curve import mallama_v, v_magnitude
    from marsopnav.scenes.spectra import MARS_GEOMETRIC_ALBEDO

    scene = {} if scene_sets else {"albedo_map": "none"}
    base = apply_overrides(
        {"scene": scene, "camera": {"position_km": [20000.0, 0.0, 0.0]}, "sensor": {"mode": "none"}},
        list(scene_sets),
    )

    def build(data):
        return build_setup(RenderImageConfig.model_validate(data))

    phases = [0.0, 30.0, 60.0, 90.0] if quick else [0.0, 10, 20, 30, 40, 50, 60, 75, 90, 105, 120]
    res, spp = (48, 16) if quick else (128, 64)
    samples = render_disk_reflectance(base, phases, "V", res, spp, build)
    alpha = np.array([s.phase_deg for s in samples])
    resid = np.array([v_magnitude(s.p_phi) - mallama_v(a) for s, a in zip(samples, alpha)])
    rms1 = float(np.sqrt(np.mean(resid[alpha <= 50] ** 2)))
    rms2 = float(np.sqrt(np.mean(resid[(alpha > 50) & (alpha <= 120)] ** 2)))
    bands = ["V"] if quick else list(MARS_GEOMETRIC_ALBEDO)
    geo = {}
    for b in bands:
        p = render_disk_reflectance(base, [0.0], b, res, spp, build)[0].p_phi
        geo[b] = float(100 * (p / MARS_GEOMETRIC_ALBEDO[b] - 1))
    ok = rms1 < 0.05 and rms2 < 0.08 and all(abs(v) <= 5.0 for v in geo.values())
    fig = _plot_phase(out_dir, alpha, resid, name)
    return Check(
        name,
        "rms <= 0.05 mag (0-50 deg), <= 0.08 (50-120); albedos within 5 %"
        + (f"; scene: {', '.join(scene_sets)}" if scene_sets else ""),
        f"{rms1:.3f} / {rms2:.3f} mag; albedo errors " + ", ".join(f"{b} {v:+.1f} %" for b, v in geo.items()),
        "pass" if ok else "fail",
        details={
            "phase_deg": alpha.tolist(),
            "residual_mag": resid.tolist(),
            "albedo_error_pct": geo,
            "scene_sets": list(scene_sets),
        },
        figure=fig,
    )


def _plot_phase(out_dir: Path, alpha, resid, name: str = "phase_curve") -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot(alpha, resid, "o-")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("phase, deg")
    ax.set_ylabel("rendered - Mallama, mag")
    ax.set_title("V(1, alpha) residual")
    fig.tight_layout()
    fig.savefig(out_dir / f"{name}.png", dpi=90)
    plt.close(fig)
    return f"{name}.png"


def check_emva(preset: str, quick: bool) -> Check:
    from marsopnav.renderer.emva import characterize
    from marsopnav.renderer.sensor import load_preset, sensor_params_from_dict

    params = sensor_params_from_dict(load_preset(preset))
    # EMVA 1288 Release 4 "Linear" characterises a linear camera: a preset with a response curve (vmc's fitted
    # response_gamma) is characterised before that curve, its linear detector.
    bent = params.response_gamma != 1.0
    params = dataclasses.replace(params, response_gamma=1.0)
    size = 48 if quick else 96
    r = characterize(
        params,
        np.random.default_rng(0),
        shape=(size, size),
        n_exposures=20 if quick else 40,
        n_fine=0 if quick else 49,
        n_stack=8 if quick else 16,
    )
    eg = float(r.gain_e_per_dn / params.gain_e_per_dn - 1)
    er = float(r.read_noise_e / params.read_noise_e - 1)
    tol = 0.03 if not quick else 0.06
    # A read noise below the quantisation step (sigma_d / K < 1 DN, e.g. an 8-bit camera) is hidden by the
    # quantisation noise (1/12 DN^2): EMVA 1288 cannot recover it, so only the gain is checked then.
    measurable = params.read_noise_e / params.gain_e_per_dn >= 1.0
    ok = abs(eg) <= tol and (abs(er) <= tol or not measurable)
    noise = (
        f"read noise {100 * er:+.2f} %"
        if measurable
        else (f"read noise {params.read_noise_e / params.gain_e_per_dn:.2f} DN, below 1 DN: not measurable")
    )
    return Check(
        f"emva_{preset}",
        f"gain and read noise within {100 * tol:.0f} % "
        f"({'quick: 48 px, 20 exposures' if quick else '96 px, 89 exposures'})",
        f"gain {100 * eg:+.2f} %, {noise}" + (" (the linear detector before its response curve)" if bent else ""),
        "pass" if ok else "fail",
        details={"gain_e_per_dn": float(r.gain_e_per_dn), "read_noise_e": float(r.read_noise_e)},
    )


def check_mc_noise(quick: bool) -> Check:
    res = 48 if quick else 128

    def noise(spp):
        # Independent samples: a stratified sampler converges faster than 1 / sqrt(spp) on a smooth disk.
        a, b = (
            _lambert_sphere(res, spp, seed, sun=(0.8, 0.6, 0.0), sampler="independent")
            .render()
            .radiance_w_per_m2_sr.astype(np.float64)
            for seed in (1, 2)
        )
        m = (a > 0.3 * a.max()) & (b > 0.3 * b.max())
        return float(np.std((a - b)[m]) / np.sqrt(2) / np.mean(a[m]))

    n4, n16 = noise(4), noise(16)
    ratio = n4 / n16 if n16 > 0 else float("inf")
    # Shot noise of the same pixels at the cmos-space preset's fill (80 % of 13,500 e-): the render's noise at
    # 16 spp must stay below it, or the images' noise would be the renderer's, not the camera's.
    shot = 1.0 / np.sqrt(0.8 * 13500.0)
    ok = ratio >= 1.6 and n16 < shot
    return Check(
        "mc_noise",
        "noise falls at least as 1 / sqrt(spp) (4 -> 16 spp ratio >= 1.6) and is below the "
        "shot noise at 80 % of a 13.5 ke- well at 16 spp",
        f"ratio {ratio:.2f}; {100 * n4:.3f} % and {100 * n16:.3f} % (shot noise {100 * shot:.2f} %)",
        "pass" if ok else "fail",
        details={"noise_4": n4, "noise_16": n16, "shot_noise": shot},
    )


def _body_render(
    position_b,
    sun_b,
    scene: dict,
    res: int,
    spp: int,
    fov_deg: float,
    look_at_b=None,
    epoch_utc: str = "2019-12-12T18:00:00",
):
    """A render with positions and the Sun given in Mars' body frame (converted to frame N at ``epoch_utc``)."""
    from marsopnav.scenes.ephemeris import parse_utc
    from marsopnav.scenes.orientation import dcm_body_from_inertial

    bn = dcm_body_from_inertial(parse_utc(epoch_utc).days_tdb_since_j2000)
    sc = {
        "epoch_utc": epoch_utc,
        "albedo_map": "none",
        "reflectance_spectrum": "flat",
        "albedo": 0.5,
        "sun_direction": (bn.T @ np.asarray(sun_b, dtype=float)).tolist(),
        "sun_distance_au": 1.0,
        **scene,
    }
    cam = {
        "position_km": (bn.T @ np.asarray(position_b, dtype=float)).tolist(),
        "resolution_px": [res, res],
        "fov_deg": fov_deg,
        "spectral_response": "flat:500:600",
        "up": (bn.T @ np.array([0.0, 0.0, 1.0])).tolist(),
    }
    if look_at_b is not None:
        cam["look_at_km"] = (bn.T @ np.asarray(look_at_b, dtype=float)).tolist()
    return _setup(sc, cam, spp).render()


def check_relief_limb(quick: bool, work_dir: Path) -> Check:
    """A 20 km Gaussian mountain on the limb (Lommel-Seeliger at near-zero phase: a uniformly bright disk, so the
    covered fraction of a pixel is its brightness over the disk's): the limb's outward shift per image row,
    measured as the extra coverage, against the label ``limb_topography_max_out_px``; within 0.3 px (the render
    tests' tolerance: partly covered pixels and the mesh's chords; quick mode: a coarser mesh, level 7)."""
    from marsopnav.scenes.topography import synthetic_dem

    r_km, d = 3396.19, 12000.0
    dem = work_dir / "mountain.img"
    synthetic_dem(360, lon_deg=0.0, lat_deg=0.0, height_m=20000, sigma_deg=3.0).astype(">i2").tofile(dem)
    p_hat = np.array([r_km / d, -np.sqrt(1 - (r_km / d) ** 2), 0.0])
    res, spp = (96, 16) if quick else (160, 64)
    view = dict(res=res, spp=spp, fov_deg=20.0 * res / 160, look_at_b=[r_km, 0.0, 0.0])
    law = {"photometry": "lommel_seeliger"}
    flat = _body_render(d * p_hat, p_hat, law, **view)
    relief = _body_render(d * p_hat, p_hat, {**law, "dem": str(dem), "mesh_level": 7 if quick else 8}, **view)
    a, b = flat.radiance_w_per_m2_sr.astype(np.float64), relief.radiance_w_per_m2_sr.astype(np.float64)
    full = float(np.median(a[a > 0.5 * a.max()]))
    shift = ((b - a) / full).sum(axis=1)
    label = float(relief.labels.extra["limb_topography_max_out_px"])
    err = float(shift.max() - label)
    return Check(
        "relief_limb",
        "limb shift by relief = its label within 0.3 px",
        f"measured {shift.max():.2f} px, label {label:.2f} px ({err:+.2f})",
        "pass" if abs(err) <= 0.3 else "fail",
        details={"measured_px": float(shift.max()), "label_px": label},
    )


def check_haze_attenuation(quick: bool) -> Check:
    """A purely absorbing haze of optical depth 0.3 seen and lit from overhead dims the surface by
    ``exp(-tau (1/mu0 + 1/mu)) = exp(-2 tau)``; within 2 % (the render tests' tolerance: the layers' ray-offset
    correction and the Monte-Carlo noise), 3 % in quick mode (64 spp)."""
    pos = np.array([20000.0, 0.0, 0.0])
    sun = pos / np.linalg.norm(pos)
    res, spp = 33, (64 if quick else 1024)
    tol = 0.03 if quick else 0.02  # at 64 spp the Monte-Carlo noise of the 81-pixel mean is about 1 %
    base = {"photometry": "lambert"}
    clear = _body_render(pos, sun, base, res, spp, 5.0).radiance_w_per_m2_sr
    tau = 0.3
    hazy = _body_render(
        pos, sun, {**base, "atmosphere": {"optical_depth": tau, "single_scattering_albedo": 0.0}}, res, spp, 5.0
    ).radiance_w_per_m2_sr
    ratio = float(hazy[12:21, 12:21].mean() / clear[12:21, 12:21].mean())
    err = ratio / np.exp(-2 * tau) - 1
    return Check(
        "haze_attenuation",
        f"absorbing haze: surface x exp(-2 tau) within {100 * tol:.0f} %",
        f"{100 * err:+.2f} % (ratio {ratio:.4f}, expected {np.exp(-2 * tau):.4f}, {spp} spp)",
        "pass" if abs(err) <= tol else "fail",
        details={"ratio": ratio},
    )


def real_frame_path() -> Path | None:
    """The real VMC frame in ``../shared/data/real`` beside the repository, or None where it is absent."""
    here = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
    found = sorted(here.glob("*VMC*.raw")) if here.is_dir() else []
    return found[0] if found else None


#: The real frame's capture time (its file name: 15-102 = 2015 day 102 = 12 April, 03:53:54 UTC), the twin scene's
#: ``epoch_utc`` (:data:`marsopnav.fidelity.REAL_FRAME_SCENE_TABLE`, the one place it is written).
REAL_FRAME_EPOCH_UTC = REAL_FRAME_SCENE_TABLE["epoch_utc"]


def _toml_value(value, key: str = "value") -> str:
    """A TOML value (number, string, inline table of those) as the ``--set`` syntax writes it;
    :class:`UserInputError` naming ``key`` (the preset's) for anything else."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}={_toml_value(v, f'{key}.{k}')}" for k, v in value.items()) + "}"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise UserInputError(f"{key}: {value!r} is not a number, string or table")
    return repr(value)


#: The scene of the real frame's twin: the default scene plus issue 14's fitted values: the Viking mosaic's contrast
#: stretch undone (``scene.albedo_map_contrast`` :data:`marsopnav.fidelity.REAL_FRAME_MAP_CONTRAST`, fitted on the
#: real frame jointly with the ``vmc`` preset's response curve, PSF, veil and white balance by ``marsopnav
#: fit-camera``), the single-scatter haze of optical depth 0.01 and the Hapke surface under it fitted to the real
#: frame's resolved photometry jointly with Mallama's curve (``marsopnav fit-law ... --camera-free
#: response_gamma,psf_sigma_px,halo_fraction,veiling_glare``, :mod:`marsopnav.fidelity.law_fit`; the start was the
#: surface refitted to Mallama's curve alone, :data:`marsopnav.scenes.phase_curve.MARS_SURFACE_UNDER_HAZE` at 0.01,
#: with ``scene.albedo`` 0.63116) with its V albedo under the haze (the convention of
#: :func:`marsopnav.fidelity.camera_fit.surface_under_haze`); the preset carries the camera's values, fitted with
#: that law. What chose 0.01 (before the law's fit, with the surfaces refitted to Mallama's curve alone):
#: ``marsopnav fit-haze``'s frame cost falls over the whole grid (0, 0.01, 0.02, 0.05), and its
#: ``best_keeping_mallama_numpy`` (the NumPy phase curve without the map) is 0.02; but 0.02 misses the rendered
#: check with the map (``phase_curve_real_frame_scene``: 0.108 mag over 50-120 deg against 0.08), so the twin takes
#: the thickest depth that passed that check, 0.01 (0.079 mag). A choice by hand from those two measurements, not
#: one command's output. ``scene.albedo`` is the renderer's V node of the albedo spectrum under
#: the haze (the solar-weighted band-mean convention of :func:`marsopnav.scenes.reflectance.law_band_albedos`: 0.69002
#: for the fitted law), not the single-wavelength V ``w`` that meets Mallama's p_V through the haze (0.7220).
#: The values are written once, in the ``vmc-sim2real`` job preset's ``[scene]`` table
#: (:data:`marsopnav.fidelity.REAL_FRAME_SCENE_TABLE`); these are its ``--set`` strings.
REAL_FRAME_HAZE_DEPTH = float(REAL_FRAME_SCENE_TABLE["atmosphere"]["optical_depth"])
REAL_FRAME_SCENE = tuple(
    f"scene.{key}={_toml_value(REAL_FRAME_SCENE_TABLE[key], f'vmc-sim2real.toml [scene].{key}')}"
    for key in ("albedo_map_contrast", "atmosphere", "photometry", "albedo")
)


def real_frame_law():
    """The twin scene's surface law (:data:`marsopnav.fidelity.REAL_FRAME_SCENE_TABLE`'s ``photometry``), built."""
    from marsopnav.renderer.config_schema import PhotometryConfig

    return PhotometryConfig.model_validate(REAL_FRAME_SCENE_TABLE["photometry"]).build()


def check_phase_curve_real_frame_scene(quick: bool, out_dir: Path) -> Check:
    """:func:`check_phase_curve` with :data:`REAL_FRAME_SCENE` (graded; skipped with ``quick``), plus the same law
    (:func:`real_frame_law`) and haze without the map (reported, not graded): its NumPy disk integral through the
    haze of :data:`REAL_FRAME_HAZE_DEPTH` (``w`` solved for Mallama's p_V, the fit's convention), so that the map's
    share of the rendered residual shows (the rendered check samples the Viking map at one fixed sub-observer
    longitude). The map-free rms is on :func:`marsopnav.scenes.phase_curve.phase_curve_residuals`' 0-120 deg grid by
    2 deg, the phases ``marsopnav fit-law``'s map-free hinge holds
    (:data:`marsopnav.fidelity.law_fit.MAP_FREE_PHASES_DEG`); the rendered rms is at the check's 11 phases, those of
    fit-law's surrogate."""
    name = "phase_curve_real_frame_scene"
    if quick:
        return Check(name, "the twin's scene", "not run with --quick", "skipped")
    from marsopnav.scenes import phase_curve as pc
    from marsopnav.scenes.atmosphere import DustHaze

    from .camera_fit import mallama_under_haze

    check = check_phase_curve(quick, out_dir, REAL_FRAME_SCENE, name)
    tables = pc.mars_haze_tables(DustHaze(optical_depth=REAL_FRAME_HAZE_DEPTH, model="single-scatter"))
    _, r = mallama_under_haze(real_frame_law(), tables, n=32)
    low, high = r.rms_0_50_mag, r.rms_50_120_mag
    check.details["numpy_without_map_rms_mag"] = [float(low), float(high)]
    check.value += f"; without the map (NumPy, reported): {low:.3f} / {high:.3f} mag"
    return check


def check_twin(out_dir: Path, heldout: Path | None = None, model_path: str | None = None) -> list[Check]:
    """The twin of the real frame (:data:`REAL_FRAME_SCENE`): one check per issue 14 target
    (:func:`marsopnav.fidelity.realism.realism_table`, real and twin side by side), plus the pose and the
    measurement methods' errors (reported; ``heldout`` renders and the CNN ``model_path`` add theirs)."""
    from .realism import methods_table, realism_table
    from .report import make_twin

    path = real_frame_path()
    if path is None:
        return [Check("twin", "real frame present", "../shared/data/real absent", "skipped")]
    rec = make_twin(
        path,
        "vmc",
        REAL_FRAME_EPOCH_UTC,
        out_dir / "twin",
        list(REAL_FRAME_SCENE),
        model_path=model_path,
        heldout=heldout,
    )
    p, res = rec["pose"], rec["residuals"]
    lat = p["sub_spacecraft_lat_deg"]
    checks = [
        Check(
            "twin_pose",
            "(reported) pose from the image alone; scene: " + ", ".join(REAL_FRAME_SCENE),
            f"range {p['range_km']:.0f} km, phase {p['phase_deg']:.1f} deg, sub-spacecraft "
            f"{p['sub_spacecraft_lon_deg']:.1f} E {abs(lat):.1f} {'N' if lat >= 0 else 'S'}; residual "
            f"{res['twin_minus_real_rms_dn']:.1f} DN rms",
            "reported",
            details={"twin_json": "twin/twin.json"},
            figure="twin/side_by_side.png",
        )
    ]
    for r in realism_table(rec):
        real = "-" if r.real is None else f"{r.real:.4g}"
        twin = "-" if r.twin is None else f"{r.twin:.4g}"
        checks.append(
            Check(
                f"twin_{r.name}",
                f"{r.quantity}: {r.target}",
                f"real {real}, twin {twin} ({r.error})",
                "reported" if r.passed is None else ("pass" if r.passed else "fail"),
                details=r.as_dict(),
            )
        )
    methods = methods_table(rec)
    best = [m for m in methods if "error" not in m["real"]]
    checks.append(
        Check(
            "twin_methods",
            "(reported) centre / radius error on the real frame against the truth estimate",
            "; ".join(
                f"{m['method']} {m['real']['center_error_px']:.2f} / {m['real']['radius_error_px']:+.2f} px"
                for m in best
            )
            or "no method measured the real frame",
            "reported",
            details={"methods": methods, "truth_estimate": rec["truth_estimate"]},
            figure="twin/halo.png",
        )
    )
    return checks


def run_checks(
    out_dir: Path, quick: bool = False, on_check=None, heldout: Path | None = None, model_path: str | None = None
) -> list[Check]:
    """Run every check (module docstring) into ``out_dir``; ``on_check(check)`` is called after each (a job that
    gives several, the twin's, calls it for each). ``heldout`` and ``model_path``: see :func:`check_twin`."""
    from marsopnav.renderer.sensor import list_presets, load_preset

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    physical = [p for p in list_presets() if load_preset(p).get("mode", "physical") == "physical"]
    jobs = [
        ("radiometry", lambda: check_radiometry(quick)),
        ("label_geometry", lambda: check_label_geometry(quick)),
        ("phase_curve", lambda: check_phase_curve(quick, out_dir)),
        ("phase_curve_real_frame_scene", lambda: check_phase_curve_real_frame_scene(quick, out_dir)),
        ("mc_noise", lambda: check_mc_noise(quick)),
    ]
    jobs += [(f"emva_{p}", lambda p=p: check_emva(p, quick)) for p in physical]
    jobs += [
        ("relief_limb", lambda: check_relief_limb(quick, out_dir)),
        ("haze_attenuation", lambda: check_haze_attenuation(quick)),
    ]
    jobs.append(
        (
            "twin",
            (lambda: Check("twin", "the real frame's twin", "not run with --quick", "skipped"))
            if quick
            else (lambda: check_twin(out_dir, heldout, model_path)),
        )
    )
    checks = []
    for name, job in jobs:
        t0 = time.perf_counter()
        try:
            got = job()
        except Exception as exc:  # a check that cannot run fails visibly, and the others still run
            got = Check(name, "runs to completion", f"error: {type(exc).__name__}: {exc}", "fail")
        got = got if isinstance(got, list) else [got]
        for c in got:
            c.seconds = (time.perf_counter() - t0) / len(got)
            checks.append(c)
            if on_check is not None:
                on_check(c)
    return checks


def write_report(out_dir: Path, checks: list[Check], quick: bool) -> Path:
    """``report.md`` (and ``report.json``) of the checks in ``out_dir``."""
    from marsopnav.renderer.imageio import write_json

    mark = {"pass": "PASS", "fail": "**FAIL**", "skipped": "skipped", "reported": "(reported)"}
    lines = [
        f"# marsopnav validate{' --quick' if quick else ''}",
        "",
        f"{sum(c.status == 'pass' for c in checks)} passed, {sum(c.status == 'fail' for c in checks)} failed, "
        f"{sum(c.status == 'skipped' for c in checks)} skipped.",
        "",
        "| check | target | measured | result | s |",
        "|---|---|---|---|---|",
    ]

    def cell(text):
        return str(text).replace("|", "/")

    for c in checks:
        lines.append(f"| {c.name} | {cell(c.target)} | {cell(c.value)} | {mark[c.status]} | {c.seconds:.1f} |")
    lines.append("")
    twin = [c for c in checks if c.name.startswith("twin_") and c.name not in ("twin_pose", "twin_methods")]
    if twin:
        from .realism import Row, methods_markdown, realism_markdown

        lines += ["## The real frame and its twin, side by side (issue 14's targets)", ""]
        lines += realism_markdown([Row(**c.details) for c in twin]) + [""]
        meth = next((c for c in checks if c.name == "twin_methods"), None)
        if meth is not None:
            t = meth.details["truth_estimate"]
            lines += [
                "## Measurement methods: the sim-to-real gap (issue 10, part 4)",
                "",
                f"Truth estimate: {t['how']}; centre ({t['center_x_px']:.2f}, {t['center_y_px']:.2f}) px "
                f"+- {t['sigma_center_px']:.2f} (systematic {t.get('systematic_center_px', float('nan')):.2f}), "
                f"radius {t['radius_px']:.2f} +- {t['sigma_radius_px']:.2f} px (systematic "
                f"{t.get('systematic_radius_px', float('nan')):.2f}). The limb method defines it, so its real-frame "
                "error is 0 by construction and its gaps are not a measurement.",
                "",
                *methods_markdown(meth.details["methods"]),
                "",
            ]
    for c in checks:
        if c.figure:
            lines += [f"## {c.name}", "", f"![{c.name}]({c.figure})", ""]
    path = Path(out_dir) / "report.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    write_json(Path(out_dir) / "report.json", {"quick": quick, "checks": [c.__dict__ for c in checks]})
    return path
