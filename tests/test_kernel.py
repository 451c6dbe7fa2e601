"""One arithmetic (issue 25): the plant's and the controller's per-cycle computation exists
once, in suspension_hil.kernel, and every path steps it: the real-time nodes' objects, the
lockstep of `hil sim` and the batched campaigns."""
import ast
import inspect
import re
from pathlib import Path

import numpy as np
import pytest

from controller_rt import controller, kalman, laws
from plant_rt import actuator, plant, quarter_car, sensors
from suspension_hil import kernel
from suspension_hil.scenario import resolve
from suspension_hil.sim import batch

pytestmark = pytest.mark.unit
ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("suspension_hil", "plant_rt", "controller_rt")


def _terms(node: ast.expr) -> list[ast.expr]:
    """The summands of a chain of + and -."""
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub)):
        return _terms(node.left) + _terms(node.right)
    return [node]


def _variable(node: ast.expr) -> bool:
    return not isinstance(node, ast.Constant)


def written_out_products(source: str) -> list[int]:
    """Lines with a dot product written out by hand: a sum of four or more products of two
    variables (a row of a state-space step, a filter's gain, a law's surface). Design code
    says the same with numpy's @ once; the per-cycle arithmetic says it in the kernel."""
    lines = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub)):
            products = [t for t in _terms(node) if isinstance(t, ast.BinOp)
                        and isinstance(t.op, ast.Mult) and _variable(t.left)
                        and _variable(t.right)]
            if len(products) >= 4:
                lines.append(node.lineno)
    return sorted(set(lines))


def test_the_detector_finds_a_copy_of_the_step():
    """So that the test below can fail: the filter's update as the objects once wrote it."""
    old = ("e0, e1, e2 = tuple(yi - (c0 * x0 + c1 * x1 + c2 * x2 + c3 * x3 + d * force)\n"
           "                   for yi, (c0, c1, c2, c3, d) in zip(y, rows))\n")
    assert written_out_products(old) == [1]
    assert written_out_products("y = A @ x + B * u\nz = a * b + c * d\n") == []


def test_no_module_but_the_kernel_writes_the_per_cycle_arithmetic_out():
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            lines = written_out_products(path.read_text())
            if lines:
                found[rel] = lines
    kernel_file = found.pop("suspension_hil/kernel.py", [])
    assert len(kernel_file) >= 5            # the car, the filter, the laws: all there
    assert found == {}, f"a second copy of the step arithmetic: {found}"


def test_every_path_steps_the_kernels_functions():
    """The objects' steps, the lockstep's batch of one and the batched campaigns all call the
    kernel (by name: a module with its own arithmetic fails the test above)."""
    calls = {actuator.Actuator.step: "actuator_step", quarter_car.QuarterCar.step: "car_step",
             quarter_car.QuarterCar.outputs: "car_outputs", sensors.Sensors.measure:
             "sensors_measure", plant.Plant.cycle: "plant_cycle", kalman.KalmanFilter.update:
             "kf_update", kalman.KalmanFilter.predict: "kf_predict", laws.BuiltinLaw.step:
             "law_step", laws.Fapismc._command: "smc_command", laws.Fapismc._advance:
             "smc_advance", controller.Controller.step: "controller_cycle",
             batch._Vehicles.step: "run_batch"}
    for fn, name in [*calls.items(), (batch._Vehicles.step, "run_preview_batch")]:
        # called, or bound for the call (kernel.bound: numba's entry for the cycle's types)
        assert re.search(rf"kernel\.{name}\(|kernel\.bound\(kernel\.{name},|"
                         rf"_bind\(kernel\.{name},", inspect.getsource(fn)), (fn.__qualname__,
                                                                              name)
    for row_fn, core in ((kernel.plant_cycle, "plant_core("),
                         (kernel.controller_cycle, "controller_core("),
                         (kernel._plant_at, "plant_core("), (kernel.run_batch, "_plant_at("),
                         (kernel.run_batch, "controller_core("),
                         (kernel.run_preview_batch, "_plant_at("),
                         (kernel.run_preview_batch, "preview_controller_core(")):
        assert core in inspect.getsource(row_fn), (row_fn.__name__, core)


