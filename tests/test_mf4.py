"""python-can loads without asammdf (and pandas) until an MF4 file is asked for
(suspension_hil.mf4): node start-up is not charged for a log format it does not write."""
import subprocess
import sys

import pytest

pytestmark = pytest.mark.unit

PROBE = """
import sys, tempfile, os
import suspension_hil.can.bus, can
print("at import", "asammdf" in sys.modules, "pandas" in sys.modules)
path = os.path.join(tempfile.mkdtemp(), "bus.mf4")
log = can.Logger(path)                 # a user's own MF4 log: no require() called
print("at the first writer", "asammdf" in sys.modules)
log.on_message_received(can.Message(arbitration_id=0x101, data=b"\\x01\\x02", timestamp=1.5))
log.stop()
print("read back", [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(path)])
import asammdf
print("asammdf", asammdf.__name__)
"""


def test_python_can_loads_without_asammdf_and_an_mf4_log_still_works():
    """Not loaded at import; python-can's own MF4 writer and reader, made as a user would
    (nothing of ours called), load it and work."""
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines == ["at import False False", "at the first writer True",
                     "read back [(257, b'\\x01\\x02')]", "asammdf asammdf"], r.stdout


def test_asammdf_imported_first_is_left_to_python_can():
    """A process that imported asammdf itself before python-can gets python-can's MF4 support
    at once (nothing hidden)."""
    r = subprocess.run([sys.executable, "-c", "import asammdf, suspension_hil, can.io.mf4 as m; "
                        "print(m.asammdf is asammdf)"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stderr


def test_without_asammdf_an_mf4_log_fails_with_python_cans_own_error():
    """Where asammdf is not installed, python-can's NotImplementedError, as without this."""
    probe = """
import sys, importlib.abc
class Absent(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "asammdf":
            raise ModuleNotFoundError("No module named 'asammdf'")
sys.meta_path.insert(0, Absent())
import suspension_hil, can
try:
    can.Logger("/tmp/never-written.mf4")
except NotImplementedError as err:
    print("refused:", "asammdf" in str(err))
"""
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "refused: True", r.stdout + r.stderr
