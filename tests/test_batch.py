"""The batched engine (sim.batch): how it lays many points out as rows of one compiled loop.
The arithmetic is the objects' own (suspension_hil.kernel, tests/test_kernel.py); what is
checked here is the batching: each point's rows, its noise drawn in the plant's blocks from its
own generator, the state carried across blocks and the records, against the point run alone
through the objects, bit for bit. The points are harsh, so that each feature the rows carry
(lag, rate and force limits, clipping, both tyres, the filter's flights, bump stops, the
adaptation and the anti-windup) acts."""
import numpy as np
import pytest

from suspension_hil.scenario import resolve
from suspension_hil.sim import batch
from suspension_hil.sim.lockstep import simulate_objects
from suspension_hil.sim.metrics import scenario_metrics

pytestmark = pytest.mark.unit

HARSH = {"actuator": {"lag_s": 0.002, "rate_limit_n_per_s": 40000.0},
         "sensors": {"body_acc": {"full_scale": 4.0}}}    # clips on ISO D at 70 km/h


def point(law, seed, duration=1.5, **plant):
    plant.setdefault("tyre_contact", "linear")       # the paper's; two points below fly
    return resolve({"run": {"duration_s": duration, "seed": seed},
                    "plant": {"road": "iso8608:D", "speed_kmh": 70.0, **plant},
                    "controller": {"law": law, "force_limit_n": 1200.0}})


POINTS = [point(law, seed, sprung_mass_scale=scale, **HARSH)
          for law, seed, scale in [("passive", 1, 1.0), ("lqr", 2, 1.3), ("lqr-comfort", 3, 0.8),
                                   ("skyhook", 1, 1.1), ("fapismc-paper", 2, 1.0),
                                   ("fapismc-designed", 3, 1.25), ("fapismc-designed", 4, 0.7)]]
# a speed profile: the road laid out in space, lift-off per km over the distance driven (the
# batch's metrics once failed on it: its records carry no time)
POINTS.append(point("lqr-comfort", 8, speed_profile="ramp:40:90", **HARSH))
POINTS.append(point("lqr-comfort", 5, tyre_contact="unilateral", **HARSH))   # wheels that fly
# the filter's own tyre lets its wheel fly, and the sliding law anchors anew in flight and at
# its limit (laws.Fapismc's anti-windup)
POINTS.append(point("fapismc-designed", 6, tyre_contact="unilateral", **HARSH))
# bump stops that ISO D at 70 km/h reaches (3 cm clearance)
POINTS.append(point("skyhook", 7, bump_stop={"enabled": True, "clearance_m": 0.03}, **HARSH))

# a preview law whose guard acts, at a speed the bus reads with noise (its rings shift between
# readings and are made anew at each), for tests/test_kernel.py's interpreted run
PREVIEW_POINT = resolve({"run": {"duration_s": 1.5, "seed": 4},
                         "plant": {"road": "iso8608:D", "speed_kmh": 70.0,
                                   "preview": {"enabled": True}},
                         "controller": {"law": "fapismc-preview"}})


def test_each_run_of_a_batch_is_that_point_run_alone_on_the_objects():
    rec = _batch_is_each_point_alone(POINTS)
    # the harsh settings did bite: clipping, both force limits, the adaptation moved
    force = rec[batch.QUANTITIES.index("force")]
    assert np.abs(force).max() == pytest.approx(1200.0)
    assert rec[batch.QUANTITIES.index("y_meas0")].max() == pytest.approx(4.0, abs=1e-3)
    k_hat = rec[batch.QUANTITIES.index("k_hat")][4]
    assert k_hat[-1] > k_hat[0]
    # the wheels left the road: the unilateral tyre's load stops at 0, the linear one pulls
    ratio = rec[batch.QUANTITIES.index("tyre_load_ratio")]
    assert ratio[-3:-1].min() == -1.0 and ratio[:-3].min() < -1.0
    travel = rec[batch.QUANTITIES.index("x0")]
    assert np.abs(travel[-1]).max() > 0.035               # well into the stops
    flights = _flights_and_limits(POINTS[-2])
    assert flights["airborne"] > 10 and flights["at_limit"] > 10, flights


