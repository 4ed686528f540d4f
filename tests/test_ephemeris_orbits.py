"""Time scales, the Sun's direction from Mars (DE421 against ERFA's plan94) and two-body orbits."""

import numpy as np
import pytest

from marsopnav.scenes.constants import MARS_GM_KM3_PER_S2
from marsopnav.scenes.ephemeris import EphemerisError, parse_utc, sun_direction_and_distance
from marsopnav.scenes.orbits import (
    OrbitalElements,
    OrbitError,
    elements_from_state,
    propagate_kepler,
    state_from_elements,
)

#: plan94's Mars is good to a few thousand km at 2.4e8 km: a few 1e-5 rad.
PLAN94_DIRECTION_RAD = 1e-4
PLAN94_DISTANCE_AU = 1e-4


def test_tt_minus_utc_in_2019_is_69_184_s():
    # TAI - UTC = 37 s since 2017 (IERS Bulletin C), TT - TAI = 32.184 s; TDB - TT < 2 ms.
    e = parse_utc("2019-12-12T18:00:00")
    jd_utc = 2458830.25
    assert (e.tdb_jd1 + e.tdb_jd2 - jd_utc) * 86400 == pytest.approx(69.184, abs=2e-3)


def test_bad_epoch_is_named():
    with pytest.raises(EphemerisError, match="2019-13-45"):
        parse_utc("2019-13-45T00:00:00")


@pytest.mark.parametrize("utc", ["2019-12-12T18:00:00", "2024-03-01T00:00:00", "2003-08-27T09:51:00"])
def test_de421_agrees_with_plan94(utc):
    e = parse_utc(utc)
    d1, r1 = sun_direction_and_distance(e, "de421")
    d2, r2 = sun_direction_and_distance(e, "plan94")
    assert np.arccos(np.clip(d1 @ d2, -1, 1)) < PLAN94_DIRECTION_RAD
    assert r1 == pytest.approx(r2, abs=PLAN94_DISTANCE_AU)
    assert 1.38 < r1 < 1.67  # Mars' perihelion and aphelion distances


def test_mars_perihelic_opposition_2003_distance():
    # Mars passed perihelion (1.381 au) in late August 2003.
    _, r = sun_direction_and_distance(parse_utc("2003-08-30T00:00:00"))
    assert r == pytest.approx(1.381, abs=0.002)


def test_elements_round_trip_and_vis_viva():
    el = OrbitalElements(18000.0, 0.6, 10.0, 25.0, 190.0, 80.0)
    r, v = state_from_elements(el)
    back = elements_from_state(r, v)
    for a, b in zip(
        (el.a_km, el.e, el.i_deg, el.raan_deg, el.argp_deg, el.true_anomaly_deg),
        (back.a_km, back.e, back.i_deg, back.raan_deg, back.argp_deg, back.true_anomaly_deg),
    ):
        assert a == pytest.approx(b, rel=1e-10, abs=1e-9)
    rn = np.linalg.norm(r)
    assert rn == pytest.approx(el.a_km * (1 - el.e**2) / (1 + el.e * np.cos(np.radians(80))), rel=1e-12)
    assert v @ v == pytest.approx(MARS_GM_KM3_PER_S2 * (2 / rn - 1 / el.a_km), rel=1e-12)


def test_kepler_propagation_returns_after_one_period():
    el = OrbitalElements(20000.0, 0.3, 40.0, 10.0, 30.0, 123.0)
    period = 2 * np.pi * np.sqrt(el.a_km**3 / MARS_GM_KM3_PER_S2)
    rs, vs = propagate_kepler(el, [0.0, period / 3, period])
    assert np.allclose(rs[0], rs[2], atol=1e-6)
    h0, h1 = np.cross(rs[0], vs[0]), np.cross(rs[1], vs[1])
    assert np.allclose(h0, h1, rtol=1e-10)


def test_impossible_elements_raise():
    with pytest.raises(OrbitError, match="eccentricity"):
        OrbitalElements(18000.0, -0.1, 0, 0, 0, 0).check()
    with pytest.raises(OrbitError, match="semi-major"):
        OrbitalElements(-5.0, 0.5, 0, 0, 0, 0).check()
