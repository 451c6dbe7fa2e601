"""The only module that imports cantools: typed values in, CAN payloads out, and back.

A message is end-to-end protected when its DBC has a `...CRC` signal at bits 0-7 and a
`...Counter` signal at bits 8-11 (suspension_hil.can.e2e). Encoding clamps every value to its signal's DBC
range, and to what its bit field can hold where the DBC range is absent or wider, and reports
which were clamped (never wrapped); the counter of each protected message is
kept here, so a sender only gives the physical values. Decoding never raises: malformed input
comes back as a `Decoded` whose `DecodeStatus` says what was wrong.
"""
from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import cantools
from cantools.database import DecodeError

from suspension_hil.can import e2e
from suspension_hil.can.layout import Layout
from suspension_hil.can.secoc import AUTHENTICATED, Authenticator


class DecodeStatus(StrEnum):
    """What decoding a payload found; the values name the receive counters."""
    OK = "ok"
    UNKNOWN_ID = "unknown_id"
    BAD_LENGTH = "bad_length"
    BAD_CRC = "bad_crc"
    BAD_MAC = "bad_mac"            # the CRC checks, the authentication does not (can.secoc)
    UNDECODABLE = "undecodable"



class Encoded(NamedTuple):
    frame_id: int
    data: bytes
    clamped: tuple[str, ...] = ()
    counter: int | None = None      # the E2E counter this frame carries (protected messages)


class Decoded(NamedTuple):
    status: DecodeStatus
    frame_id: int
    name: str = ""
    values: dict[str, Any] | None = None
    counter: int | None = None
    data: bytes = b""               # the payload, on a frame that decoded


def field_range(sig: Any) -> tuple[float, float]:
    """The physical values a signal's bit field can hold (its raw range, scaled)."""
    if sig.is_float:
        return -float("inf"), float("inf")
    lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed \
        else (0, (1 << sig.length) - 1)
    a, b = lo * sig.scale + sig.offset, hi * sig.scale + sig.offset
    return min(a, b), max(a, b)


class _Message:
    """What the codec needs of one DBC message, worked out once."""

    def __init__(self, msg: Any, protected: bool | None = None) -> None:
        self.msg = msg
        by_start = {s.start: s for s in msg.signals}
        crc, ctr = by_start.get(0), by_start.get(8)
        at_p01 = (crc is not None and crc.length == 8 and ctr is not None and ctr.length == 4)
        # our contract says so by the signals' names; a mapping (suspension_hil.mapping) says so
        self.protected: bool = bool(
            at_p01 and crc.name.endswith("CRC") and ctr.name.endswith("Counter")  # type: ignore[union-attr]
            if protected is None else protected and at_p01)
        e2e_signals = {crc.name, ctr.name} if self.protected else set()  # type: ignore[union-attr]
        self.ranges = []             # what is sent unclamped: the DBC range within the field
        for s in msg.signals:
            if s.name in e2e_signals:
                continue
            lo, hi = field_range(s)
            self.ranges.append((s.name, lo if s.minimum is None else max(s.minimum, lo),
                                hi if s.maximum is None else min(s.maximum, hi)))
        self.range_of = {name: (lo, hi) for name, lo, hi in self.ranges}
        self.template = {s.name: 0 for s in msg.signals}
        self.layout = Layout.of(msg)        # None: cantools packs this one
        self.counter = 0
        self.mac_at: tuple[int, int] | None = None   # where its MAC goes, when authenticated


