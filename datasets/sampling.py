"""From a job and a sample's (episode, index) to the render config of that image, deterministically.

Episode orbit: elements drawn from ``job.orbit`` with ``SeedSequence(seed, spawn_key=(1, episode, attempt))``,
redrawn while the orbit hits Mars or leaves it (the job's documented rule). Image ``index`` of an episode is taken
``index * cadence_s`` after the job epoch, on the two-body (Kepler) orbit or the numerically integrated one
(``job.dynamics``, :func:`orbit_state`). Its randomness comes from
``SeedSequence(seed, spawn_key=(2, episode, index))``: the off-pointing, the star-tracker knowledge error, the
per-image dispersions, the render seed and the sensor's frame noise, in that order; per-episode dispersions come
from ``SeedSequence(seed, spawn_key=(3, episode))``.

A trajectory job (``[job.trajectory]``) takes each image's epoch, position, velocity and (when given) attitude from
its row instead of the orbit; the draws are the same.

Pointing: the nominal attitude tracks Mars' centre with ``job.attitude.up`` towards the top of the image; the true
attitude is ``dcm(sigma_off) @ dcm_nominal`` (``sigma_off`` the drawn MRP, camera frame); the attitude the
spacecraft believes (recorded as ``attitude_mrp_estimated``) is ``dcm(delta) @ dcm_true`` with ``delta``'s
components normal with standard deviation ``star_tracker_sigma / 4`` (a small MRP rotates by four times its norm).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from pydantic import ValidationError

from marsopnav.renderer.config_load import format_validation_error, set_key
from marsopnav.renderer.config_schema import ConfigError, RenderImageConfig, SceneConfig
from marsopnav.scenes.constants import MARS_EQUATORIAL_RADIUS_KM
from marsopnav.scenes.dynamics import episode_trajectory
from marsopnav.scenes.ephemeris import utc_plus_seconds
from marsopnav.scenes.frames import dcm_from_mrp, dcm_look_at, mrp_from_dcm
from marsopnav.scenes.orbits import OrbitalElements, elements_from_state, propagate_kepler, state_from_elements

from .distributions import draw_value

if TYPE_CHECKING:
    from .jobspec import JobSpec

ORBIT_STREAM, IMAGE_STREAM = 1, 2


@dataclass
class EpisodeOrbit:
    """An episode's orbit at the job epoch and how many draws it took."""

    elements: OrbitalElements
    attempts: int
    drawn: dict = field(default_factory=dict)


@dataclass
class SamplePlan:
    """Everything that defines one sample besides the static base config."""

    sample_id: int
    episode: int
    index: int
    time_s: float
    orbit: EpisodeOrbit
    position_km: np.ndarray
    velocity_km_per_s: np.ndarray
    attitude_mrp: np.ndarray
    attitude_mrp_estimated: np.ndarray
    off_pointing_mrp: np.ndarray
    drawn: dict
    render_seed: int
    noise_rng: np.random.Generator
    config: RenderImageConfig


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def episode_orbit(spec, episode: int) -> EpisodeOrbit:
    """The episode's (resampled if needed) orbit; raises ConfigError if the limit of redraws is reached."""
    j = spec.job
    r_min = MARS_EQUATORIAL_RADIUS_KM + j.min_periapsis_altitude_km
    for attempt in range(j.orbit_resample_limit + 1):
        rng = _rng(j.seed, ORBIT_STREAM, episode, attempt)
        values = {
            k: float(draw_value(getattr(j.orbit, k), rng))
            for k in ("a_km", "e", "i_deg", "raan_deg", "argp_deg", "true_anomaly_deg")
        }
        a, e = values["a_km"], values["e"]
        if 0 <= e < 1 and a > 0 and a * (1 - e) >= r_min and a * (1 + e) <= j.max_apoapsis_km:
            return EpisodeOrbit(OrbitalElements(**values), attempt + 1, values)
    raise ConfigError(
        f"job.orbit: {j.orbit_resample_limit + 1} draws in a row for episode {episode} gave orbits that hit Mars "
        f"(periapsis below {r_min:.0f} km) or leave it (apoapsis beyond {j.max_apoapsis_km:.0f} km); "
        "check the distributions"
    )


