"""One transport contract, run on python-can's `virtual` bus (peer in a thread, tier unit) and on
the loopback `udp_multicast` bus (peer in a second process, tier rig); `socketcan` joins it in
the vcan VM (tier vm: tests/test_vcan_vm.py runs `pytest --transports socketcan` there). Which
transports run is the `--transports` option (tests/conftest.py), printed in the header.

The contract: frames arrive intact and in order, standard and extended IDs and every DLC
survive, a node never hears its own frames, recv times out with None, and shutdown is clean."""
import os
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from suspension_hil.can.bus import LOOPBACK_GROUP, BusConfig, interface_local, open_bus, resolve
from suspension_hil.bench.echo import STOP_ID, serve

ROOT = Path(__file__).resolve().parents[1]
TIER = {"virtual": pytest.mark.unit, "udp_multicast": pytest.mark.rig, "hil_udp": pytest.mark.rig,
        "socketcan": pytest.mark.vm}


class Peer:
    """An echo peer on the same bus as the test: a thread for virtual, a process otherwise."""

    def __init__(self, interface):
        if interface == "virtual":
            self.config = BusConfig("virtual", channel=uuid.uuid4().hex)
            far = open_bus(self.config)
            self.thread = threading.Thread(target=lambda: (serve(far, 5.0), far.shutdown()))
            self.thread.start()
            self.proc = None
        else:
            channel = LOOPBACK_GROUP if interface in ("udp_multicast", "hil_udp") else None
            # a port of its own, so parallel runs on one host do not hear each other; the test
            # sends as the plant, the echo as the controller (hil_udp's slots)
            self.config = BusConfig(interface, channel=channel, port=40000 + os.getpid() % 20000,
                                    sender="plant")
            cmd = [sys.executable, "-m", "suspension_hil.bench.echo", "-i", interface,
                   "--port", str(self.config.port)] + (["-c", channel] if channel else [])
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT)
            assert self.proc.stdout.readline().strip() == "ready"
        self.bus = open_bus(self.config)
        self._handshake()

    def _handshake(self):
        """Ping until the peer answers: a multicast join can take a moment."""
        for _ in range(200):
            self.bus.send(can.Message(arbitration_id=0x10, data=b"hi", is_extended_id=False))
            reply = self.bus.recv(0.05)
            if reply is not None:
                while self.bus.recv(0.05) is not None:    # answers to earlier pings
                    pass
                return
        raise AssertionError("peer never answered")

    def close(self):
        self.bus.send(can.Message(arbitration_id=STOP_ID, data=b"", is_extended_id=False))
        self.bus.recv(1.0)
        self.bus.shutdown()
        if self.proc:
            assert self.proc.wait(10) == 0
            self.proc.stdout.close()
        else:
            self.thread.join(10)
            assert not self.thread.is_alive()


def pytest_generate_tests(metafunc):
    """The `peer` of every contract test, once per transport asked for, in that one's tier."""
    if "peer" in metafunc.fixturenames:
        chosen = metafunc.config.getoption("transports")
        metafunc.parametrize("peer", [pytest.param(t, marks=TIER[t], id=t) for t in chosen],
                             indirect=True)


@pytest.fixture
def peer(request):
    p = Peer(request.param)
    yield p
    p.close()


def test_ping_pong_frames_arrive_intact_and_in_order(peer):
    for k in range(300):
        data = k.to_bytes(2, "little") + bytes(6)
        peer.bus.send(can.Message(arbitration_id=0x100, data=data, is_extended_id=False))
        reply = peer.bus.recv(2.0)
        assert reply is not None, k
        assert (reply.arbitration_id, bytes(reply.data)) == (0x101, data)


def test_a_burst_arrives_complete_and_in_order(peer):
    """64 frames back to back: a CAN controller's receive FIFO holds far fewer, and the
    multicast loopback overflows its socket buffer somewhere above 100 (own frames count)."""
    for k in range(64):
        peer.bus.send(can.Message(arbitration_id=0x200, data=k.to_bytes(2, "little"),
                                  is_extended_id=False))
    got = []
    while len(got) < 64 and (reply := peer.bus.recv(2.0)) is not None:
        got.append(int.from_bytes(reply.data, "little"))
    assert got == list(range(64))


@pytest.mark.parametrize("extended", [False, True])
def test_ids_and_every_dlc_survive(peer, extended):
    frame_id = 0x1ABCDE00 if extended else 0x300
    for dlc in range(9):
        data = bytes(range(0xA0, 0xA0 + dlc))
        peer.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=extended))
        reply = peer.bus.recv(2.0)
        assert reply is not None
        assert (reply.arbitration_id, reply.is_extended_id, reply.dlc, bytes(reply.data)) == \
            (frame_id + 1, extended, dlc, data)


