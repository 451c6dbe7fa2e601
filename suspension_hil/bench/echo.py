"""An echo node: answers every frame with ID + 1 and the same data (transport checks).

The far end of the transport contract suite and of `hil bench`'s round trips. Run it as a
process (`python -m suspension_hil.bench.echo -i udp_multicast -c GROUP --port N`) or in a thread
(`serve(bus)`). A frame with ID 0x7FE stops it after it answers."""
import argparse
import sys

import can

STOP_ID = 0x7FE


def serve(bus: can.BusABC, idle_timeout_s: float = 20.0) -> int:
    answered = 0
    while True:
        msg = bus.recv(idle_timeout_s)
        if msg is None:
            return answered
        bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data,
                             dlc=msg.dlc, is_extended_id=msg.is_extended_id))
        answered += 1
        if msg.arbitration_id == STOP_ID:
            return answered


def main(argv=None) -> int:
    from suspension_hil.can.bus import BusConfig, add_bus_arguments, bus_config_from_args, open_bus
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)                    # with --port
    parser.add_argument("--sender", default="controller", help="hil_udp: the slot it sends on")
    args = parser.parse_args(argv)
    config = bus_config_from_args(args)
    bus = open_bus(BusConfig(config.interface, config.channel, config.bitrate, config.port,
                             sender=args.sender))
    print("ready", flush=True)
    try:
        print("answered", serve(bus), flush=True)
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
