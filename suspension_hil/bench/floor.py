"""The machine's own floor, measured with the rig's real-time settings, for `hil bench --rig`.

- `cyclic`: a cyclictest-like loop: the plant's periodic loop (sleep, then spin) with no work,
  at the plant's SCHED_FIFO priority, CPU, locked memory and timer slack, its CPU idling as
  `--idle` says (`timing.idle`). Its wake-up lateness is what the scheduler alone costs.
- `pingpong`: two processes with the plant's and the controller's settings exchange an 8-byte
  datagram each cycle over plain UDP sockets on the rig's own interface-local groups, the
  "plant" on its periodic loop, the "controller" answering at once, each busy-polling where the
  nodes do (`timing.poll_us`: the plant after it sent, the controller from shortly before the
  next datagram is due). A reply that has not come by the next cycle's due time is a miss, the
  rig's own deadline rule. Round trips are timed on the plant side's clock.

Each runs as `python -m suspension_hil.bench.floor cyclic|pingpong ...` and prints one JSON
object, so that the settings apply to that process alone.
"""
from __future__ import annotations

import argparse
import json
import select
import socket
import struct
import sys
import time

import numpy as np

from suspension_hil.can.settings import LOOPBACK_GROUP
from suspension_hil.can.lean import group_of, multicast_interface
from suspension_hil.runtime.cycle import PeriodicLoop, TimingConfig, percentiles_us
from suspension_hil.runtime.realtime import IDLE_MODES, realtime_setup

LATE_US = 500.0      # a cyclictest-like loop's "late": this many µs after its due time


def _setup(node: str, idle: str | None = None) -> dict:
    t = TimingConfig(**({"idle": idle} if idle else {}))
    return realtime_setup(node, getattr(t, node), mlockall=t.mlockall,
                          timer_slack_ns=t.timer_slack_ns, gc_freeze=t.gc_freeze,
                          idle=t.idle)


def cyclic(rate_hz: float, duration_s: float, idle: str | None = None) -> dict:
    granted = _setup("plant", idle)
    cycles = int(rate_hz * duration_s)
    loop = PeriodicLoop(1.0 / rate_hz, TimingConfig(), cycles)
    stats = loop.run(lambda k, due: None)
    late = stats.lateness_us[:stats.cycles]
    return {"cycles": stats.cycles, "lateness_us": percentiles_us(late),
            "late_share": float(np.mean(late > LATE_US)), "realtime": granted}


def _socket(group: str, port: int, index: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((group, port, 0, index))
    sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP,
                    socket.inet_pton(socket.AF_INET6, group) + struct.pack("@I", index))
    sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
    sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, index)
    return sock


def _readable(sock, timeout: float, poll_s: float) -> bool:
    """Whether a datagram came within `timeout`, busy-polling the first `poll_s` of it."""
    end = time.perf_counter() + min(poll_s, timeout)
    while time.perf_counter() < end:
        if select.select([sock], [], [], 0)[0]:
            return True
    return bool(select.select([sock], [], [], max(timeout - poll_s, 0.0))[0])


def echo(port: int, duration_s: float, period_s: float, idle: str | None = None) -> dict:
    """The controller side: answer every datagram on the plant's group on the controller's."""
    granted = _setup("controller", idle)
    poll = TimingConfig().poll_us * 1e-6
    index = multicast_interface()
    rx = _socket(group_of(LOOPBACK_GROUP, "plant"), port, index)
    to = (group_of(LOOPBACK_GROUP, "controller"), port, 0, index)
    print("ready", flush=True)
    end, answered, last = time.monotonic() + duration_s + 10, 0, None
    while time.monotonic() < end:
        ahead = 0.5 if last is None else last + period_s - poll - time.perf_counter()
        if ahead > 0 and not select.select([rx], [], [], ahead)[0]:
            if last is not None and time.perf_counter() - last > 0.5:
                last = None
            continue
        if _readable(rx, 0.5, 2 * poll):
            last = time.perf_counter()
            data = rx.recv(64)
            if data == b"stop":
                break
            rx.sendto(data, to)
            answered += 1
    return {"answered": answered, "realtime": granted}


def pingpong(rate_hz: float, duration_s: float, port: int, idle: str | None = None) -> dict:
    """The plant side: send at each due time, wait for the answer until the next one."""
    import subprocess
    peer = subprocess.Popen([sys.executable, "-m", "suspension_hil.bench.floor", "echo",
                             "--port", str(port), "--duration", str(duration_s),
                             "--rate", str(rate_hz), *(["--idle", idle] if idle else [])],
                            stdout=subprocess.PIPE, text=True)
    assert peer.stdout.readline().strip() == "ready"
    granted = _setup("plant", idle)
    index = multicast_interface()
    rx = _socket(group_of(LOOPBACK_GROUP, "controller"), port, index)
    to = (group_of(LOOPBACK_GROUP, "plant"), port, 0, index)
    cycles = int(rate_hz * duration_s)
    period = 1.0 / rate_hz
    rtt = np.full(cycles, np.nan)
    sent_at = {}
    poll = TimingConfig().poll_us * 1e-6

    def wait(timeout: float) -> None:          # the loop's wait: receive answers until due
        if _readable(rx, timeout, poll if sent_at else 0.0):
            now = time.perf_counter()
            k = struct.unpack("<Q", rx.recv(64))[0]
            if k in sent_at:
                rtt[k] = (now - sent_at.pop(k)) * 1e6

    def work(k: int, due: float) -> None:
        sent_at[k] = time.perf_counter()
        rx.sendto(struct.pack("<Q", k), to)

    for _ in range(200):                       # until the echo has joined
        rx.sendto(struct.pack("<Q", 2**63), to)
        if select.select([rx], [], [], 0.01)[0]:
            rx.recv(64)
            break
    loop = PeriodicLoop(period, TimingConfig(), cycles, wait=wait)
    stats = loop.run(work)
    time.sleep(0.05)
    wait(0.0)
    rx.sendto(b"stop", to)
    peer_report = json.loads(peer.stdout.read() or "{}")
    peer.wait(30)
    done = rtt[:stats.cycles]
    # the rig's rule: the answer to cycle k must be there when cycle k+1 starts
    starts = np.arange(stats.cycles) * period * 1e6 + stats.lateness_us[:stats.cycles]
    budget = np.diff(starts, append=starts[-1] + period * 1e6)
    missed = ~np.isfinite(done) | (done > budget)
    return {"cycles": stats.cycles, "rtt_us": percentiles_us(done[np.isfinite(done)]),
            "miss_rate": float(np.mean(missed)), "lost": int(np.sum(~np.isfinite(done))),
            "realtime": granted, "peer": peer_report}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m suspension_hil.bench.floor")
    ap.add_argument("what", choices=("cyclic", "pingpong", "echo"))
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--port", type=int, default=43190)
    ap.add_argument("--idle", choices=IDLE_MODES, help="how its CPUs idle (timing.idle)")
    a = ap.parse_args(argv)
    if a.what == "cyclic":
        result = cyclic(a.rate, a.duration, a.idle)
    elif a.what == "pingpong":
        result = pingpong(a.rate, a.duration, a.port, a.idle)
    else:
        result = echo(a.port, a.duration, 1.0 / a.rate, a.idle)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
