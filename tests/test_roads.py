import numpy as np
import pytest
from scipy import signal

from plant_rt.roads import ISO_DX, iso_profile, parse_road
from suspension_hil.vehicle.iso8608 import ISO_N0, iso_gd_n0

pytestmark = pytest.mark.unit


def test_bump_follows_eq_28_with_corrected_timing():
    r = parse_road("bump", 50.0, 0)
    v = 50 / 3.6
    end = 0.5 + 2.5 / v
    t = np.array([0.0, 0.49, 0.5, 0.5 + 1.25 / v, end, end + 0.01, 2.0])
    z = r.heights(t)
    assert z[0] == z[1] == z[2] == 0.0
    assert z[3] == pytest.approx(0.1)                    # peak A at mid-length
    assert z[4] == pytest.approx(0.0, abs=1e-12)
    assert z[5] == z[6] == 0.0
    quarter = r.heights(np.array([0.5 + 0.625 / v]))[0]
    assert quarter == pytest.approx(0.05)                # A/2 (1 - cos(pi/2))


@pytest.mark.parametrize("road_class", ["A", "C", "E", "H"])
def test_iso_road_psd_matches_its_class(road_class):
    z = iso_profile(road_class, seed=7)
    f, pxx = signal.welch(z, fs=1 / ISO_DX, nperseg=2 ** 14)
    band = (f > 0.05) & (f < 2.0)
    # Gd(n) n^2 is constant for waviness 2: its level is Gd(n0) n0^2.
    level = np.median(pxx[band] * f[band] ** 2) / ISO_N0 ** 2
    assert level == pytest.approx(iso_gd_n0(road_class), rel=0.15)
    slope = np.polyfit(np.log(f[band]), np.log(pxx[band]), 1)[0]
    assert slope == pytest.approx(-2.0, abs=0.1)


def test_iso_classes_step_by_four():
    assert iso_gd_n0("A") == pytest.approx(16e-6)
    assert iso_gd_n0("B") / iso_gd_n0("A") == 4
    assert iso_gd_n0("H") == pytest.approx(16e-6 * 4 ** 7)


def test_iso_road_is_seeded_and_independent_of_rate():
    t1 = np.arange(0, 2, 1e-3)
    a = parse_road("iso8608:C", 50, 3).heights(t1)
    b = parse_road("iso8608:C", 50, 3).heights(t1)
    c = parse_road("iso8608:C", 50, 4).heights(t1)
    assert np.array_equal(a, b) and not np.allclose(a, c)
    t2 = np.arange(0, 2, 5e-4)
    assert np.allclose(parse_road("iso8608:C", 50, 3).heights(t2)[::2], a)


def test_step_and_sine():
    assert parse_road("step:0.05", 50, 0).heights(np.array([0.4, 0.6])).tolist() == [0, 0.05]
    s = parse_road("sine:0.02:2", 50, 0)
    assert s.heights(np.array([0.125]))[0] == pytest.approx(0.02)