class Codec:
    def __init__(self, db: Any, key: bytes | None = None,
                 protected: set[str] | None = None) -> None:
        """`protected`: the messages with E2E profile 1 (a mapping's); None: by the names of
        their CRC and counter signals, as in the project's contract."""
        self.db = db
        self._by_name = {m.name: _Message(m, None if protected is None else m.name in protected)
                         for m in db.messages}
        # keyed by (ID, extended): a standard and an extended ID of one number are two IDs
        self._by_id = {(m.msg.frame_id, m.msg.is_extended_frame): m
                       for m in self._by_name.values()}
        # with a key, the frames that have room carry a MAC (suspension_hil.can.secoc)
        self.auth = Authenticator(key) if key else None
        for name, m in self._by_name.items():
            m.mac_at = AUTHENTICATED.get(name) if self.auth and m.protected else None

    @classmethod
    def from_file(cls, path: str | Path, key: bytes | None = None,
                  protected: set[str] | None = None) -> "Codec":
        """Load a DBC with cantools' strict checks (overlapping signals, ranges)."""
        return cls(cantools.database.load_file(str(path), strict=True), key, protected)

    def extended(self, name: str) -> bool:
        return bool(self._by_name[name].msg.is_extended_frame)

    def message(self, name: str) -> Any:
        return self._by_name[name].msg

    def protected(self, name: str) -> bool:
        return self._by_name[name].protected

    def signal_range(self, message: str, signal: str) -> tuple[float, float]:
        """The DBC range of a signal: what the link carries without clamping."""
        return self._by_name[message].range_of[signal]

    def encode(self, name: str, values: Mapping[str, Any]) -> Encoded:
        """Payload of `name` from physical values; missing signals are 0, E2E applied."""
        m = self._by_name[name]
        out, clamped = dict(m.template), ()  # type: tuple[dict[str, Any], tuple[str, ...]]
        for sig, lo, hi in m.ranges:
            v = values.get(sig)
            if v is None:
                continue
            if not lo <= v <= hi:
                v = 0 if v != v else (lo if v < lo else hi)     # NaN is sent as 0, flagged
                clamped += (sig,)
            out[sig] = v
        data = (m.layout.encode(out) if m.layout is not None
                else bytearray(m.msg.encode(out, scaling=True, strict=False)))
        counter = None
        if m.protected:
            counter = m.counter
            if m.mac_at and self.auth is not None:             # mac_at: there is a key
                data[1] = (data[1] & 0xF0) | counter        # the MAC covers the counter
                self.auth.sign(m.msg.frame_id, data, m.mac_at)
            e2e.protect(data, m.msg.frame_id, counter)
            m.counter = (counter + 1) % e2e.COUNTER_MODULO
        return Encoded(m.msg.frame_id, bytes(data), clamped, counter)

    def checked_counter(self, frame_id: int, data: bytes, extended: bool = False) -> int | None:
        """The E2E counter of a protected frame whose length and CRC are right, else None (a
        cheap look for whoever needs only the sequence, not the values)."""
        m = self._by_id.get((frame_id, extended))
        if m is None or not m.protected or len(data) != m.msg.length \
                or not e2e.check(data, frame_id):
            return None
        return e2e.counter_of(data)

    def decode(self, frame_id: int, data: bytes, extended: bool = False) -> Decoded:
        """Physical values of a received payload, or a status naming what was wrong. An
        extended ID is another ID than the standard one of the same number."""
        m = self._by_id.get((frame_id, extended))
        if m is None:
            return Decoded(DecodeStatus.UNKNOWN_ID, frame_id)
        if len(data) != m.msg.length:
            return Decoded(DecodeStatus.BAD_LENGTH, frame_id, m.msg.name)
        counter = None
        if m.protected:
            counter = e2e.counter_of(data)
            if not e2e.check(data, frame_id):
                return Decoded(DecodeStatus.BAD_CRC, frame_id, m.msg.name, counter=counter)
            if m.mac_at and self.auth is not None \
                    and not self.auth.verify(frame_id, data, counter, m.mac_at):
                return Decoded(DecodeStatus.BAD_MAC, frame_id, m.msg.name, counter=counter)
        if m.layout is not None:
            return Decoded(DecodeStatus.OK, frame_id, m.msg.name, m.layout.decode(data), counter,
                           data)
        try:
            values = m.msg.decode(data, decode_choices=False, scaling=True)
        except (DecodeError, ValueError):    # what cantools and bitstruct raise on a payload
            return Decoded(DecodeStatus.UNDECODABLE, frame_id, m.msg.name, counter=counter)
        return Decoded(DecodeStatus.OK, frame_id, m.msg.name, values, counter, data)
