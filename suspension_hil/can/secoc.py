"""SecOC on every frame of the contract: AES-128-CMAC, freshness that no restart makes fresh again.

E2E (CRC and counter) catches what the wire breaks, not what a sender forges: anyone on the bus
can compute a CRC. With `[link] secoc_key_file`, every frame the contract defines (control,
preview, speed and status) is sent as an AUTOSAR-style *secured PDU* on a CAN FD frame of 16
bytes (`SECURED_BYTES`):

    bytes 0-7    the authentic PDU: the 8-byte frame of the DBC, E2E and all, unchanged
    bytes 8-9    the truncated freshness value: the low 16 bits of the sender's trip counter
    bytes 10-11  ... and the low 16 bits of its message counter
    bytes 12-15  the MAC: the first 32 bits of AES-128-CMAC(key, data ID ‖ authentic PDU ‖ FV)

The data ID is the frame ID (2 bytes, big endian; 4 for an extended one). The freshness value
FV is 64 bits: the sender's **trip counter** (high 32) and its count of frames of that message
in this trip (low 32), as AUTOSAR's freshness value manager builds one from a trip and a
message counter. Each node's trip counter lives in its **freshness store**, a small file per
node and key file that the node advances (and syncs to disk) before it sends its first frame,
so no FV of an earlier run is ever sent again. The receiver rebuilds the full value:

- **the trip** is locked on the first frame of a sender that authenticates with a trip above
  the highest it locked on before (its store keeps that floor, written before the frame is
  taken); after that, a frame with another trip is of an earlier run (`not_fresh`) or of
  another rig with the same key (`other_rig`) when its MAC verifies under that trip, else
  forged (`bad_mac`);
- **the count** is the smallest value after the last accepted one that fits the frame's low 16
  bits (65 536 frames may be lost); a frame whose MAC fits only a spent count is a replay
  (`not_fresh`).

A forged frame passes by chance once in 2^32; a replayed one never. Nothing here is allowed to
reset a trip: a freshness store that is missing or fails its own CMAC is a `ConfigError` before
any run. A new key's stores are made once, by `hil secoc init` (`init_stores`); a lost store
cannot be remade for the same key (the frames of its earlier runs would be fresh again), so
the remedy is a new key.

The key file holds one key as hex (every frame), or a TOML table `[keys]` with `default`, node
names (`PLANT`, `CONTROLLER`: every frame that node sends) and message names, the most specific
winning; keys are 16 bytes (AES-128). The file must be its owner's alone (mode 600 or
stricter); the run folder records the file's name, never a key.
"""
from __future__ import annotations

import fcntl
import json
import os
import struct
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from suspension_hil.config import ConfigError, regular_file

SECURED_BYTES = 16                  # CAN FD frame of a secured PDU
AUTHENTIC_BYTES = 8                 # the contract's frame inside it
MAC_BYTES = 4                       # 32 bits of the CMAC (SecOC asks for 24 or more)
KEY_BYTES = 16                      # AES-128
LOCK_WRAPS = 8                      # counts a first frame may be past 0, in 65 536s
TRUNCATED = 0xFFFF                  # the low 16 bits of trip and count travel
STORE_FORMAT = "suspension-hil secoc freshness 1"
NODES = ("PLANT", "CONTROLLER")
_FIELD = "link.secoc_key_file"


def _cmac(key: bytes) -> Any:
    """A CMAC context under `key`, to be copied per frame (a copy costs a third of a new one)."""
    from cryptography.hazmat.primitives import cmac
    from cryptography.hazmat.primitives.ciphers import algorithms
    return cmac.CMAC(algorithms.AES(key))


def aes_cmac(key: bytes, message: bytes) -> bytes:
    """The full 16-byte AES-CMAC (RFC 4493) of `message` under `key`."""
    ctx = _cmac(key)
    ctx.update(message)
    return bytes(ctx.finalize())