def test_objects_share_the_rows_they_step_together():
    """The plant's actuator, car and sensors write one pair of rows, the controller's filter
    and law another: a command through the object moves the row the batch would carry."""
    s = resolve({"run": {"duration_s": 0.1}, "controller": {"law": "fapismc-designed"}})
    p = plant.Plant(s.plant, 1, s.steps)
    assert p.actuator.state_row is p.car.state_row is p.sensors.state_row is p.state_row
    p.cycle(500.0)
    assert p.state_row[kernel.S_FORCE] == p.actuator.force > 0.0
    c = controller.build_controller(s.controller)
    assert c.kf.state_row is c.law.state_row is c.state_row and c.compiled
    step = c.step((0.5, 0.001, 0.0))
    assert c.state_row[kernel.COMMAND] == step.force == c.force
    assert c.law.k_hat == c.state_row[kernel.K_HAT]
    assert np.array_equal(c.kf.x, c.state_row[kernel.X_HAT:kernel.X_HAT + 4])


def test_the_nodes_steps_call_numbas_entry_for_their_types_to_the_dispatchers_bits():
    """Plant.cycle and Controller.step bind their compiled call at the first cycle
    (kernel.bound: numba's entry for those argument types, no dispatch); it steps the rows as
    the dispatched call does, bit for bit (the preview sensor and a preview law included)."""
    s = resolve({"run": {"duration_s": 0.2, "seed": 4},
                 "plant": {"road": "iso8608:D", "preview": {"enabled": True}},
                 "controller": {"law": "lqr-preview"}})
    bound, called = plant.Plant(s.plant, 4, s.steps), plant.Plant(s.plant, 4, s.steps)
    ctrl_bound, ctrl_called = (controller.build_controller(s.controller) for _ in range(2))
    assert bound._fast == () and ctrl_bound._cycle is None       # nothing bound before a cycle
    command = 0.0
    for k in range(150):
        got = bound.cycle(command)
        noise, j = called.sensors.next_noise()
        want = kernel.plant_cycle(called.param_row, called.state_row, command,
                                  called.road_velocity, k, noise, j, *called._readings)
        assert repr(tuple(got)) == repr(want), k
        step = ctrl_bound.step(got.measured, got.preview, got.speed)
        assert repr(tuple(step)) == repr(kernel.preview_controller_cycle(
            ctrl_called.param_row, ctrl_called.state_row, ctrl_called.preview_row,
            *got.measured, True, got.preview, got.speed)), k
        command = step.force
    np.testing.assert_array_equal(bound.state_row, called.state_row)
    np.testing.assert_array_equal(ctrl_bound.state_row, ctrl_called.state_row)
    for entry in (bound._fast[-1], ctrl_bound._cycle):
        assert not hasattr(entry, "py_func")           # numba's entry, not its dispatcher
    assert kernel.bound(kernel.plant_cycle, *bound._fast[:2], 0.0, bound.road_velocity, 0,
                        np.zeros((1, 3)), 0, *bound._readings) is bound._fast[-1]


_JIT_DISABLED = """
from suspension_hil.scenario import resolve
from plant_rt.plant import Plant
from controller_rt.controller import build_controller
from suspension_hil import kernel
kernel.warm_plant()
for law in ("fapismc-designed", "lqr-preview"):
    s = resolve({"run": {"duration_s": 0.05}, "controller": {"law": law},
                 "plant": {"preview": {"enabled": law.endswith("preview")}}})
    p, c = Plant(s.plant, 1, s.steps), build_controller(s.controller)
    u = 0.0
    for _ in range(20):
        sample = p.cycle(u)
        u = c.step(sample.measured, sample.preview, sample.speed).force
    assert p._fast[-1] is kernel.plant_cycle and not hasattr(kernel.plant_cycle, 'py_func')
print("stepped", u)
"""


def test_with_numbas_jit_disabled_the_nodes_steps_bind_the_python_functions():
    """NUMBA_DISABLE_JIT (the vcan VM's rigs): numba's njit gives the Python function, which
    kernel.bound gives back as it is, so a node steps its cycle as Python."""
    import os
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-c", _JIT_DISABLED], capture_output=True, text=True,
                       timeout=300, cwd=ROOT, env={**os.environ, "NUMBA_DISABLE_JIT": "1"})
    assert r.returncode == 0 and "stepped" in r.stdout, r.stderr[-2000:]


