"""Receive validity per message: freshness, counter continuity, CRC, with hysteresis.

In the manner of opendbc's CAN parser: a monitor never raises, it keeps flags and counters, and
time is passed in. A frame's counter is compared with the last accepted one; the elapsed time
since then resolves what a 4-bit counter alone cannot (a burst of more than 7 lost frames, or a
frame from the past), so that with a regular sender every fault lands in its own counter:

- lost:         frames that never arrived (counter gap), corrected when a late one turns up;
                `lost_by_time` says how many of them only the elapsed time suggests (below)
- duplicated:   the same payload again with the same counter
- frozen:       a new payload with the previous counter (the sender's counter is stuck)
- out_of_order: a frame older than the last accepted one that had been counted lost
- stale:        a frame older than the last accepted one that had arrived before (a replay)
- bad_crc, bad_length, undecodable: failed the codec's checks
- bad_mac:      the CRC checks, the SecOC MAC does not (forged, or a frame without a MAC);
                this and the next two are counted but spend no error budget: they are no
                frame of the sender's
- not_fresh:    the MAC checks under a spent freshness value (a replay, of this run or an
                earlier one; can.secoc)
- other_rig:    the MAC checks under a later trip than the sender's this run: another rig with
                the same key on this bus (a second sender, for the nodes)
- timeouts:     no accepted frame for `timeout_cycles` cycles

- second_sender:  what one sender cannot produce: two payloads with one counter within half a
                cycle (someone sending with the sender's counter), twice within a counter
                cycle a new payload with the last accepted counter while intact frames come
                at twice the rate (a spoofer trailing the genuine frames: each genuine frame
                then repeats the spoofer's counter), or a payload accepted lately coming back
                out of turn where it would pass as new (a replay)

A frozen or failed frame stands in for one the sender sent, so it is not counted as lost too.

Time alone can call a frame old when it is not: a sender catching up after a stall sends
frames back to back. So a frame is judged to be from the past only if it can be: its place was
counted lost, or it repeats the payload of an accepted frame there. Beyond 14 frames a 4-bit
counter cannot tell a loss from 15 more, and the count rests on arrival times: exact with a
sender on schedule, off by 15 when the sender stalled during the loss. Those 15s are counted in
`lost_by_time` as well, so `lost - lost_by_time` is what the counter proves.

When a frame taken for one after a long loss is followed within half a cycle by the next, the
sender was catching up after a stall instead: the loss is taken back (`stalls_reverted`).
A frame with the counter of the last accepted one is never accepted, so when a freeze lasts a
multiple of 15 frames the first frame after it is counted frozen too (the safe side).

Only accepted frames carry new data. `valid` needs a fresh frame and, after any loss of
validity, `recover_frames` accepted frames in a row; it drops when a timeout occurs or when the
leaky error budget (each fault +1, each accepted frame -1, saturating) reaches `max_errors`;
so after a burst validity returns within `max(recover_frames, max_errors)` good frames.
When the losses only the clock suggested are what spent the budget, the drop is counted
`invalid_by_time` (the machine's timing), otherwise `invalid_by_errors` (the frames').
"""
from __future__ import annotations

from collections import deque
from typing import Any

from suspension_hil.can import e2e
import can

from suspension_hil.can.codec import Codec, Decoded, DecodeStatus
from suspension_hil.can.settings import MonitorConfig
from suspension_hil.config import require

FAULT_COUNTS = ("lost", "duplicated", "frozen", "out_of_order", "stale", "bad_crc",
                "bad_length", "undecodable", "bad_mac", "not_fresh", "other_rig", "timeouts",
                "second_sender")
REFUSED = ("bad_crc", "bad_length", "undecodable", "bad_mac", "not_fresh", "other_rig")
# a broken frame stands in for the one the sender sent; a replayed or another rig's comes on top
STAND_INS = ("frozen", "bad_crc", "bad_length", "undecodable", "bad_mac")
# what SecOC refuses is nobody's frame of this run: counted, never held against the sender's
# stream (else anyone could take a message's validity away by sending it frames)
UNAUTHENTIC = ("bad_mac", "not_fresh", "other_rig")
_EARLY = 2.0                          # cycles a frame may come before its slot (jitter)
_REMEMBERED = e2e.COUNTER_MODULO - 1   # how far back a late frame can be told from a replay
E2E_BYTES = 2                          # CRC, then the counter (and an echo or flags) in byte 1


