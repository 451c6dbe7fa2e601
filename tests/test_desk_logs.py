"""Logs the desk tools read: the CAN log's frames also as BLF, ASC, TRC and MF4 through
python-can's writers, read back by python-can's readers; the MF4 decoded to physical values by
asammdf with the DBC; a bad `--log` named before any run."""
import subprocess
import time
import uuid

import can
import numpy as np
import pytest

from suspension_hil.can.codec import Codec
from suspension_hil.config import ConfigError
from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.rig.canlog import DESK_FORMATS, CanLog, check_desk_log
from suspension_hil.rig.watcher import BusWatcher
from tests.helpers.rig import HIL, PORT, ROOT, metrics, parse_log, rig, scenario_file

N = 300


@pytest.mark.unit
def test_every_desk_format_holds_the_frames_of_the_can_log(tmp_path):
    channel = uuid.uuid4().hex
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    desk = tuple(tmp_path / f"bus{suffix}" for suffix in DESK_FORMATS)
    log = CanLog(rx, tmp_path / "can.log", "can0", BusWatcher(1000.0), desk=desk).start()
    codec = Codec.from_file(SUSPENSION_DBC)
    sent = []
    for k in range(N):
        name = ("SensorFrame", "ForceCommand")[k % 2]
        enc = codec.encode(name, {"BodyAcc": 0.01 * k, "Force": 5.0 * k, "CmdEchoCounter": k % 15})
        sent.append((name, 0.01 * k if name == "SensorFrame" else 5.0 * k))
        tx.send(can.Message(arbitration_id=enc.frame_id, data=enc.data, is_extended_id=False,
                            channel="from-the-wire", timestamp=time.time()))
    time.sleep(0.2)
    report = log.stop()
    rx.shutdown()
    tx.shutdown()
    assert report["frames"] == N and report["failure"] is None
    reference = parse_log(tmp_path / "can.log")
    for path in desk:
        frames = list(can.LogReader(str(path)))
        assert [(m.arbitration_id, bytes(m.data)) for m in frames] == reference, path.name
        assert all(not m.is_extended_id for m in frames)
    # MF4 to physical values: asammdf decodes it with the project's DBC
    from asammdf import MDF
    decoded = MDF(str(tmp_path / "bus.mf4")).extract_bus_logging({"CAN": [(str(SUSPENSION_DBC), 0)]})
    body_acc = decoded.get("BodyAcc").samples
    force = decoded.get("Force").samples
    np.testing.assert_allclose(body_acc, [v for n, v in sent if n == "SensorFrame"], atol=1e-3)
    np.testing.assert_allclose(force, [v for n, v in sent if n == "ForceCommand"], atol=0.5)


@pytest.mark.unit
@pytest.mark.parametrize("name", ["bus.csv", "bus", "bus.log"])
def test_a_log_format_python_can_cannot_give_the_desk_is_refused(name):
    with pytest.raises(ConfigError) as err:
        check_desk_log(name)
    assert err.value.field == "--log" and ".blf, .asc, .trc, .mf4" in str(err.value)


@pytest.mark.rig
def test_hil_rig_writes_the_desk_logs_beside_can_log(tmp_path):
    r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, port=PORT + 41)),
                 "--no-trace", "--duration", "2", "--log", "bus.blf", "--log", "bus.mf4")
    assert r.returncode == 0, r.stderr
    m = metrics(out)
    assert m["files"]["bus.blf"].startswith("present") and m["files"]["bus.mf4"].startswith("present")
    reference = parse_log(out / "can.log")
    for name in ("bus.blf", "bus.mf4"):
        frames = [(msg.arbitration_id, bytes(msg.data)) for msg in can.LogReader(str(out / name))]
        assert frames == reference and len(frames) >= 4000, name
    bad = subprocess.run(HIL + ["rig", "--log", "bus.xlsx", "--out", str(tmp_path / "no")],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--log" in bad.stderr and not (tmp_path / "no").exists()
