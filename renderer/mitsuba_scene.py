"""The Mitsuba scene of Mars and its spectral render.

The scene is built in Mars' body-fixed frame B (km): the ellipsoid mesh never moves, while the camera pose and
the Sun's direction are rotated into B for each image, so one scene (and one compiled kernel) serves a whole
sequence. The Sun is a ``directional`` emitter with the ASTM G-173 spectrum at 1 au; the image is scaled by
``(1 au / r)^2`` afterwards (the render is linear in the source).

Film: Mitsuba's ``specfilm`` with three channels, each ``integral L(lambda) S_k(lambda) dlambda``:

* ``c0a_radiance``: ``S = R`` (the camera response) -> band radiance, W m^-2 sr^-1;
* ``c0b_photons``: ``S = R lambda / lambda_ref`` -> times ``lambda_ref / (h c)`` gives photons s^-1 m^-2 sr^-1;
  (one such pair per response: three for a colour filter array);
* ``z_sampling``: chosen so that all channels sum to ``c R E_sun rho_ref lambda^k``. ``specfilm`` samples
  wavelengths in proportion to that sum, so for ``k = 1`` the electron image's wavelength weights
  ``L S_2 / sum S`` are constant for a surface with the reference spectrum: this importance sampling removes
  the spectral Monte-Carlo noise of the image the sensor sees (``render.spectral_importance``). The channel
  is discarded.

Pixels are box-filtered (each pixel integrates its own square). Integrator: a convex body in vacuum neither
shadows nor lights itself, so for the bare ellipsoid the ``convex_direct`` integrator below evaluates the BSDF
towards the Sun at each camera hit with no shadow ray; a scene with relief uses Mitsuba's ``direct`` integrator,
and a scene with dust haze the volumetric path tracer ``volpath`` through nested homogeneous layer shells
(:mod:`marsopnav.scenes.atmosphere`), each a mesh of the ellipsoid grown by the layer's top height with a ``null``
BSDF and the layer's medium inside.

``SceneSpec.method = "convex"`` (:func:`resolve_method`; the default for the bare ellipsoid in llvm_ad_spectral)
builds no Mitsuba scene at all: :mod:`marsopnav.renderer.convex_kernel` renders the same film channels with the
same surface BSDF, analytically and over the disk's pixels only, and renders haze of model ``"single-scatter"``
with the estimator of :mod:`marsopnav.scenes.haze_single_scatter` (its ground the law's Bond albedo averaged over
the camera's band, :func:`~marsopnav.scenes.haze_single_scatter.band_ground_albedo`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from marsopnav.scenes.atmosphere import DustHaze, layer_boundaries_km, layer_extinction_per_km
from marsopnav.scenes.constants import PLANCK_J_S, SPEED_OF_LIGHT_M_PER_S
from marsopnav.scenes.haze_single_scatter import band_ground_albedo, haze_tables
from marsopnav.scenes.photometry import PhotometricLaw
from marsopnav.scenes.shape import ellipsoid_mesh
from marsopnav.scenes.spectra import GRID_NM, solar_irradiance_1au
from marsopnav.scenes.surface_bsdf import make_surface_bsdf
from marsopnav.scenes.topography import displace_vertices, mesh_vertex_normals

from . import variants
from .convex_kernel import ConvexDiskKernel

#: Reference wavelength of the photon channel, nm.
LAMBDA_REF_NM = 550.0
SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")


@dataclass(frozen=True)
class SceneSpec:
    """Everything about a scene that needs a rebuild when it changes (the pose and Sun do not)."""

    width_px: int
    height_px: int
    radii_km: tuple[float, float, float]
    mesh_level: int
    law: PhotometricLaw
    albedo_v: float
    shape_key: str
    albedo_map_key: str
    response_key: str
    spp: int
    sampler: str
    variant: str
    ifov_rad: float = 0.0
    texels_per_footprint: float = 0.0
    spectral_importance: str = "electrons"
    haze: DustHaze | None = None
    haze_max_depth: int = 6
    dem_key: str = "none"
    #: ``"convex"`` (:mod:`marsopnav.renderer.convex_kernel`) or ``"mitsuba"`` (a Mitsuba scene and integrator);
    #: see :func:`resolve_method`.
    method: str = "mitsuba"
    #: Samples per limb pixel with the convex kernel (0: ``LIMB_SPP_FACTOR * spp``).
    limb_spp: int = 0


METHODS = ("auto", "convex", "mitsuba")
#: Limb pixels get this many times the interior's samples unless ``render.limb_spp`` says otherwise.
LIMB_SPP_FACTOR = 4


class MethodUnavailable(ValueError):
    """``render.method = "convex"`` asked for a scene it cannot render."""


def resolve_method(requested: str, variant: str, has_haze: bool, has_dem: bool, haze_model: str = "volumetric") -> str:
    """The render method for ``render.method = requested``.

    ``auto`` takes the convex kernel for the bare ellipsoid (no volumetric haze, no relief) in ``llvm_ad_spectral``,
    and Mitsuba's integrators otherwise (volumetric haze, relief, the scalar variant, and ``cuda_ad_spectral``, whose
    path this project has not measured with the kernel). ``convex`` insists on the kernel (any JIT variant). Haze of
    ``haze_model = "single-scatter"`` is the kernel's own estimator: only ``convex`` (or ``auto``) renders it.
    """
    if requested not in METHODS:
        raise MethodUnavailable(f"render.method = {requested!r}: expected one of {', '.join(METHODS)}")
    why = (
        "relief shadows itself and needs a mesh"
        if has_dem
        else "the scalar variant has no vectorized kernel"
        if variant.startswith("scalar")
        else ""
    )
    if has_haze and haze_model == "single-scatter":
        if requested == "mitsuba" or why:
            raise MethodUnavailable(
                "scene.atmosphere.model = 'single-scatter' is rendered by the convex kernel only"
                + (f" ({why})" if why else "")
                + "; use render.method = 'auto' or 'convex', or scene.atmosphere.model = 'volumetric'"
            )
        return "convex"
    if has_haze:
        why = "dust haze of model 'volumetric' needs the volumetric path tracer"
    if requested == "convex" and why:
        raise MethodUnavailable(f"render.method = 'convex' cannot render this scene: {why}; use 'auto' or 'mitsuba'")
    if requested == "auto":
        return "convex" if not why and variant == "llvm_ad_spectral" else "mitsuba"
    return requested


#: Node spacing of the sampling channel, nm. ``specfilm`` tabulates the sum of its channels at the finest
#: channel resolution on its own grid; a fine sampling channel keeps that table faithful to the 1 nm kinks of
#: the solar spectrum, so the wavelength weights stay smooth.
SAMPLING_STEP_NM = 0.05


def _spectrum_dict(values: np.ndarray, wavelengths_nm: np.ndarray = GRID_NM) -> dict:
    return {
        "type": "regular",
        "wavelength_min": float(wavelengths_nm[0]),
        "wavelength_max": float(wavelengths_nm[-1]),
        "values": ",".join(f"{x:.8g}" for x in values),
    }


#: Wavelength sampling density ``R E rho_ref lambda^k``: ``k = 1`` makes the electron image's spectral weights
#: constant, ``k = 0`` the radiance image's, ``k = 0.5`` splits the difference.
IMPORTANCE_EXPONENT = {"electrons": 1.0, "radiance": 0.0, "balanced": 0.5}


def film_channels(
    responses: np.ndarray, reflectance_shape: np.ndarray, importance: str = "electrons"
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The film sensitivities described in the module docstring, ``name -> (wavelengths_nm, values)``: a radiance
    and a photon channel per response (``responses`` is ``(N,)`` or ``(K, N)``, e.g. R, G, B of a colour filter
    array), then the sampling channel for their sum. Names sort in the order they are listed."""
    stack = np.atleast_2d(np.asarray(responses, dtype=float))
    fine = np.arange(GRID_NM[0], GRID_NM[-1] + 1e-9, SAMPLING_STEP_NM)

    def on_fine(v):
        return np.interp(fine, GRID_NM, v)

    channels = {}
    total = np.zeros_like(fine)
    for k, r in enumerate(stack):
        channels[f"c{k}a_radiance"] = (GRID_NM, r)
        channels[f"c{k}b_photons"] = (GRID_NM, r * GRID_NM / LAMBDA_REF_NM)
        total += on_fine(r) + on_fine(r * GRID_NM / LAMBDA_REF_NM)
    # The product of the interpolated spectra, as the renderer forms it.
    target = on_fine(stack.sum(axis=0)) * on_fine(solar_irradiance_1au()) * on_fine(np.maximum(reflectance_shape, 1e-3))
    target *= (fine / LAMBDA_REF_NM) ** IMPORTANCE_EXPONENT[importance]
    nz = target > 0
    c = 1.001 * np.max(total[nz] / target[nz])
    channels["z_sampling"] = (fine, np.clip(c * target - total, 0.0, None))
    return channels


