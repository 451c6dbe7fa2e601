"""A python-can bus that injects link faults into the frames passing through it, and counts them.

`FaultBus(bus, rules, seed)` wraps any python-can bus and is itself one (the shape of python-can's
ThreadSafeBus). Each rule names a fault kind, the frame IDs and direction it touches, and a time
window relative to the wrapper's start. Frames are judged one at a time: the event rules are
tried in order and the first that fires acts (so every frame gets at most one event fault and
the counts stay comparable with what a receive monitor detects); then every matching `delay`
rule adds its latency. Delays keep the order of frames of one ID, as a CAN controller's queue
does. Every random draw comes from a generator seeded from `seed` and the rule's index. A rule
with `max_frames` acts on at most that many frames per ID, so a burst can be given in frames
("drop 12 commands from 1 s") and stays the same however the node's loop is scheduled.

Event kinds:
- drop:            the frame is lost (independent, with `probability`)
- burst:           Gilbert-Elliott loss: per frame, good -> bad with `p_enter`, bad -> good with
                   `p_exit`; frames in the bad state are lost with `probability`
- duplicate:       the frame is sent twice
- reorder:         the frame is held and sent after the next frame of its ID
- corrupt:         `bits` distinct bits of the payload are flipped
- freeze_counter:  the E2E counter stays at its value at the start of the window and the CRC is
                   made valid again, as a sender whose counter task hangs would send
- stale:           after the frame, the one sent `age_frames` before it is sent again (a replay)

Not thread-safe: one node's loop drives it. Delayed frames go out (tx) or come in (rx) on the
next call to send or recv at or after their due time; a recv that is waiting for frames wakes
for them on time.
"""
from __future__ import annotations

import heapq
import itertools
import random
import time
from collections import defaultdict, deque
from typing import Any, Callable, Iterable

import can

from suspension_hil.can import e2e
from suspension_hil.can.settings import EVENT_KINDS, KINDS, FaultRule
from suspension_hil.config import require

_HELD = object()                        # a reorder holds the frame back until the next one


def _copy(msg: can.Message, data: bytes | bytearray | None = None) -> can.Message:
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                       is_error_frame=msg.is_error_frame, dlc=msg.dlc,
                       data=msg.data if data is None else data, is_fd=msg.is_fd,
                       channel=msg.channel)


class _RuleState:
    def __init__(self, rule: FaultRule, seed: int, index: int) -> None:
        self.rule = rule
        self.rng = random.Random(seed * 1_000_003 + index)
        self.bad: defaultdict[int, bool] = defaultdict(bool)   # burst: Gilbert-Elliott state per ID
        self.frozen: dict[int, int] = {}       # freeze_counter: counter held per ID
        self.fired: defaultdict[int, int] = defaultdict(int)   # frames acted on, per ID (for max_frames)

    def fires(self, frame_id: int) -> bool:
        r = self.rule
        if r.max_frames and self.fired[frame_id] >= r.max_frames:
            return False
        if r.kind == "burst":
            bad = self.bad[frame_id]
            bad = (self.rng.random() >= r.p_exit) if bad else (self.rng.random() < r.p_enter)
            self.bad[frame_id] = bad
            return bad and self.rng.random() < r.probability
        return r.probability >= 1 or self.rng.random() < r.probability


