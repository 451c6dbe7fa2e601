import numpy as np
import pytest
from scipy import signal

from suspension_hil.sim.metrics import error_criteria, scenario_metrics, rms, wk_filter, wk_gain, wk_sos

pytestmark = pytest.mark.unit

# ISO 2631-1:1997 Table 3, Wk weighting factors (x1000) at one-third-octave centres.
ISO_WK = {0.5: 418, 1.0: 482, 2.0: 531, 4.0: 967, 6.3: 1054, 8.0: 1036, 10.0: 988,
          16.0: 768, 31.5: 405, 80.0: 132}


def test_wk_matches_iso_2631_table():
    f = np.array(list(ISO_WK))
    assert np.allclose(wk_gain(f) * 1000, list(ISO_WK.values()), atol=3)


def _db_error(fs, top_hz):
    f = np.logspace(-1, np.log10(top_hz), 400)
    _, h = signal.sosfreqz(wk_sos(fs), worN=f, fs=fs)
    return np.max(np.abs(20 * np.log10(np.abs(h) / wk_gain(f))))


def test_digital_wk_matches_the_analog_within_a_tenth_of_a_db_up_to_50_hz_at_1_khz():
    assert _db_error(1000.0, 50.0) < 0.1
    # the table's factors below 50 Hz, read off the digital filter, as the standard's 3 digits
    f = np.array([k for k in ISO_WK if k < 50])
    _, h = signal.sosfreqz(wk_sos(1000.0), worN=f, fs=1000.0)
    assert np.allclose(np.abs(h) * 1000, [ISO_WK[k] for k in f], atol=3)


@pytest.mark.parametrize("fs, top_hz, limit_db", [(500, 50, 0.2), (250, 50, 1.0),
                                                  (200, 20, 0.2), (100, 20, 0.8)])
def test_digital_wk_at_lower_rates_holds_what_its_docstring_says(fs, top_hz, limit_db):
    assert _db_error(float(fs), top_hz) < limit_db


def test_digital_wk_filter_weights_a_sine_like_the_table():
    fs = 1000.0
    t = np.arange(0, 20, 1 / fs)
    for f0 in (1.0, 6.3):
        out = wk_filter(np.sin(2 * np.pi * f0 * t), fs)[int(5 * fs):]
        assert rms(out) / (1 / np.sqrt(2)) == pytest.approx(ISO_WK[f0] / 1000, rel=0.02)


def test_error_criteria():
    c = error_criteria(np.array([1.0, -1.0, 2.0, 0.0]))
    assert c == {"SSE": 6.0, "MAE": 1.0, "MSE": 1.5, "N": 4}


def test_metric_names_are_the_keys_physical_metrics_gives():
    from suspension_hil.sim.lockstep import simulate
    from suspension_hil.signals import METRIC_NAMES
    from suspension_hil.scenario import resolve
    s = resolve({"run": {"duration_s": 0.2}})
    assert tuple(scenario_metrics(simulate(s), s)) == METRIC_NAMES
