"""A python-can bus from python-can's own conventions, with an `auto` choice for this project.

Settings come, first found first, from the command line (`-i/--interface`, `-c/--channel`,
`-b/--bitrate`, as python-can's tools spell them), python-can's `can.rc` dict, its environment
variables (`CAN_INTERFACE`, `CAN_CHANNEL`, `CAN_BITRATE`, `CAN_CONFIG`) and its config file
(`~/can.conf`, `/etc/can.conf`, `~/.can`, `~/.canrc`; section `[default]`). When none names an
interface, or it is `auto`: `socketcan` on `vcan0` if that interface exists, else the project's
lean `hil_udp` (suspension_hil.can.lean) on an interface-local IPv6 group with hop limit 0,
which the kernel loops back and never sends off the host. python-can's `udp_multicast` on the
same kind of group stays selectable.

python-can's multicast bus hears its own frames; SocketCAN, `virtual` and `hil_udp` do not. The
bus returned here filters them out, so every transport behaves alike.
"""
from __future__ import annotations

import socket
from collections import deque
from pathlib import Path
from typing import Any

import can
import can.util

from suspension_hil.can.settings import (AUTO, DATAGRAM_INTERFACES, LEAN, LOOPBACK_GROUP,
                                          LOOPBACK_PORT, VCAN, BusConfig, add_bus_arguments,
                                          bus_config_from_args, interface_local)
from suspension_hil.config import ConfigError, require

__all__ = ["AUTO", "DATAGRAM_INTERFACES", "LEAN", "LOOPBACK_GROUP", "LOOPBACK_PORT", "VCAN",
           "BusConfig", "add_bus_arguments", "bus_config_from_args", "interface_local",
           "has_netdev", "kernel_has_can", "resolve", "open_bus", "probe", "OwnFrameFilter"]
_VCAN_HELP = ("create it with: sudo modprobe vcan && sudo ip link add dev vcan0 type vcan "
              "&& sudo ip link set up vcan0")

def has_netdev(name: str) -> bool:
    return Path("/sys/class/net", name).exists()


def kernel_has_can() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        return True
    except (OSError, AttributeError):
        return False


def _python_can_settings() -> dict[str, Any]:
    """What python-can's can.rc, environment and config file say, in python-can's order."""
    settings: dict[str, Any] = {}
    for source in (can.rc, can.util.load_environment_config(), can.util.load_file_config()):
        for key, value in source.items():
            settings.setdefault("interface" if key == "bustype" else key, value)
    return settings


def resolve(config: BusConfig = BusConfig()) -> dict[str, Any]:
    """The keyword arguments for `can.Bus`, with `auto` decided; raises ConfigError."""
    given = {k: v for k, v in (("interface", config.interface), ("channel", config.channel),
                               ("bitrate", config.bitrate)) if v is not None}
    settings = {**(_python_can_settings() if "interface" not in given else {}), **given}
    interface = settings.get("interface") or AUTO
    if interface == AUTO:
        interface = "socketcan" if has_netdev(VCAN) and kernel_has_can() else LEAN
        settings.setdefault("channel", VCAN if interface == "socketcan" else LOOPBACK_GROUP)
    require(interface in can.VALID_INTERFACES, "link.bus.interface", interface,
            f"unknown; use auto or one of {sorted(can.VALID_INTERFACES)}")
    kwargs = {"interface": interface, **{k: v for k, v in settings.items() if k != "interface"}}
    if interface == "socketcan":
        if config.fd:                          # the socket takes and gives CAN FD frames
            kwargs["fd"] = True
        channel = kwargs.setdefault("channel", VCAN)
        require(kernel_has_can(), "link.bus.interface", interface,
                "this kernel has no SocketCAN (AF_CAN); use auto or udp_multicast")
        require(has_netdev(channel), "link.bus.channel", channel,
                f"no such network interface; {_VCAN_HELP}" if channel == VCAN
                else "no such network interface")
    elif interface in DATAGRAM_INTERFACES:
        channel = kwargs.setdefault("channel", LOOPBACK_GROUP)
        require(interface_local(channel), "link.bus.channel", channel,
                f"not an interface-local IPv6 multicast group (ffX1::), so frames could reach "
                f"the network; use {LOOPBACK_GROUP}")
        kwargs.setdefault("port", config.port)
        kwargs.pop("bitrate", None)
        if interface == LEAN:
            if config.sender is not None:
                kwargs["sender"] = config.sender
        else:
            kwargs.setdefault("hop_limit", 0)
            kwargs.setdefault("fd", config.fd)
    elif interface == "virtual":
        kwargs.setdefault("channel", "suspension-hil")
        kwargs.pop("bitrate", None)
    return kwargs


def open_bus(config: BusConfig = BusConfig(), **extra: Any) -> can.BusABC:
    """A python-can bus for `config`; ConfigError names what is wrong if it cannot open."""
    kwargs = {**resolve(config), **extra}
    try:
        bus = can.Bus(ignore_config=True, **kwargs)
    except (can.CanError, OSError, ImportError) as exc:
        raise ConfigError("link.bus", kwargs, f"could not open the bus: {exc}") from exc
    return OwnFrameFilter(bus) if kwargs["interface"] == "udp_multicast" else bus


def probe(config: BusConfig = BusConfig()) -> None:
    """Open the bus once and close it: what only opening finds (an interface scope that names
    no interface, say) is a ConfigError before anything starts."""
    open_bus(config).shutdown()


class OwnFrameFilter(can.BusABC):
    """Drops the frames a bus hears of its own sending (multicast loops them back)."""

    def __init__(self, bus: can.BusABC, remember: int = 256):
        self.bus = bus
        self._sent: deque[tuple[int, bytes]] = deque(maxlen=remember)
        super().__init__(channel=bus.channel_info)
        self.channel_info = bus.channel_info

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)
        self._sent.append((msg.arbitration_id, bytes(msg.data)))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.bus.recv(timeout)
        while msg is not None and self._is_own(msg):
            msg = self.bus.recv(0)             # drain on without waiting; BusABC waits on
        return msg, False

    def _is_own(self, msg: can.Message) -> bool:
        try:
            self._sent.remove((msg.arbitration_id, bytes(msg.data)))
            return True
        except ValueError:
            return False

    def shutdown(self) -> None:
        if not self._is_shutdown:
            super().shutdown()
            self.bus.shutdown()

    def fileno(self) -> int:
        return self.bus.fileno()