class FaultBus(can.BusABC):
    """Wraps `bus`; `counts[kind][frame_id]` says what was injected."""

    def __init__(self, bus: can.BusABC, rules: Iterable[FaultRule], seed: int,
                 protected_ids: Iterable[int] = (), clock: Callable[[], float] = time.monotonic,
                 armed: bool = True):
        self.bus = bus
        rules = tuple(rules)
        self._protected = frozenset(protected_ids)
        for i, r in enumerate(rules):
            if r.kind == "freeze_counter":
                for fid in r.ids or ():
                    require(fid in self._protected, f"faults[{i}].ids", fid,
                            "freeze_counter needs an E2E-protected frame")
                require(bool(r.ids), f"faults[{i}].ids", r.ids,
                        "freeze_counter needs the IDs of protected frames")
        self._events = [_RuleState(r, seed, i) for i, r in enumerate(rules)
                        if r.kind in EVENT_KINDS]
        self._delays = [_RuleState(r, seed, i) for i, r in enumerate(rules) if r.kind == "delay"]
        self._clock = clock
        self._t0 = clock()
        self._started = armed                  # unarmed: every frame passes until start()
        self.counts: dict[str, dict[int, int]] = {k: defaultdict(int) for k in KINDS}
        self._history: dict[tuple[str, int], deque[can.Message]] = defaultdict(
            lambda: deque(maxlen=64))
        self._held: dict[tuple[str, int], can.Message] = {}
        self._last_due: dict[tuple[str, int], float] = defaultdict(float)
        self._pending: list[tuple[float, int, str, can.Message]] = []   # a heap, by due
        self._seq = itertools.count()
        self._ready: deque[can.Message] = deque()
        super().__init__(channel=getattr(bus, "channel_info", "fault bus"))
        self.channel_info = f"faults on {getattr(bus, 'channel_info', bus)}"

    # python-can Bus interface -------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        now = self._clock()
        self._release(now)
        for m in self._inject(msg, now, "tx"):
            self._schedule(m, now, "tx", timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else self._clock() + timeout
        while True:
            now = self._clock()
            self._release(now)
            if self._ready:
                return self._ready.popleft(), False
            wait = None if deadline is None else max(deadline - now, 0.0)
            if self._pending:
                next_due = max(self._pending[0][0] - now, 0.0)
                wait = next_due if wait is None else min(wait, next_due)
            msg = self.bus.recv(wait)
            if msg is not None:
                arrived = self._clock()
                for m in self._inject(msg, arrived, "rx"):
                    self._schedule(m, arrived, "rx", None)
            elif deadline is not None and self._clock() >= deadline:
                self._release(self._clock())
                return (self._ready.popleft() if self._ready else None), False

    def shutdown(self) -> None:
        """Send what is still held or delayed, then shut the wrapped bus down."""
        if self._is_shutdown:
            return
        for (direction, _), held in self._held.items():
            if direction == "tx":
                self.bus.send(held)            # never swapped, so not counted as reordered
        self._held.clear()
        while self._pending:
            _, _, direction, msg = heapq.heappop(self._pending)
            if direction == "tx":
                self.bus.send(msg)
        super().shutdown()
        self.bus.shutdown()

    @property  # type: ignore[misc]
    def state(self) -> can.BusState:
        return self.bus.state

    def fileno(self) -> int:
        return self.bus.fileno()

    # injection ----------------------------------------------------------------------------
    def start(self) -> None:
        """Windows count from now (a node calls this when its run begins); before, nothing is
        injected, so a handshake or a peer's slow start draws nothing from the seeded rules."""
        self._t0 = self._clock()
        self._started = True

    def report(self) -> dict[str, dict[str, int]]:
        """Injected faults per kind and frame ID (hex), for run folders and tests."""
        return {kind: {f"0x{fid:X}": n for fid, n in sorted(by_id.items()) if n}
                for kind, by_id in self.counts.items()}

    def total(self, kind: str, frame_id: int | None = None) -> int:
        by_id = self.counts[kind]
        return by_id.get(frame_id, 0) if frame_id is not None else sum(by_id.values())

    def _inject(self, msg: can.Message, now: float, direction: str) -> list[can.Message]:
        """The frames that go out for `msg`: the first rule that fires on it decides."""
        if not self._started:
            return [msg]
        t = now - self._t0
        fid = msg.arbitration_id
        key = (direction, fid)
        out = [msg]
        for state in self._events:
            rule = state.rule
            if not rule.touches(fid, direction, t):
                self._thaw(state, fid, msg)
                continue
            fired = self._fire(state, msg, key)
            if fired is None:
                continue
            if fired is _HELD:
                return []                      # counted when it goes out after the next one
            out = fired
            self.counts[rule.kind][fid] += 1
            state.fired[fid] += 1
            break
        return self._held_and_history(key, out, fid, msg)

    def _thaw(self, state: Any, fid: int, msg: can.Message) -> None:
        """A freeze over 15k frames leaves the true counter at the frozen value: the first frame
        after it looks frozen too, and that is the freeze's doing."""
        if state.rule.kind == "freeze_counter" and fid in state.frozen:
            if e2e.counter_of(msg.data) == state.frozen.pop(fid):
                self.counts["freeze_counter"][fid] += 1

    def _fire(self, state: Any, msg: can.Message, key: tuple[str, int]) -> Any:
        """What the rule does to `msg` if it fires: the frames instead of it, _HELD (a reorder
        holding it back), or None (it does not fire on this one)."""
        rule, fid = state.rule, msg.arbitration_id
        if rule.kind == "freeze_counter":
            if fid not in state.frozen:
                state.frozen[fid] = e2e.counter_of(msg.data)
                return None                    # the first frame sets the value it freezes at
            if not state.fires(fid):
                return None
            return [_copy(msg, e2e.protect(bytearray(msg.data), fid, state.frozen[fid]))]
        if not state.fires(fid):
            return None
        if rule.kind in ("drop", "burst"):
            return []
        if rule.kind == "duplicate":
            return [msg, _copy(msg)]
        if rule.kind == "corrupt":
            return [_copy(msg, self._flip(msg.data, rule.bits, state.rng))]
        if rule.kind == "stale":
            history = self._history[key]
            if len(history) < rule.age_frames:
                return None
            return [msg, _copy(history[-rule.age_frames])]
        if rule.kind == "reorder":
            if key in self._held:
                return None                    # already holding one: let this one swap with it
            self._held[key] = msg
            self._history[key].append(msg)
            state.fired[fid] += 1
            return _HELD
        return [msg]

    def _held_and_history(self, key: tuple[str, int], out: list[can.Message], fid: int,
                          msg: can.Message) -> list[can.Message]:
        """The history a stale replay draws on, and a held (reordered) frame after this one."""
        if out:
            self._history[key].append(msg)     # a stale replay repeats only what went out
        held = self._held.pop(key, None)
        if held is not None and out:
            out.append(held)
            self.counts["reorder"][fid] += 1
        elif held is not None:
            self._held[key] = held             # this one was dropped: keep holding
        return out

    @staticmethod
    def _flip(data: bytes | bytearray, bits: int, rng: random.Random) -> bytearray:
        out = bytearray(data)
        for bit in rng.sample(range(8 * len(out)), min(bits, 8 * len(out))):
            out[bit // 8] ^= 1 << (bit % 8)
        return out

    def _schedule(self, msg: can.Message, now: float, direction: str,
                  timeout: float | None) -> None:
        key = (direction, msg.arbitration_id)
        delay = 0.0
        t = now - self._t0
        for state in self._delays if self._started else ():
            rule = state.rule
            if rule.touches(msg.arbitration_id, direction, t) and state.fires(msg.arbitration_id):
                delay += rule.delay_s + rule.jitter_s * state.rng.random()
                self.counts["delay"][msg.arbitration_id] += 1
                state.fired[msg.arbitration_id] += 1
        due = max(now + delay, self._last_due[key])
        self._last_due[key] = due
        if due <= now:
            if direction == "tx":
                self.bus.send(msg, timeout)
            else:
                self._ready.append(msg)
        else:
            heapq.heappush(self._pending, (due, next(self._seq), direction, msg))

    def _release(self, now: float) -> None:
        while self._pending and self._pending[0][0] <= now:
            _, _, direction, msg = heapq.heappop(self._pending)
            if direction == "tx":
                self.bus.send(msg)
            else:
                self._ready.append(msg)
