"""The user's ECU of tests/test_mapping.py as a process of its own on the rig's bus (the
controller's slot of hil_udp), at real-time priority where the OS grants it: EcuCmd every
millisecond (absolute due times) with E2E profile 1 and a known sequence of values, each exact
in the signals' scaling, for `seconds`; then the payloads it sent and the plant frames it heard
as JSON in `out`.

    python -m tests.helpers.ecu PORT SECONDS OUT.json [DELAY_S]
"""
import json
import os
import sys
import time
from pathlib import Path

import can

DBC = Path(__file__).resolve().parents[1] / "data" / "contract" / "other.dbc"


def values(k: int) -> dict:
    return {"SpeedReq": (k % 2001 - 1000) * 0.03, "GearReq": k % 4, "LevelReq": (k % 500) * 0.5}


def main(port: int, seconds: float, out: Path, delay_s: float = 0.0) -> int:
    from suspension_hil.can.bus import BusConfig, open_bus
    from suspension_hil.can.codec import Codec
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
    except (OSError, AttributeError):
        pass
    time.sleep(delay_s)
    bus = open_bus(BusConfig("hil_udp", port=port, sender="controller"))
    codec = Codec.from_file(DBC, protected={"EcuCmd", "PlantOut"})
    sent, heard = [], []
    start = time.perf_counter()
    k = 0
    while time.perf_counter() - start < seconds:
        enc = codec.encode("EcuCmd", values(k))
        bus.send(can.Message(arbitration_id=enc.frame_id, data=enc.data, is_extended_id=False))
        sent.append(enc.data.hex())
        k += 1
        due = start + k * 0.001
        while (left := due - time.perf_counter()) > 0:
            msg = bus.recv(left)
            if msg is not None:
                heard.append([msg.arbitration_id, msg.is_extended_id, bytes(msg.data).hex()])
    bus.shutdown()
    out.write_text(json.dumps({"sent": sent, "heard": heard}))
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]), float(sys.argv[2]), Path(sys.argv[3]),
                  float(sys.argv[4]) if len(sys.argv) > 4 else 0.0))
