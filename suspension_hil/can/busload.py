"""Bus load of cyclic frames at a nominal bitrate, counting worst-case stuff bits.

A classic CAN data frame has g control bits exposed to stuffing (34 with an 11-bit ID, 54 with
a 29-bit one: SOF, arbitration, control and the 15-bit CRC) plus 8 per data byte, then 13 that
are not stuffed (CRC delimiter, ACK slot and delimiter, 7 EOF, 3 intermission). At worst one
stuff bit follows every 4 bits after the first 5, so the frame is
g + 8n + 13 + floor((g + 8n - 1) / 4) bits: 135 for 8 bytes with a standard ID (Davis et al.,
"Controller Area Network (CAN) schedulability analysis", 2007, eq. 3; what can-utils'
`canbusload -e` counts). vcan has no bitrate; the load is what a real bus would carry.

A CAN FD frame (SecOC's secured PDUs) has two phases. At the nominal bitrate: the arbitration
field (SOF, 11-bit ID, RRS, IDE, FDF, res, BRS: 17 bits; 36 with a 29-bit ID) with its worst-case
stuff bits, and the tail (CRC delimiter, ACK slot and delimiter, 7 EOF, 3 intermission: 13).
At the data bitrate when the bit rate switches (BRS), else at the nominal one: ESI, DLC, the
data, the rest of the dynamic stuff bits, the 4-bit stuff count and the CRC (17 bits up to 16
data bytes, 21 beyond) with their fixed stuff bits, one per 4 bits (ISO 11898-1:2015). The load
is the share of time the frames occupy the bus.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

DEFAULT_BITRATE = 500_000
DEFAULT_DATA_BITRATE = 2_000_000   # CAN FD's data phase, as the usual 500k/2M buses run it
_UNSTUFFED_TAIL = 13
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case length in bits of a classic CAN data frame with `dlc` bytes."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"dlc = {dlc!r}: classic CAN carries 0..8 bytes")
    stuffed = (54 if extended else 34) + 8 * dlc
    return stuffed + _UNSTUFFED_TAIL + (stuffed - 1) // 4


def fd_frame_bits(length: int, extended: bool = False) -> tuple[int, int]:
    """Worst-case (nominal-phase, data-phase) bits of a CAN FD data frame of `length` bytes."""
    if length not in FD_LENGTHS:
        raise ValueError(f"length = {length!r}: a CAN FD frame carries one of {FD_LENGTHS}")
    arbitration = 36 if extended else 17
    arbitration_stuff = (arbitration - 1) // 4
    dynamic = arbitration + 5 + 8 * length                  # SOF to the last data bit
    crc = 17 if length <= 16 else 21
    fixed_stuff = -(-(4 + crc) // 4)
    data = 5 + 8 * length + ((dynamic - 1) // 4 - arbitration_stuff) + 4 + crc + fixed_stuff
    return arbitration + arbitration_stuff + _UNSTUFFED_TAIL, data


@dataclass(frozen=True)
class CyclicFrame:
    name: str
    dlc: int                       # data bytes
    rate_hz: float
    extended: bool = False
    fd: bool = False               # a CAN FD frame (its data phase at the data bitrate)


def frame_time_s(f: CyclicFrame, bitrate: int, data_bitrate: int | None) -> float:
    """How long `f` holds the bus: a classic frame at `bitrate`; an FD one's data phase at
    `data_bitrate` (None: no bit-rate switch, all of it at `bitrate`)."""
    if not f.fd:
        return frame_bits(f.dlc, f.extended) / bitrate
    nominal, data = fd_frame_bits(f.dlc, f.extended)
    return nominal / bitrate + data / (data_bitrate or bitrate)


def bus_load(frames: list[CyclicFrame], bitrate: int = DEFAULT_BITRATE,
             data_bitrate: int | None = DEFAULT_DATA_BITRATE) -> dict[str, Any]:
    """Time on the bus per frame and its share per frame and in total (1.0 = saturated), at a
    nominal `bitrate` (and CAN FD frames' data phase at `data_bitrate`)."""
    if bitrate <= 0 or (data_bitrate is not None and data_bitrate <= 0):
        raise ValueError(f"bitrate = {bitrate!r}, data_bitrate = {data_bitrate!r}: must be > 0")
    per = {}
    for f in frames:
        seconds = frame_time_s(f, bitrate, data_bitrate)
        bits = frame_bits(f.dlc, f.extended) if not f.fd else sum(fd_frame_bits(f.dlc,
                                                                               f.extended))
        per[f.name] = {"bits": bits, "rate_hz": f.rate_hz, "bit_s": bits * f.rate_hz,
                       "fd": f.fd, "us": seconds * 1e6, "load": seconds * f.rate_hz}
    return {"bitrate": bitrate, "data_bitrate": data_bitrate if any(f.fd for f in frames)
            else None, "frames": per, "bit_s": sum(p["bit_s"] for p in per.values()),
            "load": sum(p["load"] for p in per.values())}


def contract_frames(codec: Any, rates_hz: dict[str, float] | None = None,
                    secured: bool = False) -> list[CyclicFrame]:
    """The cyclic frames of a codec's DBC at their GenMsgCycleTime, or at `rates_hz[name]`;
    `secured`: as SecOC's 16-byte CAN FD secured PDUs (can.secoc)."""
    from suspension_hil.can.secoc import SECURED_BYTES
    rates_hz = rates_hz or {}
    out = []
    for m in codec.db.messages:
        rate = rates_hz.get(m.name, 1000.0 / m.cycle_time if m.cycle_time else 0.0)
        if rate > 0:
            out.append(CyclicFrame(m.name, SECURED_BYTES if secured else m.length, rate,
                                   m.is_extended_frame, fd=secured))
    return out
