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
from suspension_hil.can.secoc import AUTHENTIC_BYTES, SECURED_BYTES, SecOC


class DecodeStatus(StrEnum):
    """What decoding a payload found; the values name the receive counters."""
    OK = "ok"
    UNKNOWN_ID = "unknown_id"
    BAD_LENGTH = "bad_length"
    BAD_CRC = "bad_crc"
    BAD_MAC = "bad_mac"            # the CRC checks, the authentication does not (can.secoc)
    NOT_FRESH = "not_fresh"        # authentic, but its freshness is spent (a replay)
    OTHER_RIG = "other_rig"        # authentic, of a later trip than this run's (another rig)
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
    data: bytes = b""               # the payload (the authentic PDU), on a frame that decoded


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


class Codec:
    def __init__(self, db: Any, protected: set[str] | None = None,
                 observer: bool = False) -> None:
        """`protected`: the messages with E2E profile 1 (a mapping's); None: by the names of
        their CRC and counter signals, as in the project's contract. `observer`: a tool that
        reads a secured rig's frames without the key (the launcher, reports, replay) decodes
        their authentic part unverified; a node never does."""
        self.db = db
        self.observer = observer
        self._by_name = {m.name: _Message(m, None if protected is None else m.name in protected)
                         for m in db.messages}
        # keyed by (ID, extended): a standard and an extended ID of one number are two IDs
        self._by_id = {(m.msg.frame_id, m.msg.is_extended_frame): m
                       for m in self._by_name.values()}
        self.secoc: SecOC | None = None          # with a key: every frame secured (can.secoc)

    @classmethod
    def from_file(cls, path: str | Path, protected: set[str] | None = None,
                  observer: bool = False) -> "Codec":
        """Load a DBC with cantools' strict checks (overlapping signals, ranges)."""
        return cls(cantools.database.load_file(str(path), strict=True), protected, observer)

    def secure(self, secoc: SecOC) -> "Codec":
        """From now on every frame is sent and received as a secured PDU (can.secoc); the
        contract's frames are 8 bytes, so each fits SecOC's 16."""
        for m in self._by_name.values():
            if m.msg.length != AUTHENTIC_BYTES:
                raise ValueError(f"{m.msg.name}: {m.msg.length} bytes; SecOC here secures "
                                 f"{AUTHENTIC_BYTES}-byte frames")
        self.secoc = secoc
        return self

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
            e2e.protect(data, m.msg.frame_id, counter)
            m.counter = (counter + 1) % e2e.COUNTER_MODULO
        if self.secoc is not None:
            return Encoded(m.msg.frame_id, self.secoc.secure(m.msg.frame_id, data), clamped,
                           counter)
        return Encoded(m.msg.frame_id, bytes(data), clamped, counter)

    def _authentic(self, m: _Message, data: bytes) -> tuple[bytes, DecodeStatus | None]:
        """The contract's frame inside what came, and what is wrong with it, if anything: a
        secured PDU's MAC and freshness (a node with a key), or its length."""
        if self.secoc is not None:
            if len(data) != SECURED_BYTES:
                return data, (DecodeStatus.BAD_MAC if len(data) == m.msg.length
                              else DecodeStatus.BAD_LENGTH)     # an unsecured frame: no MAC
            if not m.protected or e2e.check(data[:AUTHENTIC_BYTES], m.msg.frame_id):
                status = self.secoc.verify(m.msg.frame_id, data)
                if status != "ok":
                    return data[:AUTHENTIC_BYTES], DecodeStatus(status)
            return data[:AUTHENTIC_BYTES], None
        if self.observer and len(data) == SECURED_BYTES and m.msg.length == AUTHENTIC_BYTES:
            return data[:AUTHENTIC_BYTES], None
        return data, None if len(data) == m.msg.length else DecodeStatus.BAD_LENGTH

    def checked_counter(self, frame_id: int, data: bytes, extended: bool = False) -> int | None:
        """The E2E counter of a protected frame whose length and CRC are right, else None (a
        cheap look for whoever needs only the sequence, not the values)."""
        m = self._by_id.get((frame_id, extended))
        if m is None or not m.protected or self.secoc is not None:
            return None                  # a node's codec judges its frames whole, in decode
        data, wrong = self._authentic(m, data)
        if wrong is not None or not e2e.check(data, frame_id):
            return None
        return e2e.counter_of(data)

    def decode(self, frame_id: int, data: bytes, extended: bool = False) -> Decoded:
        """Physical values of a received payload, or a status naming what was wrong. An
        extended ID is another ID than the standard one of the same number."""
        m = self._by_id.get((frame_id, extended))
        if m is None:
            return Decoded(DecodeStatus.UNKNOWN_ID, frame_id)
        data, wrong = self._authentic(m, data)
        if wrong is DecodeStatus.BAD_LENGTH:
            return Decoded(wrong, frame_id, m.msg.name)
        counter = None
        if m.protected:
            counter = e2e.counter_of(data)
            if not e2e.check(data, frame_id):
                return Decoded(DecodeStatus.BAD_CRC, frame_id, m.msg.name, counter=counter)
        if wrong is not None:
            return Decoded(wrong, frame_id, m.msg.name, counter=counter)
        if m.layout is not None:
            return Decoded(DecodeStatus.OK, frame_id, m.msg.name, m.layout.decode(data), counter,
                           data)
        try:
            values = m.msg.decode(data, decode_choices=False, scaling=True)
        except (DecodeError, ValueError):    # what cantools and bitstruct raise on a payload
            return Decoded(DecodeStatus.UNDECODABLE, frame_id, m.msg.name, counter=counter)
        return Decoded(DecodeStatus.OK, frame_id, m.msg.name, values, counter, data)
