import pytest

from rig.scenario import resolve


@pytest.fixture
def scenario():
    """A scenario from plain overrides: scenario(road=..., law=..., duration=...)."""
    def make(road="iso8608:C", law="passive", duration=2.0, seed=1, plant=None, controller=None):
        return resolve({"run": {"duration_s": duration, "seed": seed},
                        "plant": {"road": road, **(plant or {})},
                        "controller": {"law": law, **(controller or {})}})
    return make