def test_state_carries_across_noise_blocks_and_a_trace_is_the_objects_trace():
    """5 s: two noise blocks of Sensors.BLOCK and a part, the state carried from one call of
    the kernel to the next; `hil sim`'s trace of one point column by column."""
    s = point("fapismc-designed", 9, duration=5.0, tyre_contact="unilateral", **HARSH)
    got, ref = batch.simulate_one(s).columns(), simulate_objects(s).columns()
    assert got.keys() == ref.keys()
    for name, a in ref.items():
        np.testing.assert_array_equal(got[name], a, err_msg=name)


def _batch_is_each_point_alone(points):
    """The batch's records of every quantity, each run's bit for bit its objects' run."""
    rec = batch.simulate_batch(points, keep=batch.QUANTITIES)
    for i, s in enumerate(points):
        ref = simulate_objects(s)
        for j, name in enumerate(batch.QUANTITIES):
            np.testing.assert_array_equal(rec[j, i], _column(ref, name),
                                          err_msg=f"{s.controller.law}: {name}")
    return rec


def _flights_and_limits(s):
    """Cycles the objects' filter had the wheel off the road, and the law beyond its limit."""
    from controller_rt.controller import build_controller
    from plant_rt.plant import Plant
    plant, ctrl = Plant(s.plant, s.run.seed, s.steps), build_controller(s.controller)
    seen = {"airborne": 0, "at_limit": 0}
    for _ in range(s.steps):
        step = ctrl.step(plant.cycle(ctrl.force).measured)
        seen["airborne"] += ctrl.kf.airborne
        seen["at_limit"] += step.clamped
    return seen


def _column(trace, name):
    if name[-1].isdigit():
        return getattr(trace, name[:-1])[:, int(name[-1])]
    return getattr(trace, name)


def test_ranges_on_threads_are_the_batch_on_one():
    """A batch stepped as three ranges of vehicles on three threads, each drawing its own
    vehicles' noise: every record the same bits as on one thread."""
    one = batch.simulate_batch(POINTS[:5], keep=batch.QUANTITIES)
    three = batch.simulate_batch(POINTS[:5], keep=batch.QUANTITIES, threads=3)
    assert one.shape == three.shape == (len(batch.QUANTITIES), 5, POINTS[0].steps)
    np.testing.assert_array_equal(three, one)
    assert len({one[0, i].tobytes() for i in range(5)}) == 5     # five different runs


def test_batch_metrics_are_hil_sims():
    got = batch.batch_metrics(POINTS[3:6])
    for s, m in zip(POINTS[3:6], got):
        assert m == scenario_metrics(simulate_objects(s), s)


def test_preview_laws_batch_with_their_rows_and_readings():
    """Preview laws (their buffer, gains and guard in a preview row per vehicle, the plant's
    preview heights and speed readings per step): each run of the batch is its point run
    alone on the objects, bit for bit; the preview did act."""
    pts = [resolve({"run": {"duration_s": 3.0, "seed": seed},
                    "plant": {"road": "iso8608:D", "speed_kmh": speed,
                              "preview": {"enabled": True}},
                    "controller": {"law": law}})
           for law, seed, speed in [("lqr-preview", 1, 50.0), ("fapismc-preview", 2, 70.0),
                                    ("fapismc-preview", 3, 35.0)]]
    rec = _batch_is_each_point_alone(pts)
    feedback = batch.simulate_batch([resolve({**pts[0].to_dict(), "controller": {
        "law": "lqr-comfort", "preview": pts[0].to_dict()["controller"]["preview"]}})],
        keep=batch.QUANTITIES)
    force = batch.QUANTITIES.index("force_cmd")
    assert np.abs(feedback[force, 0] - rec[force, 0]).max() > 100.0   # the preview acted


def test_what_the_kernel_cannot_run_is_not_batchable():
    linked = resolve({"run": {"duration_s": 1.0, "offline_link": True}})
    plugin_free = resolve({"plant": {"preview": {"enabled": True}},
                           "controller": {"law": "lqr-preview"}})
    assert batch.batchable(POINTS[0]) and not batch.batchable(linked)
    assert batch.batchable(plugin_free)
    with pytest.raises(ValueError, match="share their length"):
        batch.simulate_batch([POINTS[0], resolve({"run": {"duration_s": 2.0}})])
    mixed = resolve({"run": {"duration_s": 1.5}, "controller": {"law": "lqr-preview"}})
    with pytest.raises(ValueError, match="preview laws or none"):
        batch.simulate_batch([POINTS[0], mixed])
    assert batch.batch_size(10_000) == 250 and batch.batch_size(600_000) < 10
