"""Designs computed once (suspension_hil.designs): a cached design is the design, bit for bit,
keyed on every input; a run whose designs are cached imports neither python-control,
scipy.signal nor python-can; `hil --help` imports none of the heavy libraries."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from suspension_hil import designs
from tests.helpers.rig import ROOT

calls = []


@designs.cached
def _square(m, scale=1.0):
    calls.append(1)
    return m @ m * scale


@designs.cached
def _pair(m):
    calls.append(1)
    return m + 1, m.sum(axis=0)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SUSPENSION_HIL_CACHE", str(tmp_path))
    calls.clear()
    designs.forget()
    return tmp_path / "designs"


@pytest.mark.unit
def test_a_cached_design_is_computed_once_and_read_back_bit_for_bit(cache):
    m = np.random.default_rng(3).normal(size=(4, 4))
    first = _square(m)
    again = _square(m)
    assert len(calls) == 1 and np.array_equal(first, again) and first.dtype == again.dtype
    assert np.array_equal(first, m @ m) and len(list(cache.glob("_square-*.npz"))) == 1
    a, b = _pair(m)
    a2, b2 = _pair(m)
    assert len(calls) == 2 and np.array_equal(a, a2) and np.array_equal(b, b2)
    again[0, 0] = 99.0                       # a caller's copy: the next read is unchanged
    assert _square(m)[0, 0] == first[0, 0]


@pytest.mark.unit
def test_a_process_reads_each_design_once_and_keeps_a_bounded_number(cache, monkeypatch):
    m = np.asfortranarray(np.arange(4.0).reshape(2, 2))
    first = _square(m)
    (entry,) = cache.glob("_square-*.npz")
    entry.unlink()                             # not read again: no file, no new design
    kept = _square(m)
    assert len(calls) == 1 and np.array_equal(kept, first) and not list(cache.glob("*.npz"))
    assert kept.flags.f_contiguous == first.flags.f_contiguous   # the stored layout
    monkeypatch.setattr(designs, "MEMO_ENTRIES", 2)
    for scale in (2.0, 3.0, 4.0):
        _square(m, scale=scale)
    assert len(designs._MEMO) == 2 and len(calls) == 4
    _square(m)                                 # the oldest went: read from the folder again
    assert len(calls) == 5


@pytest.mark.unit
@pytest.mark.parametrize("law", ["lqr-preview", "fapismc-preview"])
def test_a_preview_law_built_again_designs_nothing_and_is_the_same(cache, monkeypatch, law):
    """Its preview gains and its tyre guard's rows are designs too (they were 7 of a preview
    run's 10 ms of set-up): built again in a new process, nothing is designed, every number
    of its rows the same."""
    from controller_rt import preview, tyre_guard
    from controller_rt.controller import build_controller
    from suspension_hil.scenario import resolve
    cfg = resolve({"plant": {"speed_kmh": 50.0, "preview": {"enabled": True}},
                   "controller": {"law": law}}).controller
    first = build_controller(cfg)
    designs.forget()                           # as a new process would
    for module, name in ((preview, "solve_discrete_are"), (tyre_guard, "tyre_load_ratio")):
        monkeypatch.setattr(module, name, lambda *a, **k: pytest.fail(f"designed {name}"))
    again = build_controller(cfg)
    assert np.array_equal(first.preview_row, again.preview_row, equal_nan=True)
    assert np.array_equal(first.param_row, again.param_row)


@pytest.mark.unit
def test_the_key_holds_every_input_exactly(cache):
    m = np.eye(3)
    _square(m)
    _square(m, scale=np.nextafter(1.0, 2.0))   # one bit apart: a new design
    _square(m.astype(np.float32))             # another dtype
    _square(np.eye(3)[:2, :2])                # another shape
    assert len(calls) == 4
    k = [designs.key(_square, args, {}) for args in ((m,), (m + 0.0,))]
    assert k[0] == k[1]
    from suspension_hil.vehicle.model import QuarterCarParams
    base = QuarterCarParams()
    other = QuarterCarParams(ms_kg=base.ms_kg + 1e-9)
    assert designs.key(_square, (base,), {}) != designs.key(_square, (other,), {})
    with pytest.raises(TypeError, match="cannot key a design on a object"):
        designs.key(_square, (object(),), {})


@pytest.mark.unit
def test_off_unwritable_and_corrupt_caches_still_design(cache, tmp_path, monkeypatch):
    m = np.ones((2, 2))
    _square(m)
    (entry,) = cache.glob("_square-*.npz")
    entry.write_bytes(b"not a zip file")       # unreadable: designed anew and rewritten
    assert np.array_equal(_square(m), m @ m) and len(calls) == 1   # this process has it
    designs.forget()                            # as a new process
    assert np.array_equal(_square(m), m @ m) and len(calls) == 2
    assert np.array_equal(_square(m), m @ m) and len(calls) == 2
    monkeypatch.setenv("SUSPENSION_HIL_CACHE", "off")
    _square(m)
    _square(m)
    assert len(calls) == 4
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("SUSPENSION_HIL_CACHE", str(blocker))   # a folder that cannot be made
    assert np.array_equal(_square(m), m @ m) and len(calls) == 5


@pytest.mark.unit
def test_the_wk_filter_equals_scipys_sosfilt_bit_for_bit():
    from scipy import signal
    from suspension_hil.sim import metrics
    x = np.random.default_rng(5).normal(size=20000)
    for fs in (1000.0, 500.0, 200.0):
        sos = metrics.wk_sos(fs)
        ref = signal.sosfilt(sos, x)
        assert np.array_equal(metrics.sosfilt(sos, x), ref), fs
        assert np.array_equal(metrics.wk_filter(x, fs), ref), fs


_PROBE = """
import json, sys
sys.argv = ["hil", *sys.argv[1:]]
from suspension_hil import cli
try:
    cli.main()
