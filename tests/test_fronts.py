"""The fronts' bookkeeping: admissibility, the front within a family, the best point at
passive's tyre load, and the seeds pooled as RMS over all their samples."""
import math

import pytest

from suspension_hil.reports.fronts import (FrontPoint, _pool, best_at_passive_tyre_load,
                                           families, front)

pytestmark = pytest.mark.unit


def point(label, wk, tyre, travel=0.05, unloading=0.9):
    return FrontPoint("f", label, "C", wk, tyre, travel, unloading, int(unloading >= 1))


def test_the_front_keeps_the_admissible_points_nothing_beats_in_both():
    a, b, c = point("a", 1.0, 1.0), point("b", 0.8, 1.1), point("c", 0.9, 1.2)
    lifts, travels = point("d", 0.5, 0.5, unloading=1.02), point("e", 0.4, 0.9, travel=0.081)
    assert not lifts.admissible and not travels.admissible and a.admissible
    assert lifts.liftoff_margin == pytest.approx(-0.02)
    assert front([a, b, c, lifts, travels]) == [a, b]
    passive = point("passive", 1.0, 1.0)
    assert best_at_passive_tyre_load([a, b, c, lifts, travels], passive) is a
    assert best_at_passive_tyre_load([b, c], passive) is None
    assert best_at_passive_tyre_load([a, b, lifts], passive, admissible=False) is lifts


def test_seeds_are_pooled_as_rms_over_all_samples_and_the_worst_seed():
    rows = [{"metrics": {"body_acc_wk_rms": 3.0, "tyre_load_ratio_rms": 0.1,
                         "susp_travel_max": 0.02, "tyre_unloading_max": 0.7,
                         "tyre_liftoff_events_per_km": 0.0}},
            {"metrics": {"body_acc_wk_rms": 4.0, "tyre_load_ratio_rms": 0.2,
                         "susp_travel_max": 0.05, "tyre_unloading_max": 1.1,
                         "tyre_liftoff_events_per_km": 3.0}}]
    pooled = _pool(rows)
    assert pooled["wk_rms"] == pytest.approx(math.sqrt(12.5))
    assert pooled["travel_max"] == 0.05 and pooled["unloading_max"] == 1.1
    assert pooled["seeds_lifting"] == 1 and pooled["liftoff_per_km"] == 1.5   # the seeds' mean


def test_every_family_sweeps_points_that_resolve():
    from suspension_hil.scenario import resolve
    fams = families()
    assert set(fams) == {"passive", "skyhook", "LQR", "fapismc-designed", "lqr-preview",
                         "fapismc-preview"}
    for family, sweep in fams.items():
        assert len({label for label, _ in sweep}) == len(sweep), family
        for _, ctrl in sweep:
            resolve({"controller": ctrl})