@functools.cache
def _register_convex_integrator(variant: str) -> str:
    """Register (once per variant) an integrator for a convex, unshadowed body lit by one directional emitter.

    Radiance at the first hit: ``L = f(wi, wo) cos(theta_o) E(lambda)``, with ``wo`` and ``E`` from the emitter's
    ``sample_direction`` (exact for a directional source). Exact for the tessellated ellipsoid: a convex shape
    cannot cast shadows on itself.
    """
    import drjit as dr
    import mitsuba as mi

    class ConvexDirectIntegrator(mi.SamplingIntegrator):
        def __init__(self, props):
            mi.SamplingIntegrator.__init__(self, props)

        def sample(self, scene, sampler, ray, medium=None, active=True):
            si = scene.ray_intersect(ray, active)
            valid = active & si.is_valid()
            if not dr.is_jit_v(mi.Float) and not valid:  # scalar variant: no BSDF behind a miss
                return mi.Spectrum(0.0), False, []
            emitter = scene.emitters()[0]
            ds, irradiance = emitter.sample_direction(si, sampler.next_2d(valid), valid)
            ctx = mi.BSDFContext()
            value = si.bsdf(ray).eval(ctx, si, si.to_local(ds.d), valid)
            return dr.select(valid, value * irradiance, 0.0), valid, []

        def aov_names(self):
            return []

        def to_string(self):
            return "ConvexDirectIntegrator[]"

    name = "marsopnav_convex_direct"
    mi.register_integrator(name, lambda props: ConvexDirectIntegrator(props))
    return name


