"""What a link is configured as, without python-can: a scenario's `[link]` (the bus, the
monitor, timeouts) and `[[faults]]`, and the command line's `-i/-c/-b/--port`, checked here and
kept apart from what opens and runs the bus (bus, link, monitor, faults), so that reading a
scenario, `hil sim` and `hil --help` do not import python-can (0.3-0.4 s here with its MF4
support installed)."""
from __future__ import annotations

import argparse
import dataclasses
import ipaddress
import math
from dataclasses import dataclass, field
from typing import Any, Iterable

from pathlib import Path

from suspension_hil.can.busload import DEFAULT_BITRATE
from suspension_hil.can.secoc import (NODES, FreshnessStore, KeyRing, default_store_dir,
                                      load_keys)
from suspension_hil.config import build, finite, require, within

AUTO = "auto"
VCAN = "vcan0"
LEAN = "hil_udp"
DATAGRAM_INTERFACES = ("udp_multicast", LEAN)   # on interface-local groups, with a port
LOOPBACK_GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"   # scope 1: interface-local
LOOPBACK_PORT = 43113


def interface_local(group: str) -> bool:
    """True for an IPv6 multicast group of scope 1 (ffX1::/16): the kernel keeps it on the host.
    Every other group (python-can's defaults among them: IPv4, or IPv6 scope 5) can leave it."""
    try:
        addr = ipaddress.ip_address(group)
    except ValueError:
        return False
    return addr.version == 6 and addr.is_multicast and (addr.packed[1] & 0x0F) == 1


@dataclass(frozen=True)
class BusConfig:
    interface: str | None = None   # None: python-can's environment / config file, else auto
    channel: str | None = None
    bitrate: int | None = None     # for real adapters; vcan and multicast have none
    port: int = LOOPBACK_PORT      # udp_multicast and hil_udp only
    sender: str | None = None      # hil_udp: which node sends (plant, controller; else a tool)
    fd: bool = False               # CAN FD frames (SecOC's secured PDUs are 16 bytes)

    def __post_init__(self) -> None:
        if self.interface not in (None, AUTO, LEAN):
            import can                        # python-can knows its interfaces and plugins
            require(self.interface in can.VALID_INTERFACES, "interface",
                    self.interface, f"unknown; use auto or one of {sorted(can.VALID_INTERFACES)}")
        if self.bitrate is not None:
            require(self.bitrate > 0, "bitrate", self.bitrate, "must be > 0")
        require(0 < self.port < 65536, "port", self.port, "must be a UDP port")
        require(self.sender in (None, "plant", "controller", "tool"), "sender", self.sender,
                "must be plant, controller or tool (the nodes set it themselves)")


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's bus options (-i/-c/-b) on an argparse parser, with `auto` allowed."""
    group = parser.add_argument_group("CAN bus (python-can conventions)")
    group.add_argument("-i", "--interface",
                       help="python-can interface (auto, hil_udp, socketcan, udp_multicast, "
                            "virtual, ...; checked against python-can's list); default: "
                            "CAN_INTERFACE / can.ini, else auto (socketcan:vcan0 if it exists, "
                            "else the loopback hil_udp bus)")
    group.add_argument("-c", "--channel", help="channel, e.g. vcan0 or a multicast group")
    group.add_argument("-b", "--bitrate", type=int, help="bitrate of a real adapter")
    group.add_argument("--port", type=int, help="UDP port of hil_udp / udp_multicast "
                                                "(default 43113; [link.bus] port)")


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    return BusConfig(interface=args.interface, channel=args.channel, bitrate=args.bitrate,
                     port=getattr(args, "port", None) or LOOPBACK_PORT)


@dataclass(frozen=True)
class MonitorConfig:
    timeout_cycles: float = 5.0   # freshness limit, in cycle times of the message
    recover_frames: int = 3       # accepted frames in a row to regain validity
    max_errors: int = 5           # leaky error budget that drops validity

    def __post_init__(self) -> None:
        require(self.timeout_cycles > 1, "timeout_cycles", self.timeout_cycles,
                "must exceed 1 cycle")
        require(self.recover_frames >= 1, "recover_frames", self.recover_frames,
                "must be at least 1")
        require(self.max_errors >= 1, "max_errors", self.max_errors,
                "must be at least 1")


