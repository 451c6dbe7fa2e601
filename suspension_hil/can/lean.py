"""`hil_udp`: a lean python-can interface for hosts without vcan0.

Registered through python-can's plugin entry point (`can.interface`), so `python -m can.logger
-i hil_udp -c GROUP`, `python -m can.viewer` and `cantools monitor` join a rig by name.

- **Interface-local only.** Every group is an IPv6 multicast group of scope 1 (ff11::/16),
  sent with hop limit 0: the kernel loops it back and never puts it on a wire.
- **One group per sender.** `channel` is a base group; the plant sends on base+1, the controller
  on base+2, anyone else (a tool, an injector) on base+3. A bus joins every group but its own
  sender's, so no node hears itself (nothing to filter), while a listener (`sender` unset)
  joins all and hears everyone. Each group has its own socket bound to that group, never to the
  wildcard, so a unicast datagram to the port reaches nobody.
- **A fixed binary frame**, no msgpack: magic 0xC4, flags (bit 0 extended ID, bit 1 remote,
  bit 2 error frame, bit 3 CAN FD, bit 4 bit-rate switch, bit 5 error state indicator), the
  data length in bytes (a classic frame's DLC; a CAN FD frame's 0-8, 12, 16, 20, 24, 32, 48 or
  64), 32-bit ID, then the data bytes. Anything else that arrives (unknown
  flag bits, an ID beyond its format, a length that is not the DLC's) is counted in `garbage`
  and dropped, never raised; so is a datagram from an address that is not this host's own
  (`foreign`), which hop limit 0 should make impossible anyway. `send` refuses, with python-can's
  `CanOperationError`, what this format or classic CAN cannot carry; the constructor refuses
  bad options with `CanInitializationError`.
- **Kernel receive timestamps** (SO_TIMESTAMPNS) as `Message.timestamp` where the kernel gives
  them, else the wall clock at receive; and the kernel's count of datagrams it dropped because a
  socket's buffer was full (SO_RXQ_OVFL) as `kernel_drops`. `receive_buffer_bytes` asks for a
  larger buffer (the CAN log's bus does).
"""
from __future__ import annotations

import ipaddress
import select
import socket
import struct
import time
from collections import deque
from operator import attrgetter
from pathlib import Path
from typing import Any

import can

INTERFACE = "hil_udp"
SENDERS = {"plant": 1, "controller": 2, "tool": 3}     # slot added to the base group
HEADER = struct.Struct("<BBBI")                          # magic, flags, dlc, arbitration id
MAGIC = 0xC4
EXTENDED, REMOTE, ERROR, FD, BRS, ESI = 1, 2, 4, 8, 16, 32
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_TIMESPEC = struct.Struct("@qq")
_DROPS = struct.Struct("@I")
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_DROPS.size)
KNOWN_FLAGS = EXTENDED | REMOTE | ERROR | FD | BRS | ESI
MAX_ID = {False: 0x7FF, True: 0x1FFFFFFF}
_IFF_UP, _IFF_MULTICAST = 0x1, 0x1000


def group_of(base: str, sender: str) -> str:
    """The group `sender` sends on, for a base group."""
    return str(ipaddress.IPv6Address(int(ipaddress.IPv6Address(base)) + SENDERS[sender]))


def local_addresses() -> frozenset[str]:
    """This host's own IPv6 addresses (the kernel's /proc/net/if_inet6), compressed."""
    out = {"::1"}
    try:
        for line in Path("/proc/net/if_inet6").read_text().splitlines():
            out.add(str(ipaddress.IPv6Address(int(line.split()[0], 16))))
    except (OSError, ValueError, IndexError):
        pass
    return frozenset(out)


def _usable(ifname: str) -> bool:
    try:
        flags = int(Path(f"/sys/class/net/{ifname}/flags").read_text(), 16)
    except (OSError, ValueError):
        return False
    return bool(flags & _IFF_UP and flags & _IFF_MULTICAST)


def multicast_interface(name: str | None = None) -> int:
    """Index of the interface the groups live on: `name` (which must exist, be up and carry
    multicast), else the first that is up and multicast-capable (the kernel's loopback device
    is neither, and hop limit 0 keeps every datagram on the host whichever one it is)."""
    if name:
        try:
            index = socket.if_nametoindex(name)
        except (OSError, ValueError):
            raise can.CanInitializationError(
                f"hil_udp: interface_name {name!r}: no such network interface") from None
        if not _usable(name):
            raise can.CanInitializationError(
                f"hil_udp: interface_name {name!r} is not up or carries no multicast (the "
                f"loopback device carries none); leave it unset for the first that does")
        return index
    for index, ifname in socket.if_nameindex():
        if _usable(ifname):
            return index
    raise can.CanInitializationError("hil_udp: no multicast-capable network interface is up")