def _mesh(mi, name, verts, faces, normals, bsdf=None, interior=None, exterior=None):
    """A Mitsuba mesh from NumPy arrays, with its BSDF and media."""
    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = bsdf
    if interior is not None:
        props["interior"] = interior
    if exterior is not None:
        props["exterior"] = exterior
    mesh = mi.Mesh(name, len(verts), len(faces), props, has_vertex_normals=True)
    mp = mi.traverse(mesh)
    # The buffers' own types (dynamic arrays in every variant, scalar included).
    float_buffer, index_buffer = type(mp["vertex_positions"]), type(mp["faces"])
    mp["vertex_positions"] = float_buffer(np.asarray(verts, dtype=np.float32).ravel())
    mp["faces"] = index_buffer(np.asarray(faces, dtype=np.uint32).ravel())
    mp["vertex_normals"] = float_buffer(np.asarray(normals, dtype=np.float32).ravel())
    mp.update()
    return mesh


class MarsScene:
    """A built Mitsuba scene (or, for ``method = "convex"``, the convex kernel) that renders Mars for any camera pose
    and Sun direction."""

    def __init__(
        self,
        spec: SceneSpec,
        response: np.ndarray,
        reflectance_shape: np.ndarray,
        albedo_map_rgb: np.ndarray | None,
        fov_x_deg: float,
        dem_m: np.ndarray | None = None,
        sampling_shape: np.ndarray | None = None,
    ):
        mi = variants.activate(spec.variant)
        self.spec = spec
        self.mi = mi
        self._photon_scale = LAMBDA_REF_NM * 1e-9 / (PLANCK_J_S * SPEED_OF_LIGHT_M_PER_S)
        bsdf = make_surface_bsdf(
            spec.law,
            spec.albedo_v,
            reflectance_shape,
            albedo_map_rgb,
            ifov_rad=spec.ifov_rad,
            texels_per_footprint=spec.texels_per_footprint,
            radius_km=spec.radii_km[0],
        )
        shape_for_sampling = reflectance_shape if sampling_shape is None else sampling_shape
        self.kernel = None
        if spec.method == "convex":
            tables = None
            if spec.haze is not None:
                mean_radius_km = float(np.prod(spec.radii_km)) ** (1.0 / 3.0)
                ground = band_ground_albedo(spec.law, spec.albedo_v, reflectance_shape, response)
                tables = haze_tables(spec.haze, mean_radius_km, ground)
            self.kernel = ConvexDiskKernel(
                mi,
                bsdf,
                spec.radii_km,
                spec.width_px,
                spec.height_px,
                spec.spp,
                spec.limb_spp or LIMB_SPP_FACTOR * spec.spp,
                response,
                shape_for_sampling,
                LAMBDA_REF_NM,
                IMPORTANCE_EXPONENT[spec.spectral_importance],
                haze=tables,
            )
            self._view = None
            return
        verts, faces, normals = ellipsoid_mesh(spec.mesh_level, spec.radii_km)
        if dem_m is not None:
            verts = displace_vertices(verts, dem_m)
            normals = mesh_vertex_normals(verts, faces)
        shapes = {}
        media = self._haze_media(spec.haze) if spec.haze is not None else []
        shapes["mars"] = _mesh(mi, "mars", verts, faces, normals, bsdf=bsdf, exterior=media[0] if media else None)
        if media:
            tops = layer_boundaries_km(spec.haze)[1:]
            level = min(spec.mesh_level, 6)
            null = mi.load_dict({"type": "null"})
            for k, top in enumerate(tops):
                radii = tuple(r + top for r in spec.radii_km)
                v, f, n = ellipsoid_mesh(level, radii)
                shapes[f"haze_{k}"] = _mesh(
                    mi,
                    f"haze_{k}",
                    v,
                    f,
                    n,
                    bsdf=null,
                    interior=media[k],
                    exterior=media[k + 1] if k + 1 < len(media) else None,
                )
            integrator = {"type": "volpath", "max_depth": spec.haze_max_depth, "hide_emitters": True}
        elif dem_m is not None:
            # Relief shadows itself: one shadow ray per camera sample.
            integrator = {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}
        else:
            integrator = {"type": _register_convex_integrator(mi.variant())}
        film = {
            "type": "specfilm",
            "width": spec.width_px,
            "height": spec.height_px,
            "component_format": "float32",
            "rfilter": {"type": "box"},
        }
        for name, (wavelengths, values) in film_channels(
            response, shape_for_sampling, spec.spectral_importance
        ).items():
            film[name] = _spectrum_dict(values, wavelengths)
        self.scene = mi.load_dict(
            {
                "type": "scene",
                "integrator": integrator,
                "sensor": {
                    "type": "perspective",
                    "fov": fov_x_deg,
                    "fov_axis": "x",
                    "near_clip": 1.0,
                    "far_clip": 1e6,
                    "film": film,
                    "sampler": {"type": spec.sampler, "sample_count": spec.spp},
                },
                "sun": {
                    "type": "directional",
                    "direction": [0.0, 0.0, -1.0],
                    "irradiance": _spectrum_dict(solar_irradiance_1au()),
                },
                **shapes,
            }
        )
        self.params = mi.traverse(self.scene)

    def _haze_media(self, haze: DustHaze) -> list:
        """One homogeneous medium per layer (extinction in km^-1: the scene's unit is the km).

        Mitsuba offsets a ray restarted at a surface by ``(1 + max|p_i|) RayEpsilon`` along the normal: about
        0.25 km at Mars' surface on average (the largest coordinate of a point on a sphere averages 0.83 R); the
        layers' extinctions compensate for it (:func:`marsopnav.scenes.atmosphere.layer_extinction_per_km`).
        """
        mi = self.mi
        offset_km = (1.0 + 0.83 * max(self.spec.radii_km)) * float(mi.math.RayEpsilon)
        return [
            mi.load_dict(
                {
                    "type": "homogeneous",
                    "sigma_t": float(sigma),
                    "albedo": float(haze.single_scattering_albedo),
                    "phase": {"type": "hg", "g": float(haze.asymmetry)},
                }
            )
            for sigma in layer_extinction_per_km(haze, offset_km)
        ]

    def set_view(
        self,
        camera_position_b_km: np.ndarray,
        dcm_bc: np.ndarray,
        sun_direction_b: np.ndarray,
        intr,
        near_far_km: tuple[float, float],
    ) -> None:
        """Place the camera (frame B position, ``dcm_BC``, :class:`marsopnav.renderer.camera.Intrinsics`) and the Sun
        (unit vector from Mars to the Sun, frame B)."""
        if self.kernel is not None:
            self._view = (
                intr,
                np.asarray(camera_position_b_km, float),
                np.asarray(dcm_bc, float),
                np.asarray(sun_direction_b, float),
            )
            return
        fov_x_deg, principal_offset = intr.fov_x_deg, principal_point_offset(intr)
        mi = self.mi
        # Mitsuba's camera looks along its local +z with +x to the left and +y up: ours with x and y negated.
        x_b, y_b, z_b = dcm_bc[:, 0], dcm_bc[:, 1], dcm_bc[:, 2]
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = -x_b, -y_b, z_b, camera_position_b_km
        self.params["sensor.to_world"] = mi.ScalarTransform4f(m.tolist())
        self.params["sensor.x_fov"] = float(fov_x_deg)
        self.params["sensor.principal_point_offset_x"] = float(principal_offset[0])
        self.params["sensor.principal_point_offset_y"] = float(principal_offset[1])
        self.params["sensor.near_clip"] = float(near_far_km[0])
        self.params["sensor.far_clip"] = float(near_far_km[1])
        d = -np.asarray(sun_direction_b, dtype=float)
        d /= np.linalg.norm(d)
        helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(helper, d)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        s = np.eye(4)
        s[:3, 0], s[:3, 1], s[:3, 2] = e1, e2, d
        self.params["sun.to_world"] = mi.ScalarTransform4f(s.tolist())
        self.params.update()

    def render(self, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Band radiance (W m^-2 sr^-1) and photon radiance (photons s^-1 m^-2 sr^-1) at 1 au, float32, ``(H, W, K)``
        with one channel per response."""
        if self.kernel is not None:
            img = self.kernel.render(*self._view, seed=int(seed))
        else:
            img = np.array(self.mi.render(self.scene, seed=int(seed), spp=self.spec.spp))[:, :, :-1]  # no z_sampling
        radiance = img[:, :, 0::2].astype(np.float32)
        photons = (img[:, :, 1::2].astype(np.float64) * self._photon_scale).astype(np.float32)
        return radiance, photons


def principal_point_offset(intr) -> tuple[float, float]:
    """Mitsuba's principal-point offsets: fractions of the film width and height, by which a positive value moves
    the image content towards -x and -y (measured; the opposite sense to ``cx``, ``cy``)."""
    return (
        -(intr.cx_px - (intr.width_px - 1) / 2.0) / intr.width_px,
        -(intr.cy_px - (intr.height_px - 1) / 2.0) / intr.height_px,
    )
