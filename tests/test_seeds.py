"""Held-out seeds: what is quoted over the tuning seeds says it is in-sample."""
import pytest

from suspension_hil.campaign.summary import summary_md
from suspension_hil.reports.fronts import report_lines
from suspension_hil.seeds import HELD_OUT_SEEDS, TUNING_SEEDS, seeds_note
from suspension_hil.signals import METRIC_NAMES

pytestmark = pytest.mark.unit


def test_a_note_says_whether_figures_are_in_sample_or_held_out():
    assert "in-sample" in seeds_note(TUNING_SEEDS) and "seeds 1-5" in seeds_note(TUNING_SEEDS)
    assert "1 of the 3 are the tuning seeds" in seeds_note([5, 11, 12])
    held = seeds_note(HELD_OUT_SEEDS)
    assert held == "seeds 11-30: held out (no tuning saw them)"
    assert "in-sample" not in seeds_note([7, 40]) and "none of them tuned" in seeds_note([7, 40])


def test_a_campaign_summary_and_the_fronts_name_their_seeds_kind():
    def rows(seeds):
        return [{**dict.fromkeys(METRIC_NAMES, 0.5), "seed": s, "controller": "passive",
                 "key": str(s)} for s in seeds]
    text = summary_md("c", rows((1, 2, 3)), ("controller",), {"run": 3, "skipped": 0})
    assert "Seeds: seeds 1-3: 3 of the 3 are the tuning seeds 1-5" in text
    assert "held out (no tuning saw them)" in summary_md("c", rows(HELD_OUT_SEEDS),
                                                         ("controller",), {"run": 20, "skipped": 0})
    assert any("in-sample" in line for line in report_lines([], (), TUNING_SEEDS, 60.0))
