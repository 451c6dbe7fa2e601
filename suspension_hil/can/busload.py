"""Bus load of cyclic frames at a nominal bitrate, counting worst-case stuff bits.

A classic CAN data frame has g control bits exposed to stuffing (34 with an 11-bit ID, 54 with
a 29-bit one: SOF, arbitration, control and the 15-bit CRC) plus 8 per data byte, then 13 that
are not stuffed (CRC delimiter, ACK slot and delimiter, 7 EOF, 3 intermission). At worst one
stuff bit follows every 4 bits after the first 5, so the frame is
g + 8n + 13 + floor((g + 8n - 1) / 4) bits: 135 for 8 bytes with a standard ID (Davis et al.,
"Controller Area Network (CAN) schedulability analysis", 2007, eq. 3; what can-utils'
`canbusload -e` counts). vcan has no bitrate; the load is what a real bus would carry.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

DEFAULT_BITRATE = 500_000
_UNSTUFFED_TAIL = 13


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case length in bits of a classic CAN data frame with `dlc` bytes."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"dlc = {dlc!r}: classic CAN carries 0..8 bytes")
    stuffed = (54 if extended else 34) + 8 * dlc
    return stuffed + _UNSTUFFED_TAIL + (stuffed - 1) // 4


@dataclass(frozen=True)
class CyclicFrame:
    name: str
    dlc: int
    rate_hz: float
    extended: bool = False


def bus_load(frames: list[CyclicFrame], bitrate: int = DEFAULT_BITRATE) -> dict[str, Any]:
    """Bits per second and share of `bitrate` per frame and in total (1.0 = saturated)."""
    if bitrate <= 0:
        raise ValueError(f"bitrate = {bitrate!r}: must be > 0")
    per = {}
    for f in frames:
        bits = frame_bits(f.dlc, f.extended)
        per[f.name] = {"bits": bits, "rate_hz": f.rate_hz, "bit_s": bits * f.rate_hz,
                       "load": bits * f.rate_hz / bitrate}
    total = sum(p["bit_s"] for p in per.values())
    return {"bitrate": bitrate, "frames": per, "bit_s": total, "load": total / bitrate}


def contract_frames(codec: Any, rates_hz: dict[str, float] | None = None) -> list[CyclicFrame]:
    """The cyclic frames of a codec's DBC at their GenMsgCycleTime, or at `rates_hz[name]`."""
    rates_hz = rates_hz or {}
    out = []
    for m in codec.db.messages:
        rate = rates_hz.get(m.name, 1000.0 / m.cycle_time if m.cycle_time else 0.0)
        if rate > 0:
            out.append(CyclicFrame(m.name, m.length, rate, m.is_extended_frame))
    return out