def orbit_state(spec, orbit: EpisodeOrbit, index: int) -> tuple[np.ndarray, np.ndarray]:
    """Position (km) and velocity (km/s), frame N, of image ``index`` of an episode, ``index * cadence_s`` after the
    job epoch: on the Kepler orbit (``job.dynamics = "kepler"``) or on the integrated truth (``"full"``,
    :func:`marsopnav.scenes.dynamics.episode_trajectory`: one integration over the whole episode, cached, so any
    worker planning any image of it reads the same numbers)."""
    j = spec.job
    if j.resolved_dynamics == "kepler":
        r, v = propagate_kepler(orbit.elements, [index * j.cadence_s])
        return r[0], v[0]
    r0, v0 = state_from_elements(orbit.elements)
    epoch = spec.base.get("scene", {}).get("epoch_utc", SceneConfig().epoch_utc)
    r, v = episode_trajectory(tuple(r0.tolist()), tuple(v0.tolist()), epoch, j.images_per_episode, j.cadence_s, "full")
    return r[index].copy(), v[index].copy()


@dataclass
class _State:
    """Where and when an image is taken: the orbit (Kepler) or a trajectory row gives it."""

    sample_id: int
    time_s: float
    epoch_utc: str
    position_km: np.ndarray
    velocity_km_per_s: np.ndarray
    orbit: EpisodeOrbit
    attitude_mrp: np.ndarray | None = None  # given by the trajectory, else the job's pointing


def _orbit_state(spec, episode: int, index: int, orbit: EpisodeOrbit | None) -> _State:
    j = spec.job
    orbit = orbit or episode_orbit(spec, episode)
    time_s = index * j.cadence_s
    r, v = orbit_state(spec, orbit, index)
    epoch = utc_plus_seconds(spec.base.get("scene", {}).get("epoch_utc", SceneConfig().epoch_utc), time_s)
    return _State(episode * j.images_per_episode + index, time_s, epoch, r, v, orbit)


def _trajectory_state(spec, episode: int, index: int) -> _State:
    """Row ``(episode, index)`` of ``[job.trajectory]``; its osculating elements stand in the orbit columns (NaN
    without a velocity, which is then NaN too: nothing is invented)."""
    traj = spec.trajectory().trajectory
    row = spec.row_of(episode, index)
    r = traj.position_km[row]
    v = traj.velocity_km_per_s[row] if traj.velocity_km_per_s is not None else np.full(3, np.nan)
    elements = elements_from_state(r, v) if np.all(np.isfinite(v)) else OrbitalElements(*[float("nan")] * 6)
    mrp = traj.attitude_mrp[row] if traj.attitude_mrp is not None else None
    return _State(row, float(traj.time_s[row]), traj.epoch_utc[row], r, v, EpisodeOrbit(elements, 1), mrp)