@dataclass(frozen=True)
class LinkConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    monitor: MonitorConfig = field(default_factory=MonitorConfig)
    nominal_bitrate: int = DEFAULT_BITRATE   # for the bus load figure; vcan has none
    status_period_s: float = 0.1             # PlantStatus / ControllerStatus
    peer_timeout_s: float = 15.0             # waiting for the other node to appear
    lost_peer_s: float = 2.0                 # silence after which a node ends its run
    startup_timeout_s: float = 60.0          # launch to a node's first frame (imports, design)
    secoc_key_file: str | None = None        # keys: every frame a secured PDU (can.secoc)
    secoc_store_dir: str | None = None       # the nodes' freshness stores (default: state dir)
    dbc: str | None = None                   # a user's contract, with `map`: the mapped plant
    map: str | None = None                   # the FMU-to-DBC mapping (suspension_hil.mapping)
    run_id: int = 0                          # both nodes' run identity (CmdRunId); 0: none


    def __post_init__(self) -> None:
        require(self.nominal_bitrate > 0, "nominal_bitrate", self.nominal_bitrate, "must be > 0")
        within("status_period_s", self.status_period_s, 0.0, 10.0, "s", open_low=True)
        for name in ("peer_timeout_s", "lost_peer_s", "startup_timeout_s"):
            within(name, getattr(self, name), 0.0, 3600.0, "s", open_low=True)
        ring = load_keys(self.secoc_key_file)     # a bad key file is named before any run
        require(isinstance(self.run_id, int) and 0 <= self.run_id <= 0xFFFF, "run_id",
                self.run_id, "must be a whole number 0..65535 (0: no run identity)")
        require((self.dbc is None) == (self.map is None), "map", self.map,
                "a user's contract needs both link.dbc and link.map (--dbc and --map)")
        if ring is not None:
            from suspension_hil.dbc import contract_senders
            require(self.dbc is None, "secoc_key_file", self.secoc_key_file,
                    "SecOC secures the project's contract; a user's DBC (link.dbc) brings its "
                    "own")
            ring.check_contract(contract_senders())
            if not self.bus.fd:          # secured PDUs are FD frames on every bus of the link
                object.__setattr__(self, "bus", dataclasses.replace(self.bus, fd=True))

    @property
    def keys(self) -> KeyRing | None:
        return load_keys(self.secoc_key_file)

    @property
    def store_dir(self) -> Path:
        return Path(self.secoc_store_dir) if self.secoc_store_dir else default_store_dir()

    def check_stores(self, nodes: Iterable[str] = NODES) -> None:
        """Each node's freshness store is there and intact (ConfigError if not), before any
        node starts: a lost store must never quietly become trip 0."""
        ring = self.keys
        if ring is not None:
            for node in nodes:
                FreshnessStore(ring, self.store_dir, node).read()


EVENT_KINDS = ("drop", "burst", "duplicate", "reorder", "corrupt", "freeze_counter", "stale")
KINDS = EVENT_KINDS + ("delay",)
DIRECTIONS = ("tx", "rx", "both")


@dataclass(frozen=True)
class FaultRule:
    kind: str
    ids: tuple[int, ...] = ()      # frame IDs it touches; empty means all
    direction: str = "both"        # tx: frames this node sends; rx: frames it receives
    start_s: float = 0.0           # window, seconds after the wrapper starts
    stop_s: float = math.inf
    probability: float = 1.0       # per frame (burst: loss probability in the bad state)
    p_enter: float = 0.0           # burst: good -> bad per frame
    p_exit: float = 1.0            # burst: bad -> good per frame
    bits: int = 1                  # corrupt: bits flipped per frame
    age_frames: int = 2            # stale: how old the replayed frame is
    delay_s: float = 0.0           # delay: fixed latency
    jitter_s: float = 0.0          # delay: plus uniform [0, jitter_s)
    max_frames: int = 0            # fire on at most this many frames per ID; 0: no limit

    def __post_init__(self) -> None:
        require(self.kind in KINDS, "kind", self.kind, f"must be one of {KINDS}")
        require(self.direction in DIRECTIONS, "direction", self.direction,
                f"must be one of {DIRECTIONS}")
        for i in self.ids:
            require(isinstance(i, int) and 0 <= i < 2**29, "ids", i,
                    "must be a CAN identifier")
        finite("start_s", self.start_s, nonneg=True)
        require(self.stop_s > self.start_s, "stop_s", self.stop_s, "must be after start_s")
        for name in ("probability", "p_enter", "p_exit"):
            value = getattr(self, name)
            finite(f"{name}", value)
            require(0 <= value <= 1, f"{name}", value, "must be within [0, 1]")
        require(1 <= self.bits <= 64, "bits", self.bits, "must be within 1..64")
        require(self.age_frames >= 1, "age_frames", self.age_frames, "must be >= 1")
        finite("delay_s", self.delay_s, nonneg=True)
        finite("jitter_s", self.jitter_s, nonneg=True)
        require(isinstance(self.max_frames, int) and self.max_frames >= 0, "max_frames",
                self.max_frames, "must be a whole number >= 0 (0: no limit)")

    def touches(self, frame_id: int, direction: str, t: float) -> bool:
        return ((not self.ids or frame_id in self.ids)
                and self.direction in (direction, "both")
                and self.start_s <= t < self.stop_s)


def parse_rules(entries: Iterable[dict[str, Any]], where: str = "faults") -> tuple[FaultRule, ...]:
    """Fault rules from a list of mappings (a TOML array of tables)."""
    return tuple(build(FaultRule, entry, f"{where}[{i}]") for i, entry in enumerate(entries))
