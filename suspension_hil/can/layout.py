"""A message's bit layout, worked out once from cantools' own signal objects, and packed with
integer shifts: the codec's fast path.

cantools stays the only reader of the DBC: `Layout.of(message)` takes each signal's start bit,
length, signedness and conversion from the cantools `Message`, and returns None for what the
fast path does not cover (big-endian or float signals, multiplexing, conversions other than
cantools' identity and linear ones and value tables); the codec then uses cantools itself. A
signal with a value table (`VAL_`: modes, laws, flags) travels as its number, as
`decode_choices=False` gives it; the names are for tools that print frames. The arithmetic is
cantools' own (`round((v - offset) / scale)` to encode, `raw * scale + offset` to decode), so
the bytes and values are the same; tests/test_codec.py proves it with Hypothesis over every
signal's range, and with a changed DBC.
"""
from __future__ import annotations

from typing import Any, Mapping

from cantools.database.conversion import (IdentityConversion, LinearConversion,
                                          NamedSignalConversion)


class Layout:
    """Per signal: name, start bit, mask, sign bit (0 if unsigned), scale, offset, identity."""

    def __init__(self, length: int, fields: list[tuple[Any, ...]]) -> None:
        self.length = length
        self.fields = fields
        self.names = tuple(f[0] for f in fields)

    @classmethod
    def of(cls, message: Any) -> "Layout | None":
        if message.is_multiplexed():
            return None
        fields = []
        for s in message.signals:
            conv = s.conversion
            if s.byte_order != "little_endian" or s.is_float or conv.is_float:
                return None
            if type(conv) is IdentityConversion:
                identity = True
            elif type(conv) is LinearConversion:
                identity = False
            elif type(conv) is NamedSignalConversion:     # a value table (VAL_): the raw
                identity = conv.scale == 1 and conv.offset == 0   # numbers, names for tools
            else:
                return None
            fields.append((s.name, s.start, (1 << s.length) - 1,
                           (1 << (s.length - 1)) if s.is_signed else 0,
                           conv.scale, conv.offset, identity))
        return cls(message.length, fields)

    def encode(self, values: Mapping[str, float]) -> bytearray:
        """Payload from physical values (every signal given, already within its range)."""
        word = 0
        for name, start, mask, _sign, scale, offset, identity in self.fields:
            v = values[name]
            raw = round(v) if identity else round((v - offset) / scale)
            word |= (raw & mask) << start
        return bytearray(word.to_bytes(self.length, "little"))

    def decode(self, data: bytes) -> dict[str, float]:
        """Physical values of a payload of the right length."""
        word = int.from_bytes(data, "little")
        out = {}
        for name, start, mask, sign, scale, offset, identity in self.fields:
            raw = (word >> start) & mask
            if raw & sign:
                raw -= sign << 1
            out[name] = raw if identity else raw * scale + offset
        return out