def test_a_node_never_hears_itself_and_silence_times_out(peer):
    peer.bus.send(can.Message(arbitration_id=0x400, data=b"\x01", is_extended_id=False))
    heard = []
    while (msg := peer.bus.recv(0.3)) is not None:
        heard.append(msg.arbitration_id)
    assert heard == [0x401]
    assert peer.bus.recv(0.05) is None


# -- choosing the bus ---------------------------------------------------------------------------

@pytest.fixture
def clean_env(monkeypatch, tmp_path):
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))       # no ~/.canrc
    monkeypatch.setattr("can.rc", {})


@pytest.mark.unit
def test_auto_is_the_lean_loopback_transport_without_vcan(clean_env, monkeypatch):
    monkeypatch.setattr("suspension_hil.can.bus.has_netdev", lambda name: False)
    kwargs = resolve(BusConfig(sender="plant"))
    assert kwargs == {"interface": "hil_udp", "channel": LOOPBACK_GROUP, "port": 43113,
                      "sender": "plant"}
    assert LOOPBACK_GROUP.startswith("ff11:")                  # scope 1: interface-local
    multicast = resolve(BusConfig("udp_multicast"))            # python-can's stays selectable
    assert multicast["hop_limit"] == 0 and multicast["channel"] == LOOPBACK_GROUP


@pytest.mark.unit
def test_auto_is_socketcan_vcan0_where_it_exists(clean_env, monkeypatch):
    monkeypatch.setattr("suspension_hil.can.bus.has_netdev", lambda name: name == "vcan0")
    monkeypatch.setattr("suspension_hil.can.bus.kernel_has_can", lambda: True)
    assert resolve(BusConfig("auto")) == {"interface": "socketcan", "channel": "vcan0"}


@pytest.mark.unit
def test_python_can_environment_and_config_file_are_honoured(clean_env, monkeypatch, tmp_path):
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-file\n")
    assert resolve(BusConfig())["channel"] == "from-file"
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    assert resolve(BusConfig()) == {"interface": "virtual", "channel": "from-env"}
    # the command line wins over both
    assert resolve(BusConfig("virtual", channel="cli"))["channel"] == "cli"


@pytest.mark.unit
def test_asking_for_vcan0_without_it_is_a_clear_error(clean_env, monkeypatch):
    monkeypatch.setattr("suspension_hil.can.bus.kernel_has_can", lambda: True)
    monkeypatch.setattr("suspension_hil.can.bus.has_netdev", lambda name: False)
    with pytest.raises(ValueError, match=r"link.bus.channel = 'vcan0'.*ip link add dev vcan0"):
        resolve(BusConfig("socketcan", channel="vcan0"))
    monkeypatch.setattr("suspension_hil.can.bus.kernel_has_can", lambda: False)
    with pytest.raises(ValueError, match=r"link.bus.interface = 'socketcan'.*no SocketCAN"):
        resolve(BusConfig("socketcan"))


@pytest.mark.unit
def test_unknown_interface_and_network_multicast_groups_are_refused(clean_env, monkeypatch):
    with pytest.raises(ValueError, match=r"interface = 'carrier-pigeon'.*unknown"):
        BusConfig("carrier-pigeon")
    monkeypatch.setenv("CAN_INTERFACE", "carrier-pigeon")
    with pytest.raises(ValueError, match=r"link.bus.interface = 'carrier-pigeon'"):
        resolve(BusConfig())
    # every group that is not interface-local is refused; python-can's own defaults (read
    # from the library, IPv4 and IPv6 scope 5) among them
    from can.interfaces.udp_multicast import UdpMulticastBus
    defaults = [getattr(UdpMulticastBus, f"DEFAULT_GROUP_IPv{v}") for v in (6, 4)]
    for group in (*defaults, "ff05::1234", "ff0e::1", "239.1.2.3", "not-an-address"):
        with pytest.raises(ValueError, match="could reach the network"):
            resolve(BusConfig("udp_multicast", channel=group))
    assert interface_local(LOOPBACK_GROUP) and interface_local("ff01::42")


# -- hil_udp, the lean transport -----------------------------------------------------------------

def _lean(sender=None, port=None):
    return open_bus(BusConfig("hil_udp", channel=LOOPBACK_GROUP, sender=sender,
                              port=port or 41000 + os.getpid() % 20000))


