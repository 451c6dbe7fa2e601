"""One law contract (controller_rt.laws.Law) and one registry (controller_rt.registry): the
built-in laws and the plugins are found through the same lookup; a new built-in law is one
builder with `@law`, and then a controller everywhere."""
import math

import numpy as np
import pytest

from controller_rt import registry
from controller_rt.controller import LAWS, PREVIEW_LAWS, ControllerConfig, build_controller
from controller_rt.laws import Law, PreviewLaw
from suspension_hil.config import ConfigError

pytestmark = pytest.mark.unit


def test_every_built_in_law_is_found_built_and_keeps_the_contract():
    assert tuple(e.name for e in registry.builtin()) == LAWS
    for name in LAWS:
        entry = registry.find(name)
        assert entry is not None and not entry.plugin and entry.preview == (name in PREVIEW_LAWS)
        ctrl = build_controller(ControllerConfig(law=name))
        assert isinstance(ctrl.law, Law)
        assert isinstance(ctrl.law, PreviewLaw) == (name in PREVIEW_LAWS) == ctrl.previews
        assert math.isfinite(ctrl.step((0.0, 0.0, 0.0)).force)
    assert registry.find("no-such-law") is None
    with pytest.raises(ConfigError, match="known: passive, lqr, "):
        ControllerConfig(law="no-such-law")


@pytest.fixture
def bang_bang(monkeypatch):
    """A law added the way the page says (docs/add-a-control-law.md): one builder, registered."""
    monkeypatch.setattr(registry, "_BUILTIN", dict(registry._BUILTIN))   # undone afterwards

    class BangBang:
        sigma = k_hat = math.nan

        def __init__(self, force):
            self.force = force

        def reset(self):
            pass

        def step(self, x, innovation):
            return -math.copysign(self.force, x[1]) if x[1] else 0.0

    @registry.law("bang-bang")
    def build(d):
        return BangBang(0.5 * d.cfg.force_limit_n)

    return BangBang


def test_a_law_registered_with_its_builder_is_a_controller_of_hil_sim(bang_bang):
    from suspension_hil.scenario import resolve
    from suspension_hil.sim.lockstep import simulate
    with pytest.raises(ValueError, match="registered already"):
        registry.law("bang-bang")(lambda d: None)
    s = resolve({"run": {"duration_s": 1.0, "seed": 3}, "plant": {"road": "iso8608:C"},
                 "controller": {"law": "bang-bang", "force_limit_n": 1000.0}})
    trace = simulate(s)
    assert set(np.unique(trace.force_cmd)) <= {-500.0, 0.0, 500.0}
    assert np.count_nonzero(trace.force_cmd) > 0.9 * len(trace.force_cmd)
    assert "bang-bang" in registry.known()