def test_numba_loads_at_the_first_step_not_at_import():
    import subprocess
    import sys
    probe = ("import sys; import controller_rt.controller, plant_rt.plant;"
             "print('numba' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    assert r.stdout.strip() == "False", r.stderr


_INTERPRETED = """
import sys, numpy as np
from suspension_hil import kernel
assert kernel.interpret()
from tests.test_batch import POINTS, PREVIEW_POINT
from suspension_hil.sim.lockstep import simulate_objects
from suspension_hil.sim import batch
cols = {}
for i, point in enumerate([POINTS[5], POINTS[9], POINTS[10], PREVIEW_POINT]):
    for name, a in simulate_objects(point).columns().items():
        cols[f"objects{i}.{name}"] = a
    for name, a in batch.simulate_one(point).columns().items():
        cols[f"batch{i}.{name}"] = a
np.savez(sys.argv[1], **cols)
assert "numba" not in sys.modules
"""


def test_the_kernel_interpreted_gives_the_compiled_bits(tmp_path):
    """A short `hil sim` runs the kernel's source as Python (kernel.for_run): the same
    operations on the same doubles, so the same trace as compiled, bit for bit (a sliding law
    with flights, bump stops, a preview law with its guard; the objects' path and the
    batch's)."""
    import subprocess
    import sys
    from suspension_hil.sim.lockstep import simulate_objects
    from tests.test_batch import POINTS, PREVIEW_POINT
    out = tmp_path / "interpreted.npz"
    r = subprocess.run([sys.executable, "-c", _INTERPRETED, str(out)], capture_output=True,
                       text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    got = np.load(out)
    kernel.compile_all()
    for i, point in enumerate([POINTS[5], POINTS[9], POINTS[10], PREVIEW_POINT]):
        for name, a in simulate_objects(point).columns().items():
            np.testing.assert_array_equal(got[f"objects{i}.{name}"], a, err_msg=name)
        for name, a in batch.simulate_one(point).columns().items():
            np.testing.assert_array_equal(got[f"batch{i}.{name}"], a, err_msg=name)


def test_a_node_says_whether_it_loaded_or_compiled_its_code(tmp_path):
    """warm_plant's report: compiled into an empty cache, then loaded from it by the next
    process (what the nodes put in their JSON as `compiled_code`; the compose test holds the
    image to loading only)."""
    import os
    import subprocess
    import sys
    probe = "from suspension_hil import kernel; print(kernel.warm_plant())"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    runs = [subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                           timeout=600, cwd=tmp_path, env=env) for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), [r.stderr for r in runs]
    first, second = (eval(r.stdout) for r in runs)
    assert first["compiled"] > 0 and first["loaded"] == 0, first
    assert second == {"loaded": first["compiled"], "compiled": 0}, second


def test_a_compiled_function_defined_after_the_kernel_was_compiled_is_compiled_too(tmp_path):
    """metrics.sosfilt is `compiled` in a module a rig launcher imports after it readied the
    kernel: it used to stay the lazy wrapper with the mode already "compiled", and its first
    call recursed until Python gave up (the rig's report failed). Now it follows the mode."""
    import os
    import subprocess
    import sys
    probe = ("import numpy as np; from suspension_hil import kernel; kernel.compile_all(); "
             "from suspension_hil.sim import metrics; "
             "print(type(metrics.sosfilt).__name__, "
             "metrics.sosfilt(np.array([[1.0, 0, 0, 1, 0, 0]]), np.ones(3)).tolist())")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                       timeout=600, cwd=tmp_path, env=dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path)))
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["CPUDispatcher", "[1.0,", "1.0,", "1.0]"], r.stdout


def test_with_numbas_jit_disabled_a_rig_has_no_kernel_to_ready(tmp_path, monkeypatch):
    """NUMBA_DISABLE_JIT: the nodes compile nothing, so the launcher starts no process to fill a
    cache (in the vcan VM, whose CPU never matches the stamp, it cost every rig a start of
    Python there); with the JIT on, a stale stamp still has one started."""
    started = []
    monkeypatch.setattr("subprocess.run", lambda *a, **k: started.append(a) or 1 / 0)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))      # no stamp there
    monkeypatch.setenv("NUMBA_DISABLE_JIT", "1")
    assert kernel.ensure_cached() is None and not started
    monkeypatch.setenv("NUMBA_DISABLE_JIT", "0")
    with pytest.raises(ZeroDivisionError):
        kernel.ensure_cached()
    assert len(started) == 1
