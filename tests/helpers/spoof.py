"""The counter-following command spoofer of the lockstep tests: a third party that sends a
ForceCommand with the controller's next counter and the right echo, its CRC right."""
import can


def spoof_command(spoofer, bus, plant, ctrl, force: float = 3000.0) -> None:
    """`spoofer`: a Codec of the contract (with or without a key) that is not the controller's."""
    spoofer._by_name["ForceCommand"].counter = ctrl.link.codec._by_name["ForceCommand"].counter
    enc = spoofer.encode("ForceCommand", {"Force": force, "CmdMode": 2,
                                          "CmdEchoCounter": plant._last_sensor_counter})
    bus.send(can.Message(arbitration_id=enc.frame_id, data=enc.data, is_extended_id=False))