class CycleStats:
    """Arrival intervals of a cyclic message against its cycle time (GenMsgCycleTime): count,
    mean, standard deviation (Welford, no storage), max and how many exceeded 1.5 cycles."""

    def __init__(self, cycle_s: float):
        self.cycle_s = cycle_s
        self.n, self.mean, self._m2, self.max, self.late = 0, 0.0, 0.0, 0.0, 0
        self.last = float("nan")

    def add(self, interval_s: float) -> None:
        self.last = interval_s
        self.n += 1
        delta = interval_s - self.mean
        self.mean += delta / self.n
        self._m2 += delta * (interval_s - self.mean)
        if interval_s > self.max:
            self.max = interval_s
        if interval_s > 1.5 * self.cycle_s:
            self.late += 1

    def report(self) -> dict[str, Any]:
        std = (self._m2 / (self.n - 1)) ** 0.5 if self.n > 1 else float("nan")
        return {"cycle_ms": self.cycle_s * 1e3, "intervals": self.n,
                "mean_ms": self.mean * 1e3 if self.n else float("nan"),
                "std_ms": std * 1e3, "max_ms": self.max * 1e3, "over_1_5_cycles": self.late}


class MessageMonitor:
    """Validity of one cyclic message; feed it every decoded frame and poll it each cycle."""

    def __init__(self, name: str, cycle_s: float, protected: bool,
                 config: MonitorConfig = MonitorConfig(), payload_varies: bool = True):
        require(cycle_s > 0, f"{name}.cycle_s", cycle_s, "must be positive")
        self.name, self.cycle_s, self.protected, self.config = name, cycle_s, protected, config
        # A payload that changes every frame (measurements, forces) coming back is a replay; a
        # status frame repeats its payload every 15 frames while nothing changes, so there an
        # exact repeat after a loss proves nothing (seen in the VM's slow start).
        self.payload_varies = payload_varies
        self.timeout_s = config.timeout_cycles * cycle_s
        self.counts = dict.fromkeys(("frames", "accepted", "invalid_episodes",
                                     "invalid_by_errors", "invalid_by_time", "stalls_reverted",
                                     "lost_by_time")
                                    + FAULT_COUNTS, 0)
        self.valid = False
        self.last_time: float | None = None      # when the last accepted frame was handled
        self._last_arrival = 0.0                 # when it arrived (frame timestamp)
        self._last_counter: int | None = None
        self._last_data: bytes | None = None
        self._index = 0                          # sequence number of the last accepted frame
        self._missing: set[int] = set()          # sequence numbers counted lost, recent ones
        self._recent: deque[tuple[int, bytes]] = deque(maxlen=2 * _REMEMBERED)   # (index, payload) that came lately
        self._stand_ins = 0
        self._by_time = 0                        # lost frames the last accept added on time alone
        self._seen_at = -float("inf")           # arrival of the last intact frame, of any kind
        self._seen_gap = float("inf")           # ... and its spacing from the one before
        self._suspect_at: int | None = None      # index where a repeat came at twice the rate
        self.losses: list[tuple[int, int, int, float]] = []            # first 64: (index, counter gap, lost, elapsed)
        self.interval = CycleStats(cycle_s)      # arrival intervals of accepted frames
        self._errors = 0
        self._good_run = 0
        self._timed_out = False

    @property
    def invalid_frames(self) -> int:
        """Frames that failed the codec's checks (what a status frame reports)."""
        return sum(self.counts[k] for k in REFUSED)

    @property
    def foreign(self) -> int:
        """Frames of a sender that is not this run's: a second sender, or another rig's."""
        return self.counts["second_sender"] + self.counts["other_rig"]

    @property
    def foreign_word(self) -> str:
        """What a node's event calls it."""
        return "another rig's frames" if self.counts["other_rig"] else "second sender"

    @property
    def index(self) -> int:
        """Sequence number of the last accepted frame (the first is 0), lost ones counted."""
        return self._index

    def poll(self, now: float) -> bool:
        """Check freshness at `now`; returns `valid`."""
        if (self.last_time is not None and not self._timed_out
                and now - self.last_time > self.timeout_s):
            self._timed_out = True
            self.counts["timeouts"] += 1
            self._invalidate()
        return self.valid

    def on_frame(self, frame: Decoded, data: bytes, now: float,
                 arrival: float | None = None) -> bool:
        """Judge one received frame of this message; True if it carries new, intact data.

        `now` is the node's clock (freshness); `arrival` the frame's own timestamp, which
        tells the spacing of frames even when the node handles a backlog late. What the frame
        is (`_classify`) is decided apart from what that does to the ledger (`_book_fault`,
        `_book_new`)."""
        arrival = now if arrival is None else arrival
        self.counts["frames"] += 1
        self.poll(now)
        kind, gap, ahead = self._classify(frame, data, arrival)
        if frame.status is DecodeStatus.OK:      # the spacing of intact frames, of any kind
            self._seen_gap = arrival - self._seen_at
            self._seen_at = arrival
        if kind != "new":
            self._book_fault(kind, self._index + (ahead or 0), data)
            return False
        if ahead is None:                       # unprotected, or the first frame: no history
            self._accept(frame.counter, data, now, arrival, lost=0)
        else:
            self._book_new(frame.counter, data, now, arrival, gap, ahead)
        return True

    def _classify(self, frame: Decoded, data: bytes, arrival: float
                  ) -> tuple[str, int, int | None]:
        """(kind, counter gap, frames ahead of the last accepted one) for a frame; kind is
        "new" or the fault it is counted as. Reads the monitor's state, changes nothing."""
        if frame.status is not DecodeStatus.OK:
            return frame.status.value, 0, 0    # one of REFUSED
        if not self.protected or self._last_counter is None:
            return "new", 0, None
        gap = e2e.counter_gap(self._last_counter, frame.counter or 0)   # protected: set
        kind, ahead = self._in_sequence(gap, data, arrival)
        return kind, gap, ahead

    def _in_sequence(self, gap: int, data: bytes, arrival: float) -> tuple[str, int]:
        """(kind, frames ahead) of an intact protected frame, from its counter gap, its
        payload and its arrival against the last accepted frame's."""
        repeat = data == self._last_data
        if gap == 0 and not repeat:
            kind = self._two_senders(arrival)
            if kind is not None:
                return kind, 0
        # the same counter is a repeat, unless nothing came for about 15k cycles (a long loss)
        ahead = 0 if gap == 0 and (repeat or self._stand_ins) else self._frames_ahead(gap, arrival)
        if ahead < 0 and not self._seen_before(self._index + ahead, data):
            ahead = self._frames_forward(gap, arrival)   # nothing of the past it could be
        if ahead == 0:
            return ("duplicated" if repeat else "frozen"), 0
        if ahead < 0:
            return ("out_of_order" if self._index + ahead in self._missing else "stale"), ahead
        if gap != 1 and self.payload_varies and self._replayed(data) \
                and not self._in_turn(gap, arrival):
            # a payload accepted lately, back out of turn: a replay, which one sender never sends
            return "second_sender", ahead
        return "new", ahead

    def _two_senders(self, arrival: float) -> str | None:
        """What a new payload with the last accepted counter says of its senders:
        "second_sender", "suspect" (once), or None (a stuck counter, one frame a cycle)."""
        half = 0.5 * self.cycle_s
        if arrival - self._last_arrival < half:
            # two payloads with one counter within half a cycle: no single sender does that
            return "second_sender"
        if arrival - self._seen_at < half or self._seen_gap < half:
            # two intact frames within half a cycle just before or here: a frame rate one
            # sender does not reach (a spoofer trailing the genuine frames, or leading them by
            # more than half a cycle); a stuck counter comes once a cycle. The second such
            # repeat within a counter cycle names a second sender.
            recent = self._suspect_at is not None \
                and self._index - self._suspect_at <= e2e.COUNTER_MODULO
            return "second_sender" if recent else "suspect"
        return None

    def _book_fault(self, kind: str, index: int, data: bytes) -> None:
        """Count a frame that carries nothing new. A failed or frozen frame stands in for one
        the sender sent (not lost too); a late one fills the place counted lost."""
        if kind == "suspect":                  # counted frozen until a second one comes
            self._suspect_at, kind = index, "frozen"
        if kind in STAND_INS:
            self._stand_ins += 1
        elif kind == "out_of_order":
            self._missing.discard(index)
            self._recent.append((index, data))     # it came: a replay of it is stale
            self.counts["lost"] = max(self.counts["lost"] - 1, 0)
        if kind in UNAUTHENTIC:
            self.counts[kind] += 1
            return
        self._fault(kind)

    def _book_new(self, counter: int | None, data: bytes, now: float, arrival: float,
                  gap: int, ahead: int) -> None:
        """Accept a frame `ahead` frames on: the losses it proves (or only the clock
        suggests), the places they leave open for late frames, its sequence number."""
        self._revert_if_caught_up(gap, arrival)
        lost = max(ahead - 1 - self._stand_ins, 0)
        self._by_time = ahead - (gap or e2e.COUNTER_MODULO)   # the part only time suggested
        self.counts["lost_by_time"] += min(self._by_time, lost)
        if lost and len(self.losses) < 64:     # what the counter and the clock said, for reports
            self.losses.append((self._index + ahead, gap, lost,
                                round((arrival - self._last_arrival) / self.cycle_s, 1)))
        self._missing.update(range(self._index + max(1, ahead - _REMEMBERED), self._index + ahead))
        self._index += ahead
        if self._missing:
            self._missing = {i for i in self._missing if i > self._index - _REMEMBERED}
        self._accept(counter, data, now, arrival, lost)

    def _revert_if_caught_up(self, gap: int, arrival: float) -> None:
        """The previous frame was taken as 15k frames ahead because it came late. If this one
        follows it within half a cycle, the sender was catching up after a stall, not resuming
        after a loss: take those 15k lost frames back."""
        if self._by_time and gap == 1 and arrival - self._last_arrival < 0.5 * self.cycle_s:
            self.counts["lost"] = max(self.counts["lost"] - self._by_time, 0)
            self.counts["lost_by_time"] = max(self.counts["lost_by_time"] - self._by_time, 0)
            self.counts["stalls_reverted"] += 1
            self._index -= self._by_time
            self._missing = {i - self._by_time for i in self._missing}
            moved = self._index + self._by_time          # the frame's index before the revert
            self._recent = deque(((i - self._by_time if i == moved else i, d)
                                  for i, d in self._recent), maxlen=self._recent.maxlen)
        self._by_time = 0

    def _frames_ahead(self, gap: int, arrival: float) -> int:
        """How many frames past the last accepted one this is; <= 0 for one from the past.

        The counter gives the answer modulo 15; the time since the last accepted frame, in
        cycles, picks the multiple. A frame is from the past if gap - 15 is nearer the elapsed
        time than gap. Otherwise it is the largest gap + 15m not beyond the elapsed time plus
        `_EARLY` cycles: after a real burst of losses the next frame comes on schedule, while
        a sender that stalled sends late, so a stall of up to 15 - _EARLY cycles is not taken
        for 15 more lost frames."""
        elapsed = (arrival - self._last_arrival) / self.cycle_s
        if gap == 1 and elapsed < 8:            # the usual case: the next frame
            return 1
        if abs(gap - e2e.COUNTER_MODULO - elapsed) < abs(gap - elapsed):
            return gap - e2e.COUNTER_MODULO
        return self._frames_forward(gap, arrival)

    def _frames_forward(self, gap: int, arrival: float) -> int:
        """The largest gap + 15m not beyond the elapsed cycles plus `_EARLY` (0: a repeat)."""
        elapsed = (arrival - self._last_arrival) / self.cycle_s
        ahead = gap if gap else e2e.COUNTER_MODULO
        while ahead + e2e.COUNTER_MODULO <= elapsed + _EARLY:
            ahead += e2e.COUNTER_MODULO
        return ahead if gap or ahead <= elapsed + _EARLY else 0

    def _replayed(self, data: bytes) -> bool:
        """Whether `data` is a recent accepted payload whose content (past the CRC and the
        counter byte) came only that once: a sender whose content changes every frame never
        sends it again. Content that repeats (a passive law's zero force, its flags toggling)
        makes a payload recur every 15 frames, and after a loss the next frame matches one."""
        content = data[E2E_BYTES:]
        return (any(d == data for _, d in self._recent)
                and sum(d[E2E_BYTES:] == content for _, d in self._recent) == 1)

    def _in_turn(self, gap: int, arrival: float) -> bool:
        """Whether a frame `gap` counts on came when one that many frames later would: at
        least gap - 1 cycles after the last accepted one. A genuine frame whose content
        happens to equal the one 15 counts back (a force back at the same 0.2 N after 15 ms)
        comes so after the frames between were lost or corrupted; a replay of an accepted
        frame comes out of turn, right after the frame it follows."""
        return arrival - self._last_arrival >= (gap - 1) * self.cycle_s

    def _seen_before(self, index: int, data: bytes) -> bool:
        """Whether a frame judged by time to be from the past can be: one counted lost (late),
        or a repeat of a recent accepted one (a replay). Anything else is a new frame that came
        early, as frames do when a stalled sender catches up."""
        return index in self._missing or (index, data) in self._recent

    def _accept(self, counter: int | None, data: bytes, now: float, arrival: float,
                lost: int) -> None:
        if self.counts["accepted"]:
            self.interval.add(arrival - self._last_arrival)
        self.counts["accepted"] += 1
        self._recent.append((self._index, data))
        if lost:
            self.counts["lost"] += lost
            proven = lost - min(self._by_time, lost)
            by_time = self._errors + proven < self.config.max_errors
            self._errors = min(self._errors + lost, self.config.max_errors)
            self._good_run = 0
            self._check_budget(by_time)
        self._errors = max(self._errors - 1, 0)
        self._last_counter, self._last_data, self.last_time = counter, data, now
        self._last_arrival = arrival
        self._stand_ins = 0
        self._timed_out = False
        self._good_run += 1
        if not self.valid and self._good_run >= self.config.recover_frames and not self._errors:
            self.valid = True

    def _fault(self, kind: str) -> None:
        self.counts[kind] += 1
        self._errors = min(self._errors + 1, self.config.max_errors)
        self._good_run = 0
        self._check_budget()

    def _check_budget(self, by_time: bool = False) -> None:
        """Drop validity when the budget is spent. Counted `invalid_by_time` when it took the
        losses that only the clock suggested to spend it (the receiver stalled past 15 cycles),
        else `invalid_by_errors`: the frames took validity away, not the machine's timing."""
        if self._errors >= self.config.max_errors:
            if self.valid:
                self.counts["invalid_by_time" if by_time else "invalid_by_errors"] += 1
            self._invalidate()

    def _invalidate(self) -> None:
        if self.valid:
            self.counts["invalid_episodes"] += 1
        self.valid = False
        self._good_run = 0