@dataclass(frozen=True)
class KeyRing:
    """The keys of a key file: per message, per sending node, or one for all."""
    path: str
    by_name: Mapping[str, bytes]        # message or node name, or "default" -> key

    def key_for(self, message: str, sender: str) -> bytes:
        for name in (message, sender, "default"):
            if name in self.by_name:
                return self.by_name[name]
        raise ConfigError(_FIELD, self.path, f"no key for {message} (sent by {sender}): give "
                                             f"{message}, {sender} or default")

    @property
    def key_id(self) -> str:
        """Names the key file's keys without telling them: the freshness stores are per key."""
        parts = [name.encode() + aes_cmac(key, b"suspension-hil key id")
                 for name, key in sorted(self.by_name.items())]
        return aes_cmac(bytes(KEY_BYTES), b"".join(parts)).hex()[:16]

    def check_contract(self, senders: Mapping[str, str]) -> None:
        """Every name is a message or node of the contract; every message has a key."""
        known = set(senders) | set(senders.values()) | {"default"}
        for name in self.by_name:
            if name not in known:
                raise ConfigError(_FIELD, self.path, f"names {name!r}, which is neither a "
                                                     f"message nor a node of the contract")
        for message, sender in senders.items():
            self.key_for(message, sender)


def _hex_key(path: str, name: str, text: str) -> bytes:
    try:
        key = bytes.fromhex(text.strip())
    except ValueError as err:
        raise ConfigError(_FIELD, path, f"{name}: not a hex key ({err})") from None
    if len(key) != KEY_BYTES:
        raise ConfigError(_FIELD, path, f"{name}: {len(key)} bytes; an AES-128 key has "
                                        f"{KEY_BYTES}")
    return key


def load_keys(path: str | None) -> KeyRing | None:
    """The keys of a key file: a regular file only its owner may read or write (as ssh asks of
    a private key). Anything else is a ConfigError naming the file, never a key."""
    if path is None:
        return None
    file = regular_file(path, _FIELD)
    mode = file.stat().st_mode & 0o777
    if mode & 0o077:
        raise ConfigError(_FIELD, path, f"mode {mode:04o}: others may read it; a key file must "
                                        f"be its owner's alone (chmod 600 {path})")
    try:
        text = file.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(_FIELD, path, f"not a readable hex key ({err})") from None
    if "[keys]" not in text:
        return KeyRing(path, {"default": _hex_key(path, "the key", text)})
    try:
        table = tomllib.loads(text).get("keys")
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(_FIELD, path, f"not a readable key table ({err})") from None
    if not isinstance(table, dict) or not table:
        raise ConfigError(_FIELD, path, "[keys] must map names to hex keys")
    return KeyRing(path, {str(name): _hex_key(path, f"keys.{name}", str(value))
                          for name, value in table.items()})


def default_store_dir() -> Path:
    """Where freshness stores live unless `[link] secoc_store_dir` says: the user's state dir."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "suspension-hil" / "secoc"


class FreshnessStore:
    """One node's trip counter and the trips it locked on per peer, for one key file; a JSON
    file that carries its own CMAC, rewritten atomically (write, fsync, rename) under a lock."""

    def __init__(self, ring: KeyRing, directory: str | Path, node: str):
        self.ring, self.node = ring, node
        self.path = Path(directory) / f"{ring.key_id}.{node}.json"
        self._mac_key = aes_cmac(ring.by_name[sorted(ring.by_name)[0]], b"freshness store")

    def _seal(self, body: dict[str, Any]) -> str:
        text = json.dumps(body, sort_keys=True)
        return json.dumps({**body, "mac": aes_cmac(self._mac_key, text.encode()).hex()},
                          sort_keys=True, indent=1) + "\n"

    def read(self) -> dict[str, Any]:
        """The store's contents, checked; a lost or corrupt store is a ConfigError."""
        where = "link.secoc_store_dir"
        if not self.path.exists():
            raise ConfigError(where, str(self.path),
                              f"no freshness store for {self.node} under this key file: lost, or "
                              f"never made. A new key's stores are made by `hil secoc init "
                              f"{self.ring.path} --store-dir {self.path.parent}`; a lost one "
                              f"cannot be remade (earlier runs' frames would be fresh again): "
                              f"make a new key")
        try:
            data: dict[str, Any] = json.loads(regular_file(self.path, where).read_text())
            mac = data.pop("mac")
        except (OSError, ValueError, AttributeError, KeyError, TypeError) as err:
            raise ConfigError(where, str(self.path), f"corrupt freshness store ({err})") from None
        body = json.dumps(data, sort_keys=True).encode()
        if aes_cmac(self._mac_key, body).hex() != mac or data.get("format") != STORE_FORMAT \
                or data.get("node") != self.node or data.get("key_id") != self.ring.key_id \
                or not isinstance(data.get("trip"), int) or not isinstance(data.get("peers"), dict):
            raise ConfigError(where, str(self.path), "corrupt freshness store: its contents "
                                                     "fail their CMAC or its format")
        return data

    def _write(self, body: dict[str, Any]) -> None:
        tmp = self.path.with_suffix(".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, self._seal(body).encode())
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, self.path)
        dir_fd = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)

    def _update(self, change: Any) -> dict[str, Any]:
        """Read, change and write back under an exclusive lock (two rigs may share a store)."""
        try:
            with open(self.path.with_suffix(".lock"), "a") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)
                body = self.read()
                change(body)
                self._write(body)
                return body
        except OSError as err:
            raise ConfigError("link.secoc_store_dir", str(self.path),
                              f"the freshness store cannot be updated ({err})") from None

    def create(self) -> None:
        if self.path.exists():
            raise ConfigError("link.secoc_store_dir", str(self.path),
                              "a freshness store exists for this key: starting it again at 0 "
                              "would make earlier runs' frames fresh")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._write({"format": STORE_FORMAT, "node": self.node, "key_id": self.ring.key_id,
                     "trip": 0, "peers": {}})

    def next_trip(self) -> tuple[int, dict[str, int]]:
        """Advance this node's trip counter (on disk before any frame); (trip, peers' floors)."""
        def bump(body: dict[str, Any]) -> None:
            body["trip"] += 1
        body = self._update(bump)
        return body["trip"], dict(body["peers"])

    def lock_peer(self, peer: str, trip: int) -> None:
        """Record that `peer`'s trip `trip` was accepted: no earlier trip of it is fresh again."""
        def raise_floor(body: dict[str, Any]) -> None:
            body["peers"][peer] = max(int(body["peers"].get(peer, 0)), trip)
        self._update(raise_floor)


