"""An authenticated profile, AUTOSAR SecOC style, for the frames that have room: ForceCommand.

E2E (CRC and counter) catches what the wire breaks, not what a sender forges: anyone on the bus
can compute a CRC. With `[link] secoc_key_file`, both nodes share a key and every ForceCommand
carries a 16-bit truncated MAC in bytes 6-7 (`CmdMAC`): HMAC-SHA256 (the standard library's;
SecOC's usual profile is AES-CMAC) over the frame ID, a 32-bit freshness value and bytes 1-5
(counter, echo, force, mode, flags, law). The freshness value is the sender's count of frames
of that ID; only its low part travels, as the E2E counter (mod 15), and the receiver rebuilds
it as the smallest value after the last one it accepted that fits the counter, up to 4 counter
wraps (60 frames) ahead. A frame whose MAC fits no such value is `bad_mac`: a forged frame (one
in 65 536 passes by chance) and a replayed one (its freshness is spent) never act. SensorFrame
and the status frames have no free bytes: they keep E2E only (the README says so).

The key file holds the key as hex (at least 16 bytes) and must be its owner's alone (mode 600
or stricter); the run folder records the file's name, never the key.
"""
from __future__ import annotations

import hashlib
import hmac
import struct

from suspension_hil.config import ConfigError, regular_file

AUTHENTICATED = {"ForceCommand": (6, 2)}    # message -> (first byte, bytes) of its MAC
MAC_FROM, MAC_TO = 1, 6                    # the bytes the MAC covers besides ID and freshness
WRAPS = 4                                  # how far ahead a receiver looks for the freshness
COUNTER_MODULO = 15


def load_key(path: str | None) -> bytes | None:
    """The key of a key file: a regular file only its owner may read or write (as ssh asks of
    a private key), holding at least 16 bytes as hex. Anything else is a ConfigError naming
    the file, never the key."""
    if path is None:
        return None
    try:
        file = regular_file(path, "link.secoc_key_file")
        mode = file.stat().st_mode & 0o777
        if mode & 0o077:
            raise ConfigError("link.secoc_key_file", path,
                              f"mode {mode:04o}: others may read it; a key file must be its "
                              f"owner's alone (chmod 600 {path})")
        text = file.read_text().strip()
        key = bytes.fromhex(text)
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ConfigError("link.secoc_key_file", path, f"not a readable hex key ({err})") from None
    if len(key) < 16:
        raise ConfigError("link.secoc_key_file", path, f"{len(key)} bytes: a key needs 16 or more")
    return key


class Authenticator:
    """One node's side: MACs for what it sends, freshness and checks for what it receives."""

    def __init__(self, key: bytes):
        self.key = key
        self._sent: dict[int, int] = {}         # frame ID -> freshness of the next frame
        self._accepted: dict[int, int] = {}     # frame ID -> freshness last accepted

    def _mac(self, frame_id: int, freshness: int, data: bytes | bytearray) -> bytes:
        msg = struct.pack(">HI", frame_id, freshness & 0xFFFFFFFF) + bytes(data[MAC_FROM:MAC_TO])
        return hmac.new(self.key, msg, hashlib.sha256).digest()

    def sign(self, frame_id: int, data: bytearray, where: tuple[int, int]) -> None:
        """Write the MAC of the next frame of `frame_id` into `data` (its counter already in)."""
        freshness = self._sent.get(frame_id, 0)
        self._sent[frame_id] = freshness + 1
        first, size = where
        data[first:first + size] = self._mac(frame_id, freshness, data)[:size]

    def verify(self, frame_id: int, data: bytes, counter: int, where: tuple[int, int]) -> bool:
        """True if the MAC fits a fresh freshness value; that value is then spent."""
        last = self._accepted.get(frame_id, -1)
        first, size = where
        mac = data[first:first + size]
        candidate = last + 1 + (counter - (last + 1)) % COUNTER_MODULO
        for _ in range(WRAPS):
            if hmac.compare_digest(self._mac(frame_id, candidate, data)[:size], mac):
                self._accepted[frame_id] = candidate
                return True
            candidate += COUNTER_MODULO
        return False
