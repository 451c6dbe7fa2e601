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
try:
    can.Logger(path)
except NotImplementedError:
    print("mf4 before require: refused")
from suspension_hil import mf4
mf4.require()
log = can.Logger(path)
log.on_message_received(can.Message(arbitration_id=0x101, data=b"\\x01\\x02", timestamp=1.5))
log.stop()
print("read back", [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(path)])
import asammdf
print("asammdf", asammdf.__name__)
"""


def test_python_can_loads_without_asammdf_and_an_mf4_log_still_works():
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines == ["at import False False", "mf4 before require: refused",
                     "read back [(257, b'\\x01\\x02')]", "asammdf asammdf"], r.stdout


def test_asammdf_imported_first_is_left_to_python_can():
    """A process that imported asammdf itself before python-can gets python-can's MF4 support
    at once (nothing hidden)."""
    r = subprocess.run([sys.executable, "-c", "import asammdf, suspension_hil, can.io.mf4 as m; "
                        "print(m.asammdf is asammdf)"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stderr
