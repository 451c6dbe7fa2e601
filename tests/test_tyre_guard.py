"""The preview laws' tyre-load guard (controller_rt.tyre_guard): its prediction is the model
stepped, its correction brings the predicted unloading back to its limit, and in closed loop it
keeps a wheel on the road that the law alone lifts."""
from __future__ import annotations

import numpy as np
import pytest

from controller_rt.tyre_guard import TyreGuard, TyreGuardConfig
from suspension_hil.config import ConfigError
from suspension_hil.scenario import resolve
from suspension_hil.sim.lockstep import simulate
from suspension_hil.sim.metrics import scenario_metrics
from suspension_hil.vehicle.model import (QuarterCarParams, continuous_model, discretise,
                                          static_tyre_load)

pytestmark = pytest.mark.unit

PARAMS = QuarterCarParams(ct_n_s_per_m=150.0)      # a tyre damper, so its term is checked too
MODEL = discretise(continuous_model(PARAMS), 1e-3)


def stepped_ratios(x, u, w, steps):
    """r after 1..steps steps of the discrete model with u held and road velocities w."""
    fs = static_tyre_load(PARAMS)
    out, x = [], np.asarray(x, float)
    for j in range(steps):
        x = MODEL.Ad @ x + MODEL.Bd * u + MODEL.Ed * w[j]
        out.append(-(PARAMS.kt_n_per_m * x[2] + PARAMS.ct_n_s_per_m * (x[3] - w[j])) / fs)
    return np.array(out)


def test_the_prediction_is_the_model_stepped_with_the_command_held():
    cfg = TyreGuardConfig(lead_s=0.02, from_s=0.005)
    guard = TyreGuard(cfg, MODEL, PARAMS)
    rng = np.random.default_rng(3)
    x = rng.normal(0, [0.01, 0.1, 0.003, 0.3])
    w = rng.normal(0, 0.2, 30)
    u = 400.0
    r = guard.c @ x + guard.b * u + guard.e @ w[:guard.steps]
    want = stepped_ratios(x, u, w, guard.steps)[4:]          # steps 5..20
    assert len(r) == 16
    assert np.allclose(r, want, rtol=0, atol=1e-12)


def test_the_correction_brings_the_worst_predicted_unloading_to_its_limit():
    cfg = TyreGuardConfig(unloading=0.7, lead_s=0.02, from_s=0.005, rate_n_per_s=1e9)
    guard = TyreGuard(cfg, MODEL, PARAMS)
    w = np.zeros(40)
    # the wheel moving up fast off a compressed tyre: the load falls towards lift-off
    x = np.array([0.0, 0.0, 0.006, 0.8])
    u = -500.0
    assert stepped_ratios(x, u, w, 20)[4:].min() < -0.7
    du = guard.correction(x, u, w)
    assert du > 0 and guard.active == 1
    assert stepped_ratios(x, u + du, w, 20)[4:].min() == pytest.approx(-0.7, abs=1e-9)
    # with margin it adds nothing
    assert guard.correction(np.zeros(4), 0.0, w) == 0.0 and guard.active == 1
    # the road beyond the horizon counts as still: a short horizon is the zero-padded one
    w3 = np.array([0.3, -0.2, 0.1])
    assert guard.correction(x, u, w3) == pytest.approx(
        guard.correction(x, u, np.r_[w3, np.zeros(40)]), abs=1e-9)