except SystemExit:
    pass
heavy = ("control", "scipy", "scipy.signal", "can", "cantools", "numba", "matplotlib")
print(json.dumps(sorted(m for m in heavy if m in sys.modules)), file=sys.stderr)
"""


def _imports(args, env):
    r = subprocess.run([sys.executable, "-c", _PROBE, *args], cwd=ROOT, capture_output=True,
                       text=True, timeout=300, env={**os.environ, **env})
    assert r.returncode == 0, r.stderr
    return r.stdout, json.loads(r.stderr.strip().splitlines()[-1])


@pytest.mark.unit
def test_a_run_with_its_designs_cached_imports_neither_control_scipy_signal_nor_python_can(tmp_path):
    """...and a short one not numba either: it runs the kernel's source as Python
    (suspension_hil.kernel.for_run; the same bits, tests/test_kernel.py)."""
    env = {"SUSPENSION_HIL_CACHE": str(tmp_path)}
    args = ["sim", "--duration", "1", "--controller", "fapismc-designed"]
    first, imported = _imports(args, env)
    assert "control" in imported                     # a new design: python-control designs it
    again, imported = _imports(args, env)
    assert again == first                            # the cached design is the design
    assert imported == [], imported
    long_run = ["sim", "--duration", "21", "--controller", "fapismc-designed"]
    _imports(long_run, env)
    _, imported = _imports(long_run, env)           # the compiled kernel: numba, no scipy.signal
    assert "numba" in imported and not {"control", "scipy.signal", "can", "cantools",
                                        "matplotlib"} & set(imported), imported
    for law in ("lqr", "lqr-preview"):
        _imports(["sim", "--duration", "1", "--controller", law], env)
        _, imported = _imports(["sim", "--duration", "1", "--controller", law], env)
        assert "control" not in imported and "scipy.signal" not in imported, (law, imported)


@pytest.mark.unit
def test_help_imports_none_of_the_heavy_libraries():
    out, imported = _imports(["--help"], {})
    assert "hil sim" in out or "sim" in out
    assert imported == [], imported