@pytest.mark.rig
def test_hil_udp_listener_hears_every_sender_and_no_node_hears_itself():
    plant, ctrl, tool, listener = (_lean("plant"), _lean("controller"), _lean("tool"), _lean())
    try:
        for bus, fid in ((plant, 0x100), (ctrl, 0x101), (tool, 0x7AB)):
            bus.send(can.Message(arbitration_id=fid, data=bytes([fid & 0xFF]), is_extended_id=False))
        heard = lambda bus: sorted(m.arbitration_id for m in iter(lambda: bus.recv(0.3), None))  # noqa: E731
        assert heard(listener) == [0x100, 0x101, 0x7AB]
        assert heard(plant) == [0x101, 0x7AB] and heard(ctrl) == [0x100, 0x7AB]
    finally:
        for bus in (plant, ctrl, tool, listener):
            bus.shutdown()


@pytest.mark.rig
def test_hil_udp_drains_a_loggers_batch_in_the_order_the_frames_came():
    """A listener joins one socket per sender; its batch is merged by the kernel's stamps, so
    can.log is in time order as candump's is (it once came socket by socket, and a command
    stood in the log before the sensor frame it answered)."""
    import time
    plant, ctrl, listener = _lean("plant"), _lean("controller"), _lean()
    try:
        for k in range(6):
            bus, fid = (plant, 0x100) if k % 2 == 0 else (ctrl, 0x101)
            bus.send(can.Message(arbitration_id=fid, data=bytes([k]), is_extended_id=False))
            time.sleep(0.002)
        time.sleep(0.05)
        batch = listener.drain()
        assert [m.data[0] for m in batch] == list(range(6)), [(m.arbitration_id, m.data[0])
                                                            for m in batch]
        assert all(a.timestamp <= b.timestamp for a, b in zip(batch, batch[1:]))
    finally:
        for bus in (plant, ctrl, listener):
            bus.shutdown()


@pytest.mark.rig
def test_hil_udp_takes_no_unicast_and_counts_datagrams_that_are_not_frames():
    import socket as so
    from suspension_hil.can.lean import HEADER, MAGIC, group_of, multicast_interface
    port = 41500 + os.getpid() % 10000
    listener = _lean(port=port)
    try:
        local = {a[4][0] for a in so.getaddrinfo(so.gethostname(), None)} | {"::1", "127.0.0.1"}
        frame = HEADER.pack(MAGIC, 0, 1, 0x100) + b"\x01"
        for address in local:
            family = so.AF_INET6 if ":" in address else so.AF_INET
            with so.socket(family, so.SOCK_DGRAM) as s:
                s.sendto(frame, (address, port))
        assert listener.recv(0.3) is None                       # bound to the groups only
        index = multicast_interface()
        with so.socket(so.AF_INET6, so.SOCK_DGRAM) as s:
            s.setsockopt(so.IPPROTO_IPV6, so.IPV6_MULTICAST_HOPS, 0)
            s.setsockopt(so.IPPROTO_IPV6, so.IPV6_MULTICAST_IF, index)
            to = (group_of(LOOPBACK_GROUP, "tool"), port, 0, index)
            for junk in (b"", b"\x00" * 3, b"not a frame at all", HEADER.pack(MAGIC, 0, 9, 1)):
                s.sendto(junk, to)
            s.sendto(frame, to)
        msg = listener.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x100 and bytes(msg.data) == b"\x01"
        assert listener.garbage == 4
    finally:
        listener.shutdown()


@pytest.mark.rig
@pytest.mark.parametrize("kwargs, words", [
    ({"channel": "vcan0"}, "not an IPv6 address"),
    ({"channel": "ff02::1"}, "not an interface-local"),
    ({"channel": LOOPBACK_GROUP, "port": "abc"}, "port 'abc' is not a number"),
    ({"channel": LOOPBACK_GROUP, "port": 0}, "not a UDP port"),
    ({"channel": LOOPBACK_GROUP, "interface_name": "lo"}, "carries no multicast"),
    ({"channel": LOOPBACK_GROUP, "interface_name": "nosuchif"}, "no such network interface"),
    ({"channel": LOOPBACK_GROUP + "%nosuchif"}, "no such network interface"),
    ({"channel": LOOPBACK_GROUP, "sender": "nobody"}, "sender 'nobody' unknown"),
])
def test_hil_udp_refuses_bad_options_with_python_cans_typed_error(kwargs, words):
    from suspension_hil.can.lean import LeanUdpBus
    with pytest.raises(can.CanInitializationError, match=words):
        LeanUdpBus(**kwargs)


