import numpy as np
import pytest

from suspension_hil.sim.metrics import error_criteria, rms, wk_filter, wk_gain

# ISO 2631-1:1997 Table 3, Wk weighting factors (x1000) at one-third-octave centres.
ISO_WK = {0.5: 418, 1.0: 482, 2.0: 531, 4.0: 967, 6.3: 1054, 8.0: 1036, 10.0: 988,
          16.0: 768, 31.5: 405, 80.0: 132}


def test_wk_matches_iso_2631_table():
    f = np.array(list(ISO_WK))
    assert np.allclose(wk_gain(f) * 1000, list(ISO_WK.values()), atol=3)


def test_digital_wk_filter_weights_a_sine_like_the_table():
    fs = 1000.0
    t = np.arange(0, 20, 1 / fs)
    for f0 in (1.0, 6.3):
        out = wk_filter(np.sin(2 * np.pi * f0 * t), fs)[int(5 * fs):]
        assert rms(out) / (1 / np.sqrt(2)) == pytest.approx(ISO_WK[f0] / 1000, rel=0.02)


def test_error_criteria():
    c = error_criteria(np.array([1.0, -1.0, 2.0, 0.0]))
    assert c == {"SSE": 6.0, "MAE": 1.0, "MSE": 1.5, "N": 4}
    # the property Table 3 violates: RMS is never below MAE
    e = np.random.default_rng(0).normal(size=1000)
    c = error_criteria(e)
    assert np.sqrt(c["MSE"]) >= c["MAE"]
