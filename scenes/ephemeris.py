"""Time scales and the Sun's position seen from Mars, from offline ephemerides.

* Time: an epoch is given as an ISO 8601 UTC string; it is converted to TDB with ERFA (UTC -> TAI -> TT,
  then TT -> TDB with ``erfa.dtdb``, the Fairhead and Bretagnon series).
* ``de421`` (default): JPL DE421 (Folkner et al. 2008), the ``de421.bsp`` kernel shipped by the PyPI package
  ``skyfield-data``, read with ``jplephem``: Sun (NAIF 10) minus Mars (NAIF 499 = barycentre 4 + 499 offset).
* ``plan94``: ERFA's ``plan94`` analytic series (Simon et al. 1994), heliocentric Mars good to a few thousand km.

Positions are geometric (no light time, no aberration: both below 1e-4 rad for lighting), in km, ICRF axes.
"""

from __future__ import annotations

import datetime as _dt
import functools
from dataclasses import dataclass
from pathlib import Path

import erfa
import numpy as np

from .constants import AU_KM, J2000_JD, SECONDS_PER_DAY
from .errors import UserInputError

EPHEMERIDES = ("de421", "plan94")


class EphemerisError(UserInputError):
    """An epoch or ephemeris the project cannot use."""


@dataclass(frozen=True)
class Epoch:
    """An instant, as a two-part TDB Julian date (``jd1 + jd2``) with the UTC string it came from."""

    utc_iso: str
    tdb_jd1: float
    tdb_jd2: float

    @property
    def days_tdb_since_j2000(self) -> float:
        """Days of TDB since J2000.0."""
        return (self.tdb_jd1 - J2000_JD) + self.tdb_jd2


def utc_datetime(utc_iso: str) -> _dt.datetime:
    """The naive UTC ``datetime`` of an ISO 8601 instant (optional fraction, ``Z`` or a UTC offset)."""
    text = str(utc_iso).strip().removesuffix("Z").replace(" ", "T")
    try:
        t = _dt.datetime.fromisoformat(text)
    except ValueError as exc:
        raise EphemerisError(f"epoch {utc_iso!r} is not an ISO 8601 UTC time such as 2019-12-12T18:00:00") from exc
    if t.tzinfo is not None:
        t = t.astimezone(_dt.UTC).replace(tzinfo=None)
    return t


def utc_plus_seconds(utc_iso: str, seconds: float) -> str:
    """ISO UTC string ``seconds`` after ``utc_iso``, to the microsecond (civil arithmetic: a leap second inside
    the interval is not counted)."""
    return (utc_datetime(utc_iso) + _dt.timedelta(seconds=float(seconds))).isoformat(timespec="microseconds")


def parse_utc(utc_iso: str) -> Epoch:
    """Parse an ISO 8601 UTC instant (``2019-12-12T18:00:00``, optional fraction and ``Z``) into TDB."""
    t = utc_datetime(utc_iso)
    seconds = t.second + t.microsecond * 1e-6
    utc1, utc2 = erfa.dtf2d("UTC", t.year, t.month, t.day, t.hour, t.minute, seconds)
    tai1, tai2 = erfa.utctai(utc1, utc2)
    tt1, tt2 = erfa.taitt(tai1, tai2)
    # TDB - TT at the geocentre (the observer location changes it by microseconds).
    dtdb_s = erfa.dtdb(tt1, tt2, 0.0, 0.0, 0.0, 0.0)
    return Epoch(utc_iso, float(tt1), float(tt2 + dtdb_s / SECONDS_PER_DAY))


@functools.lru_cache(maxsize=1)
def _de421():
    from importlib.util import find_spec

    from jplephem.spk import SPK

    spec = find_spec("skyfield_data")
    if spec is None or not spec.submodule_search_locations:
        raise EphemerisError("scene.ephemeris = 'de421' needs the package skyfield-data (pip install skyfield-data)")
    path = Path(list(spec.submodule_search_locations)[0]) / "data" / "de421.bsp"
    if not path.exists():
        raise EphemerisError(f"DE421 kernel not found at {path}")
    return SPK.open(str(path))


def sun_position_from_mars_km(epoch: Epoch, ephemeris: str = "de421") -> np.ndarray:
    """Geometric position of the Sun relative to Mars' centre, km, ICRF axes."""
    if ephemeris == "de421":
        spk = _de421()
        jd1, jd2 = epoch.tdb_jd1, epoch.tdb_jd2
        if not 2414864.5 <= jd1 + jd2 <= 2471184.5:
            raise EphemerisError(f"epoch {epoch.utc_iso} lies outside DE421's span (1900-2050)")
        sun = spk[0, 10].compute(jd1, jd2)
        mars = spk[0, 4].compute(jd1, jd2) + spk[4, 499].compute(jd1, jd2)
        return np.asarray(sun - mars, dtype=float)
    if ephemeris == "plan94":
        pv = erfa.plan94(epoch.tdb_jd1, epoch.tdb_jd2, 4)
        return -np.asarray(pv["p"], dtype=float) * AU_KM
    raise EphemerisError(f"unknown ephemeris {ephemeris!r}; expected one of {EPHEMERIDES}")


def sun_direction_and_distance(epoch: Epoch, ephemeris: str = "de421") -> tuple[np.ndarray, float]:
    """Unit vector from Mars towards the Sun (ICRF) and the Sun-Mars distance in au."""
    r = sun_position_from_mars_km(epoch, ephemeris)
    d = float(np.linalg.norm(r))
    return r / d, d / AU_KM
