"""Which seeds tuned the project's laws and which are held out for its claims.

Every weight, schedule and default a law carries was chosen on the tuning seeds 1-5 (the
preview laws' tyre weight leaves a 0.01 margin there, and seed 6 already lifts their wheel);
a figure quoted as what a law does comes from the held-out seeds 11-30, which no tuning saw.
A command that reports figures over seeds says which kind they are, so an in-sample figure is
never read as a claim.
"""
from __future__ import annotations

from collections.abc import Iterable

TUNING_SEEDS = tuple(range(1, 6))
HELD_OUT_SEEDS = tuple(range(11, 31))


def _ranges(seeds: list[int]) -> str:
    out, start = [], None
    for i, s in enumerate(seeds):
        if start is None:
            start = s
        if i + 1 == len(seeds) or seeds[i + 1] != s + 1:
            out.append(f"{start}" if start == s else f"{start}-{s}")
            start = None
    return ", ".join(out)


def seeds_note(seeds: Iterable[int]) -> str:
    """One sentence on `seeds`: in-sample (any tuning seed among them), held out, or neither."""
    seeds = sorted(set(int(s) for s in seeds))
    tuning = [s for s in seeds if s in TUNING_SEEDS]
    named = f"seeds {_ranges(seeds)}"
    if tuning:
        return (f"{named}: {len(tuning)} of the {len(seeds)} are the tuning seeds "
                f"{_ranges(list(TUNING_SEEDS))} the laws were tuned on, so these figures are "
                f"in-sample, not a claim; the held-out seeds are "
                f"{_ranges(list(HELD_OUT_SEEDS))}")
    if all(s in HELD_OUT_SEEDS for s in seeds):
        return f"{named}: held out (no tuning saw them)"
    return f"{named}: none of them tuned the laws (the tuning seeds are {_ranges(list(TUNING_SEEDS))})"
