"""The memory sampler's summary: start-up (a long run allocates its records then) is not
growth, and a fitted slope is not moved by one late sample."""
import pytest

from suspension_hil.rig.memory import MemorySampler

pytestmark = pytest.mark.unit


def test_growth_counts_from_after_the_start_and_the_slope_is_fitted():
    m = MemorySampler({"plant": 1})
    m._t0 = 100.0
    mib = 1024                                               # samples are in KiB

    def rss(t):                # 300 MiB allocated in the first 8 s, then 1 MiB a minute
        return int((1000 + (300 if t >= 8 else 0) + t / 60) * mib)
    m.samples["plant"] = [(float(t), rss(t)) for t in range(600)] + [(600.0, 1400 * mib)]
    s = m.summary(running_since=104.0)["plant"]               # the loops began at 4 s
    assert s["first_mib"] == pytest.approx(1300, abs=1)       # after start-up
    assert s["slope_mib_per_h"] == pytest.approx(60, rel=0.35)   # the late spike moves it little
    assert m.summary()["plant"]["first_mib"] < 1100           # from 5 s alone: mid start-up