def test_the_correction_ramps_in_and_out_within_its_rate():
    cfg = TyreGuardConfig(unloading=0.7, lead_s=0.02, from_s=0.005)    # 100 kN/s: 100 N a cycle
    guard = TyreGuard(cfg, MODEL, PARAMS)
    x, u, w = np.array([0.0, 0.0, 0.006, 0.8]), -500.0, np.zeros(40)
    full = TyreGuard(TyreGuardConfig(unloading=0.7, lead_s=0.02, from_s=0.005,
                                     rate_n_per_s=1e9), MODEL, PARAMS).correction(x, u, w)
    assert full > 300.0
    ramp = [guard.correction(x, u, w) for _ in range(10)]
    assert ramp[:3] == pytest.approx([100.0, 200.0, 300.0])
    assert ramp[-1] == pytest.approx(full)
    out = [guard.release() for _ in range(int(full // 100) + 2)]
    assert np.all(np.diff([full, *out]) >= -100.0 - 1e-9) and out[-1] == 0.0


@pytest.mark.parametrize("field, value", [("unloading", 0.0), ("unloading", 1.5),
                                          ("gain", 0.0), ("lead_s", -0.01), ("from_s", 0.5),
                                          ("rate_n_per_s", 0.0)])
def test_bad_guard_settings_are_named(field, value):
    with pytest.raises(ConfigError, match=field):
        resolve({"controller": {"law": "lqr-preview",
                                "preview": {"guard": {field: value}}}})


def test_where_the_law_alone_lifts_the_wheel_the_guard_keeps_it_down_at_little_comfort():
    """Tuning seed 5, ISO C at 50 km/h with the speed sensor reading 3 % fast (the preview
    mistimed by 3 %): lqr-preview alone has a flight in its 60 s, with the guard none."""
    def run(enabled):
        s = resolve({"run": {"duration_s": 60.0, "seed": 5},
                     "plant": {"road": "iso8608:C", "speed_kmh": 50.0,
                               "tyre_contact": "unilateral", "preview": {"enabled": True},
                               "speed_sensor": {"bias_fraction": 0.03}},
                     "controller": {"law": "lqr-preview",
                                    "preview": {"guard": {"enabled": enabled}}}})
        return scenario_metrics(simulate(s), s)
    alone, guarded = run(False), run(True)
    assert alone["tyre_liftoff_events"] >= 1 and alone["tyre_unloading_max"] == 1.0
    assert guarded["tyre_liftoff_events"] == 0 and guarded["tyre_unloading_max"] < 0.97
    assert guarded["body_acc_wk_rms"] == pytest.approx(alone["body_acc_wk_rms"], rel=0.02)


def test_the_kept_row_sums_move_on_with_the_road_and_equal_the_sums_made_anew():
    """Between speed readings the guard takes each row's road sum from the next row's of the
    last cycle (kernel.guard_correction) and sums only the farthest anew: its correction equals
    the one from every sum made anew, to rounding, cycle after cycle on a real preview."""
    from controller_rt.controller import build_controller
    from plant_rt.plant import Plant
    from suspension_hil import kernel
    s = resolve({"run": {"duration_s": 3.0, "seed": 2},
                 "plant": {"road": "iso8608:C", "speed_kmh": 50.0, "preview": {"enabled": True}},
                 "controller": {"law": "lqr-preview",
                                "preview": {"guard": {"unloading": 0.1}}}})
    plant = Plant(s.plant, s.run.seed, s.steps)
    q = build_controller(s.controller).preview_row
    q[kernel.Q_G_MAX_STEP] = 1e12                  # no ramp: each correction is its own
    x, u = (0.0, 0.0, 0.004, 0.5), -300.0          # a tyre unloading: the guard acts
    kept = acted = 0
    for k in range(s.steps):
        kernel.preview_push(q, plant.preview[k], plant.speed_readings[k])
        n = kernel.preview_velocities(q)
        anew = q.copy()
        anew[kernel.Q_G_X] = np.nan                # no kept sums to move on
        kept += bool(q[kernel.Q_SHIFTED] and q[kernel.Q_G_X] == q[kernel.Q_MET_PREV])
        has, ff = kernel.feed_forward(q, n, *x, u)
        has_anew, ff_anew = kernel.feed_forward(anew, n, *x, u)
        assert has == has_anew
        assert ff == pytest.approx(ff_anew, rel=1e-9, abs=1e-9), k
        acted += bool(q[kernel.Q_G_FORCE] > 0.0)
    assert kept > 0.8 * s.steps and acted > 0.8 * s.steps
