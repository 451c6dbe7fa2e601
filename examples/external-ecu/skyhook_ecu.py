"""An external controller ECU for the suspension-hil plant, written with python-can and cantools
only (nothing of suspension-hil is imported): what an ECU team's own code has to do to drive
`hil rig --controller external`.

It speaks the DBC: on each SensorFrame it answers a ForceCommand that echoes the frame's
counter, and every 100 ms a ControllerStatus; every frame carries its 4-bit counter and the
CRC8 of AUTOSAR E2E profile 1 (SAE J1850 over the frame ID's two bytes and the payload after
byte 0). The law is skyhook on an estimated body velocity (the body acceleration integrated
through a 0.2 Hz high-pass, so the estimate does not drift): F = -c_sky * v_body. It stops
when the plant's status says it stopped in two valid frames in a row, or the bus goes silent.

    python skyhook_ecu.py --dbc ../../dbc/suspension.dbc --interface hil_udp --port 43113
    python skyhook_ecu.py --dbc suspension.dbc --interface socketcan --channel can0

Another contract is a matter of options: examples/fmu-plant runs it on its own DBC with
`--sensor ChassisSensors:BodyAccel --command DamperDemand:ForceDemand --echo '' --set
DemandMode=1 --status '' --plant-status ''`.
"""
import argparse
import math
import sys
import time

import can
import cantools

ACTIVE, STOPPED = 2, 4


def crc8_p01(frame_id: int, payload: bytes) -> int:
    """AUTOSAR E2E profile 1 CRC: SAE J1850 polynomial 0x1D, start 0, over the data ID's low and
    high byte and the payload without its CRC byte."""
    crc = 0
    for byte in bytes([frame_id & 0xFF, frame_id >> 8]) + payload[1:]:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def intact(msg: can.Message) -> bool:
    return len(msg.data) == 8 and msg.data[0] == crc8_p01(msg.arbitration_id, bytes(msg.data))


class Sender:
    """Encodes a message with cantools, then writes its counter (0..14) and CRC."""

    def __init__(self, bus, db, name):
        self.bus, self.message, self.counter = bus, db.get_message_by_name(name), 0

    def send(self, values: dict) -> None:
        every = {signal.name: 0 for signal in self.message.signals}   # the rest zero
        data = bytearray(self.message.encode(every | values, strict=False))
        data[1] = (data[1] & 0xF0) | self.counter
        data[0] = crc8_p01(self.message.frame_id, bytes(data))
        self.counter = (self.counter + 1) % 15
        self.bus.send(can.Message(arbitration_id=self.message.frame_id, data=bytes(data),
                                  is_extended_id=False))


def _pair(text: str) -> tuple[str, str]:
    message, _, signal = text.partition(":")
    return message, signal


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--interface", default="socketcan")
    ap.add_argument("--channel", help="default: the interface's own")
    ap.add_argument("--port", type=int, help="hil_udp's port")
    ap.add_argument("--c-sky", type=float, default=2500.0, help="N s/m")
    ap.add_argument("--silence-s", type=float, default=2.0, help="stop after this long silent")
    ap.add_argument("--wait-s", type=float, default=60.0, help="give up if no plant by then")
    # the contract: the project's by default, any DBC whose frames carry E2E profile 1
    ap.add_argument("--sensor", default="SensorFrame:BodyAcc", help="MESSAGE:SIGNAL, m/s^2")
    ap.add_argument("--command", default="ForceCommand:Force", help="MESSAGE:SIGNAL, N")
    ap.add_argument("--echo", default="CmdEchoCounter",
                    help="the command's signal that echoes the sensor frame's counter ('' none)")
    ap.add_argument("--set", default="CmdMode=2,CmdFlags=2,CmdLaw=255",
                    help="more command signals, NAME=VALUE,...")
    ap.add_argument("--status", default="ControllerStatus", help="its status frame ('' none)")
    ap.add_argument("--plant-status", default="PlantStatus",
                    help="the plant's status frame that says it stopped ('' none)")
    a = ap.parse_args(argv)
    db = cantools.database.load_file(a.dbc)
    kwargs = {"interface": a.interface}
    if a.channel:
        kwargs["channel"] = a.channel
    if a.port:
        kwargs["port"] = a.port
    if a.interface == "hil_udp":
        kwargs["sender"] = "controller"          # its frames go out in the controller's group
        kwargs.setdefault("channel", "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173")
    bus = can.Bus(**kwargs)
    (sensor_name, accel), (command_name, force_signal) = _pair(a.sensor), _pair(a.command)
    command = Sender(bus, db, command_name)
    status = Sender(bus, db, a.status) if a.status else None
    sensor = db.get_message_by_name(sensor_name)
    plant_status = db.get_message_by_name(a.plant_status) if a.plant_status else None
    extra = {k: float(v) for k, v in (kv.split("=") for kv in a.set.split(",") if kv)}
    dt, tau = 1e-3, 1 / (2 * math.pi * 0.2)
    velocity, answered, stops = 0.0, 0, 0
    last_frame = next_status = time.monotonic()
    mode = 1                                    # waiting for the plant
    try:
        while True:
            now = time.monotonic()
            if status is not None and now >= next_status:
                status.send({"CtrlMode": mode, "CtrlEstimatorValid": int(answered > 0),
                             "CtrlAdaptiveGainLog": -12.8})
                next_status = now + 0.1
            msg = bus.recv(0.01)
            if msg is None:
                if now - last_frame > (a.silence_s if answered else a.wait_s):
                    break
                continue
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or not intact(msg):
                continue
            if plant_status is not None and msg.arbitration_id == plant_status.frame_id:
                stopped = plant_status.decode(bytes(msg.data))["PlantMode"] == STOPPED
                stops = stops + 1 if stopped else 0
                if stops >= 2:
                    break
            elif msg.arbitration_id == sensor.frame_id:
                values = sensor.decode(bytes(msg.data), decode_choices=False)
                velocity += dt * (values[accel] - velocity / tau)
                mode, last_frame = ACTIVE, now
                force = max(-3000.0, min(3000.0, -a.c_sky * velocity))
                echo = {a.echo: msg.data[1] & 0x0F} if a.echo else {}
                command.send({force_signal: force, **echo, **extra})
                answered += 1
    except KeyboardInterrupt:
        pass
    finally:
        mode = STOPPED
        if status is not None:
            status.send({"CtrlMode": STOPPED, "CtrlAdaptiveGainLog": -12.8})
        bus.shutdown()
    print(f"skyhook ECU: {answered} sensor frames answered", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