def init_stores(ring: KeyRing, directory: str | Path) -> list[Path]:
    """The freshness stores of both nodes for a new key file (refused where one exists)."""
    stores = [FreshnessStore(ring, directory, node) for node in NODES]
    for store in stores:
        store.create()
    return [s.path for s in stores]


def make_key_file(path: str | Path) -> None:
    """A new random AES-128 key, written as hex to a new file only its owner may read."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.write(fd, os.urandom(KEY_BYTES).hex().encode() + b"\n")
    finally:
        os.close(fd)


class _Peer:
    """What a receiver knows of one sending node: the floor its store keeps, the trip locked."""

    def __init__(self, floor: int):
        self.floor = floor
        self.trip: int | None = None


_DATA_ID = {False: struct.Struct(">H"), True: struct.Struct(">I")}
_FV = struct.Struct(">Q")
_TRUNCATED = struct.Struct(">HH")


class SecOC:
    """One node's SecOC: it secures what it sends and verifies what it receives, keeping the
    freshness of both. `open` starts a trip; `secure` and `verify` are the per-frame work."""

    def __init__(self, ring: KeyRing, store: FreshnessStore, senders: Mapping[str, str],
                 ids: Mapping[str, tuple[int, bool]]):
        self.ring, self.store, self.node = ring, store, store.node
        ring.check_contract(senders)
        self.trip, floors = store.next_trip()
        self._peers = {n: _Peer(int(floors.get(n, 0))) for n in set(senders.values())
                       if n != self.node}
        # per frame ID: (CMAC context, data ID bytes, sending node)
        self._frames = {ids[m][0]: (_cmac(ring.key_for(m, s)),
                                    _DATA_ID[ids[m][1]].pack(ids[m][0]), s)
                        for m, s in senders.items()}
        self._sent: dict[int, int] = {}           # frame ID -> count of the next frame
        self._accepted: dict[int, int] = {}       # frame ID -> count last accepted
        self.locked: dict[str, int] = {}          # peer -> trip locked this run (for reports)
        self.store_error: str | None = None       # a lock the store could not keep

    @classmethod
    def open(cls, ring: KeyRing, store_dir: str | Path, node: str, codec_db: Any) -> "SecOC":
        senders = {m.name: m.senders[0] for m in codec_db.messages}
        ids = {m.name: (m.frame_id, bool(m.is_extended_frame)) for m in codec_db.messages}
        return cls(ring, FreshnessStore(ring, store_dir, node), senders, ids)

    def _mac(self, frame_id: int, authentic: bytes | bytearray, fv: int) -> bytes:
        ctx, data_id, _ = self._frames[frame_id]
        ctx = ctx.copy()
        ctx.update(data_id + bytes(authentic) + _FV.pack(fv))
        return bytes(ctx.finalize()[:MAC_BYTES])

    def secure(self, frame_id: int, authentic: bytes | bytearray) -> bytes:
        """The secured PDU of the next frame of `frame_id` this node sends."""
        count = self._sent.get(frame_id, 0)
        self._sent[frame_id] = count + 1
        fv = (self.trip << 32) | count
        return (bytes(authentic) + _TRUNCATED.pack(self.trip & TRUNCATED, count & TRUNCATED)
                + self._mac(frame_id, authentic, fv))

    def verify(self, frame_id: int, secured: bytes) -> str:
        """"ok" (its freshness is then spent), or why not: "bad_mac", "not_fresh",
        "other_rig". A frame of a node's first trip locks that trip (written to the store)."""
        authentic, mac = secured[:AUTHENTIC_BYTES], secured[AUTHENTIC_BYTES + 4:SECURED_BYTES]
        trip_low, count_low = _TRUNCATED.unpack_from(secured, AUTHENTIC_BYTES)
        peer = self._peers.get(self._frames[frame_id][2])
        if peer is None:               # a frame of this node's own messages: never its peer's
            return "bad_mac"
        if peer.trip is None:
            return self._lock(peer, frame_id, authentic, trip_low, count_low, mac)
        if trip_low == peer.trip & TRUNCATED:
            last = self._accepted.get(frame_id, -1)
            count = last + 1 + ((count_low - (last + 1)) & TRUNCATED)
            if self._fits(frame_id, authentic, peer.trip, count, mac):
                self._accepted[frame_id] = count
                return "ok"
            spent = count - (TRUNCATED + 1)                     # the same low bits, spent
            return "not_fresh" if spent >= 0 and self._fits(frame_id, authentic, peer.trip,
                                                           spent, mac) else "bad_mac"
        return self._other_trip(peer, frame_id, authentic, trip_low, count_low, mac)

    def _fits(self, frame_id: int, authentic: bytes, trip: int, count: int, mac: bytes) -> bool:
        return self._mac(frame_id, authentic, (trip << 32) | count) == mac

    def _counts(self, frame_id: int, count_low: int) -> range:
        """The counts a frame of an unlocked trip (or another one) may have."""
        return range(count_low, count_low + LOCK_WRAPS * (TRUNCATED + 1), TRUNCATED + 1)

    def _lock(self, peer: _Peer, frame_id: int, authentic: bytes, trip_low: int,
              count_low: int, mac: bytes) -> str:
        trip = peer.floor + 1 + ((trip_low - (peer.floor + 1)) & TRUNCATED)
        for count in self._counts(frame_id, count_low):
            if self._fits(frame_id, authentic, trip, count, mac):
                name = self._frames[frame_id][2]
                try:
                    self.store.lock_peer(name, trip)    # on disk before the frame is taken
                except ConfigError as err:              # in the loop: refused, and said
                    self.store_error = str(err)
                    return "bad_mac"
                peer.trip, self.locked[name] = trip, trip
                self._accepted[frame_id] = count
                return "ok"
        older = trip - (TRUNCATED + 1)
        return "not_fresh" if older >= 0 and self._fits_any(frame_id, authentic, older,
                                                             count_low, mac) else "bad_mac"

    def _fits_any(self, frame_id: int, authentic: bytes, trip: int, count_low: int,
                  mac: bytes) -> bool:
        return any(self._fits(frame_id, authentic, trip, c, mac)
                   for c in self._counts(frame_id, count_low))

    def _other_trip(self, peer: _Peer, frame_id: int, authentic: bytes, trip_low: int,
                    count_low: int, mac: bytes) -> str:
        """A frame under another trip than the locked one: an earlier run's or another rig's
        if the key made it, forged if not."""
        assert peer.trip is not None
        ahead = (trip_low - peer.trip) & TRUNCATED
        trip = peer.trip + ahead if ahead < 0x8000 else peer.trip + ahead - (TRUNCATED + 1)
        if trip >= 0 and self._fits_any(frame_id, authentic, trip, count_low, mac):
            return "other_rig" if trip > peer.trip else "not_fresh"
        return "bad_mac"

    def report(self) -> dict[str, Any]:
        """What a run folder says of SecOC: the store, this node's trip, the peers' locked."""
        return {"store": str(self.store.path), "key_id": self.ring.key_id, "trip": self.trip,
                "peer_trips": dict(self.locked), "mac_bits": 8 * MAC_BYTES,
                "frame_bytes": SECURED_BYTES, "store_error": self.store_error}