@pytest.mark.rig
@pytest.mark.parametrize("msg, words", [
    (can.Message(arbitration_id=1 << 32, data=b""), "beyond a 29-bit"),
    (can.Message(arbitration_id=0x12345, is_extended_id=False, data=b""), "beyond a 11-bit"),
    (can.Message(arbitration_id=0x100, is_extended_id=False, dlc=8, data=b"\x01\x02"),
     "DLC 8 but 2 data bytes"),
    (can.Message(arbitration_id=0x100, is_extended_id=False, is_fd=True, data=bytes(13)),
     "CAN FD frame carries 0-8, 12, 16"),
    (can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(12)),
     "classic CAN frame carries at most 8"),
])
def test_hil_udp_refuses_at_send_what_it_cannot_carry(msg, words):
    bus = _lean("tool", port=41700 + os.getpid() % 10000)
    try:
        with pytest.raises(can.CanOperationError, match=words):
            bus.send(msg)
    finally:
        bus.shutdown()


@pytest.mark.rig
def test_hil_udp_carries_can_fd_frames_with_their_flags():
    """SecOC's secured PDUs are 16-byte CAN FD frames with the data phase switched."""
    port = 41950 + os.getpid() % 10000
    listener, tool = _lean(port=port), _lean("tool", port=port)
    try:
        data = bytes(range(16))
        tool.send(can.Message(arbitration_id=0x101, is_extended_id=False, is_fd=True,
                              bitrate_switch=True, data=data))
        tool.send(can.Message(arbitration_id=0x1ABCDE, is_fd=True, error_state_indicator=True,
                              data=bytes(64)))
        got = [listener.recv(1.0), listener.recv(1.0)]
        assert [(m.arbitration_id, bytes(m.data), m.is_fd, m.bitrate_switch,
                 m.error_state_indicator, m.dlc) for m in got] == [
            (0x101, data, True, True, False, 16), (0x1ABCDE, bytes(64), True, False, True, 64)]
    finally:
        listener.shutdown()
        tool.shutdown()


@pytest.mark.rig
def test_hil_udp_takes_unknown_flag_bits_and_ids_beyond_their_format_for_garbage():
    import socket as so
    from suspension_hil.can.lean import HEADER, MAGIC, group_of, multicast_interface
    port = 41900 + os.getpid() % 10000
    listener = _lean(port=port)
    try:
        index = multicast_interface()
        with so.socket(so.AF_INET6, so.SOCK_DGRAM) as s:
            s.setsockopt(so.IPPROTO_IPV6, so.IPV6_MULTICAST_HOPS, 0)
            s.setsockopt(so.IPPROTO_IPV6, so.IPV6_MULTICAST_IF, index)
            to = (group_of(LOOPBACK_GROUP, "tool"), port, 0, index)
            for junk in (HEADER.pack(MAGIC, 0x80, 1, 0x100) + b"\x01",     # unknown flag bit
                         HEADER.pack(MAGIC, 8, 13, 0x100) + bytes(13),     # FD of 13 bytes
                         HEADER.pack(MAGIC, 16, 1, 0x100) + b"\x01",      # BRS, not FD
                         HEADER.pack(MAGIC, 0, 1, 0x800) + b"\x01",        # standard ID > 0x7FF
                         HEADER.pack(MAGIC, 1, 1, 0x20000000) + b"\x01"):  # extended > 29 bits
                s.sendto(junk, to)
            s.sendto(HEADER.pack(MAGIC, 0, 1, 0x7FF) + b"\x01", to)
        msg = listener.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x7FF
        assert listener.garbage == 5 and listener.kernel_drops == 0
    finally:
        listener.shutdown()


@pytest.mark.rig
def test_hil_udp_counts_what_the_kernel_dropped_on_a_full_socket():
    """A listener with a small buffer that nobody reads while 5000 frames come: the kernel
    drops most, and SO_RXQ_OVFL says how many, which with those read adds up to those sent."""
    port = 42100 + os.getpid() % 10000
    from suspension_hil.can.lean import LeanUdpBus
    listener = LeanUdpBus(LOOPBACK_GROUP, port=port, receive_buffer_bytes=4096)
    sender = _lean("tool", port=port)
    try:
        for k in range(5000):
            sender.send(can.Message(arbitration_id=0x100, data=k.to_bytes(2, "big"),
                                    is_extended_id=False))
        time.sleep(0.2)
        got = len(listener.drain())
        # the kernel tells the count with the next datagram it queues
        sender.send(can.Message(arbitration_id=0x101, data=b"\x00", is_extended_id=False))
        time.sleep(0.2)
        got += len(listener.drain())
        assert listener.kernel_drops > 0 and got + listener.kernel_drops == 5001, (
            got, listener.kernel_drops)
    finally:
        sender.shutdown()
        listener.shutdown()