def _scope_interface(channel: str, interface_name: str | None) -> str | None:
    """The interface a channel's scope names (`ff11::1%eth0`), agreeing with `interface_name`."""
    if "%" not in channel:
        return interface_name
    scope = channel.split("%", 1)[1]
    if scope.isdigit():
        try:
            scope = socket.if_indextoname(int(scope))
        except OSError:
            raise can.CanInitializationError(
                f"hil_udp: channel {channel!r}: no interface has index {scope}") from None
    if interface_name is not None and interface_name != scope:
        raise can.CanInitializationError(
            f"hil_udp: channel {channel!r} names interface {scope!r}, interface_name "
            f"{interface_name!r}: give one")
    return scope


_stamp = attrgetter("timestamp")


class LeanUdpBus(can.BusABC):
    """python-can bus over interface-local IPv6 multicast, one group per sender."""

    def __init__(self, channel: str, port: int = 43113, sender: str | None = None,
                 interface_name: str | None = None, receive_own_messages: bool = False,
                 receive_buffer_bytes: int | None = None, **kwargs: Any) -> None:
        try:
            base = ipaddress.IPv6Address(str(channel))
        except ValueError:
            raise can.CanInitializationError(
                f"hil_udp: channel {channel!r} is not an IPv6 address (an interface-local "
                f"group, ff11::...)") from None
        if not (base.is_multicast and (base.packed[1] & 0x0F) == 1):
            raise can.CanInitializationError(
                f"hil_udp: channel {channel!r} is not an interface-local IPv6 group (ff11::)")
        if sender is not None and sender not in SENDERS:
            raise can.CanInitializationError(
                f"hil_udp: sender {sender!r} unknown; one of {', '.join(SENDERS)}")
        try:
            port = int(port)
        except (TypeError, ValueError):
            raise can.CanInitializationError(f"hil_udp: port {port!r} is not a number") from None
        if not 0 < port < 65536:
            raise can.CanInitializationError(f"hil_udp: port {port} is not a UDP port (1-65535)")
        interface_name = _scope_interface(str(channel), interface_name)
        channel = str(base).split("%")[0]
        self.channel = channel
        self.port = port
        self.sender = sender
        self._rcvbuf = receive_buffer_bytes
        self._index = multicast_interface(interface_name)
        self._tx_group = (group_of(channel, sender or "tool"), self.port, 0, self._index)
        joined = [s for s in SENDERS if s != sender or receive_own_messages]
        self._rx = [self._join(group_of(channel, s)) for s in joined]
        self._tx = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        self._tx.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
        self._tx.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, self._index)
        self._ready: deque[can.Message] = deque()
        self._local = local_addresses()
        self.garbage = 0              # datagrams that were not a frame of this format
        self.foreign = 0              # datagrams from an address not of this host
        self._dropped = [0] * len(self._rx)   # per socket: the kernel's SO_RXQ_OVFL count
        self.channel_info = f"hil_udp {channel} port {self.port} ({sender or 'listener'})"
        super().__init__(channel=channel, **kwargs)

    def _join(self, group: str) -> socket.socket:
        sock = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        for option in (SO_TIMESTAMPNS, SO_RXQ_OVFL):
            try:
                sock.setsockopt(socket.SOL_SOCKET, option, 1)
            except OSError:
                pass                  # then the wall clock at receive, or no drop count
        if self._rcvbuf:
            try:                      # root may go past net.core.rmem_max
                sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, self._rcvbuf)
            except OSError:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._rcvbuf)
        sock.bind((group, self.port, 0, self._index))
        sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP,
                        socket.inet_pton(socket.AF_INET6, group) + struct.pack("@I", self._index))
        sock.setblocking(False)
        return sock

    # python-can Bus interface -----------------------------------------------------------
    @property
    def kernel_drops(self) -> int:
        """Datagrams the kernel dropped for want of room in this bus's sockets (SO_RXQ_OVFL)."""
        return sum(self._dropped)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd and (msg.is_remote_frame or len(msg.data) not in FD_LENGTHS):
            raise can.CanOperationError(f"hil_udp: a CAN FD frame carries 0-8, 12, 16, 20, 24, "
                                        f"32, 48 or 64 data bytes and no remote request, not "
                                        f"{len(msg.data)}")
        if not msg.is_fd and msg.dlc > 8:
            raise can.CanOperationError("hil_udp: a classic CAN frame carries at most 8 bytes "
                                        "(send more as CAN FD)")
        if not 0 <= msg.arbitration_id <= MAX_ID[bool(msg.is_extended_id)]:
            raise can.CanOperationError(
                f"hil_udp: ID 0x{msg.arbitration_id:X} is beyond a "
                f"{'29' if msg.is_extended_id else '11'}-bit "
                f"{'extended' if msg.is_extended_id else 'standard'} ID")
        if not msg.is_remote_frame and len(msg.data) != msg.dlc:
            raise can.CanOperationError(
                f"hil_udp: DLC {msg.dlc} but {len(msg.data)} data bytes")
        flags = ((EXTENDED if msg.is_extended_id else 0) | (REMOTE if msg.is_remote_frame else 0)
                 | (ERROR if msg.is_error_frame else 0) | (FD if msg.is_fd else 0)
                 | (BRS if msg.bitrate_switch else 0) | (ESI if msg.error_state_indicator else 0))
        data = b"" if msg.is_remote_frame else bytes(msg.data)
        try:
            self._tx.sendto(HEADER.pack(MAGIC, flags, msg.dlc, msg.arbitration_id) + data,
                            self._tx_group)
        except OSError as err:
            raise can.CanOperationError(f"hil_udp send failed: {err}") from err

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame within `timeout` s (None: wait for ever, 0: only what is there).

        BusABC.recv's loop is taken over here: one select and one recvmsg per frame, since in a
        1 kHz loop every call counts; frames a filter rejects are skipped as python-can would."""
        deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            if self._ready:
                msg = self._ready.popleft()
            else:
                wait = None if deadline is None else max(deadline - time.perf_counter(), 0.0)
                readable, _, _ = select.select(self._rx, [], [], wait)
                if not readable:
                    return None
                for sock in readable:
                    self._read(sock, self._rx.index(sock))
                if not self._ready:
                    continue               # garbage only: wait on
                msg = self._ready.popleft()
            if self._filters is None or self._matches_filters(msg):
                return msg

    def drain(self) -> list[can.Message]:
        """Every frame already waiting, at once (a logger's batch): no select per frame. The
        loop is `_read` written out: calling it per datagram cost the CAN log ~2 µs a frame."""
        frame, append, local = self._frame, self._ready.append, self._local
        for i, sock in enumerate(self._rx):
            recvmsg = sock.recvmsg
            while True:
                try:
                    datagram, ancillary, _, source = recvmsg(80, _ANCILLARY)
                except (BlockingIOError, InterruptedError):
                    break
                if source[0].split("%")[0] not in local:
                    self.foreign += 1
                    continue
                msg = frame(datagram, ancillary, i)
                if msg is None:
                    self.garbage += 1
                else:
                    append(msg)
        out = list(self._ready)
        self._ready.clear()
        if len(self._rx) > 1:       # socket by socket above: merged in time, as candump logs are
            out.sort(key=_stamp)
        return out if self._filters is None else [m for m in out if self._matches_filters(m)]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True

    def _read(self, sock: socket.socket, i: int) -> None:
        """One datagram from a readable socket into the ready queue (or the garbage count)."""
        try:
            datagram, ancillary, _, source = sock.recvmsg(80, _ANCILLARY)
        except (BlockingIOError, InterruptedError):
            return
        if source[0].split("%")[0] not in self._local:
            self.foreign += 1
            return
        msg = self._frame(datagram, ancillary, i)
        if msg is None:
            self.garbage += 1
        else:
            self._ready.append(msg)

    def _frame(self, datagram: bytes, ancillary: Any, i: int) -> can.Message | None:
        stamp = None
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                sec, nsec = _TIMESPEC.unpack(data)
                stamp = sec + nsec * 1e-9
            elif level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL:
                self._dropped[i] = _DROPS.unpack(data)[0]     # the socket's running count
        if len(datagram) < HEADER.size:
            return None
        magic, flags, dlc, arbitration_id = HEADER.unpack_from(datagram)
        remote, fd = bool(flags & REMOTE), bool(flags & FD)
        if magic != MAGIC or flags & ~KNOWN_FLAGS \
                or (dlc not in FD_LENGTHS or remote if fd else dlc > 8 or flags & (BRS | ESI)) \
                or len(datagram) != HEADER.size + (0 if remote else dlc) \
                or arbitration_id > MAX_ID[bool(flags & EXTENDED)]:
            return None
        return can.Message(timestamp=time.time() if stamp is None else stamp,
                           arbitration_id=arbitration_id, is_extended_id=bool(flags & EXTENDED),
                           is_remote_frame=remote, is_error_frame=bool(flags & ERROR), dlc=dlc,
                           data=datagram[HEADER.size:], channel=self.channel, is_fd=fd,
                           bitrate_switch=bool(flags & BRS),
                           error_state_indicator=bool(flags & ESI))

    def fileno(self) -> int:
        if len(self._rx) != 1:
            raise NotImplementedError("hil_udp listens on one socket per sender")
        return self._rx[0].fileno()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        for sock in (*self._rx, self._tx):
            sock.close()
