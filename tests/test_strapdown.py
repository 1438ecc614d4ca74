import numpy as np
import pytest
from conftest import Static
from scipy.optimize import curve_fit

from insim.base import earth, rotations, units
from insim.navigation import strapdown
from insim.simulation.trajectory import exact_imu


@pytest.mark.parametrize("rph_deg", [(0, 0, 0), (10, -5, 130)])
def test_stationary_ins_stays_put(rph_deg):
    truth = exact_imu(Static(3600.0, rph=np.radians(rph_deg)), 100.0)
    C0 = rotations.euler_to_dcm(truth.rph[0])
    sol = strapdown.mechanize(truth.lla[0], truth.vel_n[0], C0, truth.dtheta, truth.dv, truth.dt)
    err = earth.lla_difference_ned(sol.lla, truth.lla)
    assert np.abs(err).max() < 1e-3
    assert np.abs(sol.vel_n).max() < 1e-6
    att = rotations.small_angle_error(sol.C_bn, rotations.euler_to_dcm(truth.rph))
    assert np.abs(att).max() < 1e-10


def test_gyro_bias_excites_schuler_oscillation():
    """East gyro bias eps on a stationary INS: north error -R eps (t - sin(w_s t)/w_s)
    (Titterton & Weston, *Strapdown Inertial Navigation Technology*, 2nd ed., sec. 12.3),
    Schuler period 2 pi sqrt(R/g) = 84.4 min. Fitted amplitude and period within 5 % and 2 %;
    measured 1.6 % and 0.9 % (Earth-rate cross-coupling makes the rest)."""
    eps = 0.1 * units.DEG_PER_H
    lat, h = np.radians(45.0), 100.0
    truth = exact_imu(Static(6000.0, lat_deg=45.0, height_m=h), 20.0)
    dth = truth.dtheta.copy()
    dth[:, 1] += eps * truth.dt
    sol = strapdown.mechanize(truth.lla[0], truth.vel_n[0], np.eye(3), dth, truth.dv, truth.dt)
    north = earth.lla_difference_ned(sol.lla, truth.lla)[:, 0]
    R_M, R_N = earth.radii(lat)
    R = np.sqrt(R_M * R_N) + h
    w_s = np.sqrt(earth.gravity(lat, h) / R)

    def model(t, A, w):
        return A * (t - np.sin(w * t) / w)

    (A, w), _ = curve_fit(model, truth.time, north, p0=[-R * eps, w_s])
    assert A / (-R * eps) == pytest.approx(1.0, abs=0.05)
    assert (2 * np.pi / w) / 60 == pytest.approx(2 * np.pi / w_s / 60, rel=0.02)
    assert 2 * np.pi / w_s / 60 == pytest.approx(84.4, abs=0.3)


@pytest.mark.parametrize("d", [0.0, 1e-13, -3e-11, 2e-8, -4.9e-8, 6e-8, -1e-6, 9.9e-5, 2e-4, -0.3])
def test_midpoint_terms_from_the_extrapolated_ones_are_exact(d):
    """The step takes the sine, cosine and radii of the latitude midpoint from those of the
    extrapolated midpoint (Taylor's formula in their distance d, exact beyond its ranges):
    equal to the direct values to their rounding (2 ulp) at every latitude, on both sides of
    each range limit (1e-4 rad for the sine and cosine, 5e-8 rad for the radii)."""
    for lat0 in np.linspace(-1.55, 1.55, 63):
        s0, c0 = np.sin(lat0), np.cos(lat0)
        RM0, RN0 = earth.radii(lat0)
        lat = lat0 + d
        s, c, RM, RN = strapdown._moved.py_func(lat, lat0, s0, c0, RM0, RN0)
        assert abs(s - np.sin(lat)) <= 2.3e-16 and abs(c - np.cos(lat)) <= 2.3e-16
        RM_e, RN_e = earth.radii(lat)
        assert RM == pytest.approx(RM_e, rel=4.5e-16, abs=0)
        assert RN == pytest.approx(RN_e, rel=4.5e-16, abs=0)


def test_bad_increment_shapes():
    with pytest.raises(ValueError, match="`dtheta` and `dv`"):
        strapdown.mechanize(np.zeros(3), np.zeros(3), np.eye(3), np.zeros((5, 3)),
                            np.zeros((4, 3)), 0.01)
