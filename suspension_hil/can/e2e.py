"""End-to-end protection of a CAN payload: CRC8 SAE J1850 and a 4-bit counter.

AUTOSAR E2E profile 1 as the `autosar-e2e` package implements it: byte 0 is the CRC over the
data ID (both bytes) and the rest of the payload, the low nibble of byte 1 is the counter, which
runs 0..14 (15 is reserved). The data ID is the frame ID, so a frame copied onto another ID fails
its check (masquerading).
"""
from __future__ import annotations

from e2e import p01

# Keyword arguments cost 0.15 µs a call here, so the calls rely on the package's default data
# ID mode, DATAID_BOTH (tests/test_codec.py checks that default against the explicit mode).

COUNTER_MODULO = 15  # profile 1 counters run 0..14


def protect(data: bytearray, data_id: int, counter: int) -> bytearray:
    """Write `counter` into byte 1's low nibble and the CRC into byte 0, in place."""
    data[1] = (data[1] & 0xF0) | (counter % COUNTER_MODULO)
    p01.e2e_p01_protect(data, data_id, increment_counter=False)  # default mode: DATAID_BOTH
    return data


def check(data: bytes, data_id: int) -> bool:
    """True if the CRC of `data` is right for `data_id`."""
    return p01.e2e_p01_check(bytearray(data), data_id)   # default mode: DATAID_BOTH


def counter_of(data: bytes | bytearray) -> int:
    return data[1] & 0x0F


def counter_gap(previous: int, current: int) -> int:
    """Frames between two counters: 1 is the next one, 0 a repeat, >1 means some were lost."""
    return (current - previous) % COUNTER_MODULO