def plan_sample(spec, episode: int, index: int, orbit: EpisodeOrbit | None = None) -> SamplePlan:
    """The full plan of sample (episode, index), its validated render config included.

    A trajectory row's attitude replaces the job's pointing (no off-pointing then; the star tracker's knowledge
    error still applies); the draws keep their order either way, so the noise of (episode, index) is the same."""
    j = spec.job
    if j.trajectory is not None:
        state = _trajectory_state(spec, episode, index)
    else:
        state = _orbit_state(spec, episode, index, orbit)
    orbit, time_s, r, v = state.orbit, state.time_s, state.position_km, state.velocity_km_per_s
    rng = _rng(j.seed, IMAGE_STREAM, episode, index)
    off = np.asarray(draw_value(j.attitude.off_pointing_mrp, rng, size=3), dtype=float)
    if state.attitude_mrp is not None:
        off = np.zeros(3)
        dcm_true = dcm_from_mrp(state.attitude_mrp)
    else:
        try:
            dcm_nominal = dcm_look_at(r, np.zeros(3), np.asarray(j.attitude.up, dtype=float))
        except ValueError as exc:  # the same rule as camera.up in a render config
            raise ConfigError(
                f"{spec.source}: job.attitude.up = {list(j.attitude.up)} at episode {episode}, image "
                f"{index} (camera at {np.round(r, 1).tolist()} km): {exc}; choose another up direction"
            ) from None
        dcm_true = dcm_from_mrp(off) @ dcm_nominal
    delta = rng.normal(0.0, np.radians(j.attitude.star_tracker_sigma_deg) / 4.0, 3)
    dcm_est = dcm_from_mrp(delta) @ dcm_true

    data = {k: _deepcopy(v) for k, v in spec.base.items()}
    cam = data.setdefault("camera", {})
    for k in ("orbit", "look_at_km", "up", "attitude_quaternion"):
        cam.pop(k, None)
    cam["position_km"] = r.tolist()
    cam["attitude_mrp"] = mrp_from_dcm(dcm_true).tolist()
    data.setdefault("scene", {})["epoch_utc"] = state.epoch_utc

    drawn = {f"orbit.{k}": v for k, v in orbit.drawn.items()}
    ep_rng = _rng(j.seed, IMAGE_STREAM + 1, episode)
    for key, dist in sorted(j.episode_dispersions.items()):
        drawn[key] = draw_value(dist, ep_rng)
        set_key(data, key, drawn[key], f"job.episode_dispersions {key!r}")
    for key, dist in sorted(j.dispersions.items()):
        drawn[key] = draw_value(dist, rng)
        set_key(data, key, drawn[key], f"job.dispersions {key!r}")
    render_seed = int(rng.integers(0, 2**31 - 1))
    data.setdefault("render", {})["seed"] = render_seed
    try:
        cfg = RenderImageConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(
            format_validation_error(exc, f"{spec.source} (sample episode {episode}, image {index})")
        ) from None
    return SamplePlan(
        sample_id=state.sample_id,
        episode=episode,
        index=index,
        time_s=time_s,
        orbit=orbit,
        position_km=r,
        velocity_km_per_s=v,
        attitude_mrp=mrp_from_dcm(dcm_true),
        attitude_mrp_estimated=mrp_from_dcm(dcm_est),
        off_pointing_mrp=off,
        drawn=drawn,
        render_seed=render_seed,
        noise_rng=rng,
        config=cfg,
    )


def sample_config(spec, episode: int, index: int) -> RenderImageConfig:
    """The render config of one sample."""
    return plan_sample(spec, episode, index).config


def check_job(spec: JobSpec) -> None:
    """Validate a job before anything renders: the base config and every dispersion on the first sample, then each
    dispersion at every extreme of its support (:meth:`Distribution.support`) against the field's own bounds and
    type. :class:`ConfigError` names the dispersion, the value it can reach and what the field accepts."""
    plan = plan_sample(spec, *spec.locate(0))
    data = plan.config.model_dump(mode="json", exclude_none=True)
    for table in ("dispersions", "episode_dispersions"):
        for key, dist in sorted(getattr(spec.job, table).items()):
            for value in dist.support():
                trial = _deepcopy(data)
                set_key(trial, key, value, f"job.{table} {key!r}")
                try:
                    RenderImageConfig.model_validate(trial)
                except ValidationError as exc:
                    why = format_validation_error(exc).replace("\n", "; ")
                    raise ConfigError(
                        f"{spec.source}: job.{table} {key!r} = {_describe(dist)} can draw {value!r}, "
                        f"which the config rejects: {why}"
                    ) from None


def _describe(dist) -> str:
    params = dist.model_dump(exclude_none=True)
    kind = params.pop("dist")
    return f"{kind}({', '.join(f'{k}={v!r}' for k, v in params.items())})"


def sample_ids_of_shard(spec, shard: int) -> range:
    j = spec.job
    return range(shard * j.shard_size, min((shard + 1) * j.shard_size, j.n_samples))


def _deepcopy(v):
    if isinstance(v, dict):
        return {k: _deepcopy(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_deepcopy(x) for x in v]
    return v