class Receiver:
    """The receive side of a node: decodes every frame, counts what is malformed or foreign,
    and routes the rest to the monitor of its message. Nothing here raises."""

    def __init__(self, codec: Codec, cycles_s: dict[str, float],
                 config: MonitorConfig = MonitorConfig(), frame_timestamps: bool = False,
                 static_payload: tuple[str, ...] = (),
                 identity: dict[str, tuple[str, int]] | None = None):
        """`identity`: per message, the signal that carries the run's identity and its value;
        a frame carrying another (not 0: no identity) is another rig's (`other_rig`)."""
        self.codec = codec
        self.identity = {k: v for k, v in (identity or {}).items() if v[1]}
        self.frame_timestamps = frame_timestamps   # judge spacing by msg.timestamp
        self.monitors = {name: MessageMonitor(name, cycle, codec.protected(name), config,
                                              payload_varies=name not in static_payload)
                         for name, cycle in cycles_s.items()}
        self.counts = dict.fromkeys(("error_frames", "remote_frames", "unknown_id",
                                     "unmonitored", "malformed"), 0)

    def receive(self, msg: Any, now: float) -> Decoded | None:
        """The decoded frame if it carries new, intact data of a monitored message, else None."""
        if not isinstance(msg, can.Message):      # whatever a transport let through
            self.counts["malformed"] += 1
            return None
        if msg.is_error_frame:
            self.counts["error_frames"] += 1
            return None
        if msg.is_remote_frame:
            self.counts["remote_frames"] += 1
            return None
        data = bytes(msg.data)
        frame = self.codec.decode(msg.arbitration_id, data, msg.is_extended_id)
        if frame.status is DecodeStatus.UNKNOWN_ID:
            self.counts["unknown_id"] += 1
            return None
        monitor = self.monitors.get(frame.name)
        if monitor is None:
            self.counts["unmonitored"] += 1
            return None
        if frame.values is not None and frame.name in self.identity:
            signal, run_id = self.identity[frame.name]
            if int(frame.values.get(signal, 0)) not in (0, run_id):
                frame = frame._replace(status=DecodeStatus.OTHER_RIG)
        arrival = msg.timestamp if self.frame_timestamps and msg.timestamp else None
        # a secured PDU is judged by its authentic part: the trailer changes every frame
        return frame if monitor.on_frame(frame, frame.data or data, now, arrival) else None

    def poll(self, now: float) -> dict[str, bool]:
        return {name: m.poll(now) for name, m in self.monitors.items()}

    def report(self) -> dict[str, Any]:
        return {"receiver": dict(self.counts),
                **{name: {**m.counts, "valid": m.valid, "losses": m.losses,
                          "cycle": m.interval.report()}
                   for name, m in self.monitors.items()}}
