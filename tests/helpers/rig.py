"""What the live rig tests share: a short scenario on a port of its own, `hil rig` as a
subprocess, and a third party on the bus (the tool slot of hil_udp) that sends frames or raw
datagrams from a thread of the test."""
import functools
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HIL = [sys.executable, "-m", "suspension_hil.cli"]
PORT = 30000 + os.getpid() % 10000       # a port of its own: parallel runs never meet


def scenario_file(tmp_path, extra="", port=PORT):
    """3 s on the bump with a 2.4 kN force limit, so that command clamping happens and the
    status signal carrying it is exercised (sensor clipping is in tests/test_nodes.py: a clipped
    accelerometer feeds back into a loop that a missed deadline can push into a limit cycle)."""
    path = tmp_path / "scenario.toml"
    path.write_text(f"""
[run]
duration_s = 3.0
[plant]
road = "bump"
[controller]
law = "fapismc-designed"
force_limit_n = 2400.0
[link.bus]
port = {port}
{extra}""")
    return path


def iso_c_scenario(tmp_path, port, law="lqr-comfort", duration=4.0, extra=""):
    """ISO C with a law whose forces stay far from any limit (a spoofed force stands out)."""
    path = tmp_path / "scenario.toml"
    path.write_text(f"""
[run]
duration_s = {duration}
[plant]
road = "iso8608:C"
[controller]
law = "{law}"
[link.bus]
port = {port}
{extra}""")
    return path


def rig(tmp_path, *args, name="run", timeout=180, **popen):
    out = tmp_path / name
    r = subprocess.run(HIL + ["rig", "--quiet", "--out", str(out), *args], cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout, **popen)
    return r, out


def metrics(out):
    return json.loads((out / "metrics.json").read_text())


def wait_for(predicate, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def rig_running(out):
    """The run has begun: the CAN log's tail holds a ForceCommand in mode active (the wait
    phase's are in mode wait), so both nodes are up and exchanging the run's frames."""
    log = out / "can.log"
    try:
        with log.open("rb") as f:
            f.seek(max(log.stat().st_size - 8192, 0))
            tail = f.read().decode(errors="replace")
    except OSError:
        return False
    return any(_payload(line.split()[2]).startswith("101#") and _payload(line.split()[2])[13:14]
               == "2" for line in tail.splitlines()[1:-1] if len(line.split()) >= 3)


def _payload(frame):
    """ID#DATA of a candump frame, a CAN FD one's (ID##<flags>DATA) included."""
    fid, _, data = frame.partition("#")
    return f"{fid}#{data[2:] if data.startswith('#') else data}"


def start_rig(tmp_path, duration, port=PORT, name="run", wait=True, extra=""):
    out = tmp_path / name
    proc = subprocess.Popen(HIL + ["rig", "--quiet", "--scenario",
                                   str(scenario_file(tmp_path, extra, port=port)),
                                   "--duration", str(duration), "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if wait:
        assert wait_for(lambda: rig_running(out)), "rig never ran"
    return proc, out


def parse_log(path):
    frames = []
    for line in path.read_text().splitlines():
        _, _, frame = line.split()[:3]
        fid, data = frame.split("#", 1)
        data = data[2:] if data.startswith("#") else data       # ID##<flags><data>: CAN FD
        frames.append((int(fid, 16), bytes.fromhex(data) if data != "R" else b""))
    return frames


def node_pid(out, which):
    """The pid of a node of the run in `out`, from /proc."""
    for pid in os.listdir("/proc"):
        if pid.isdigit() and str(out) in _cmdline(pid) and f"nodes {which}" in _cmdline(pid):
            return int(pid)
    raise AssertionError(f"no {which} node of {out} running")


def _cmdline(pid):
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


class _ThirdParty:
    """A party of its own on the rig's bus (the tool slot of hil_udp), working from a thread
    once the rig runs; a context manager that joins it and closes its bus."""

    def __init__(self, port, out):
        from suspension_hil.can.bus import BusConfig, open_bus
        codec()         # loaded now (0.6 s here): a first answer that waited on it came late,
        #                 and the backlog went out as a burst no attacker means to send
        self.bus = open_bus(BusConfig("hil_udp", port=port, sender="tool"))
        self.port, self.out = port, out
        self.sent = 0
        self.done = threading.Event()            # the rig has ended: stop, whatever is left
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        raise NotImplementedError

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.done.set()
        self.thread.join(120)
        self.bus.shutdown()


class Injector(_ThirdParty):
    """Frames (or raw datagrams: `make` returns bytes) sent on the rig's bus once it runs:
    `count` of them at `rate_hz`, `burst` back to back per tick. `make(k)` builds frame k
    beforehand, so that the sending keeps its rate."""

    def __init__(self, port, make, rate_hz, count, out, burst=1):
        super().__init__(port, out)
        self.make, self.rate, self.count, self.burst = make, rate_hz, count, burst

    def _run(self):
        assert wait_for(lambda: rig_running(self.out))
        items = [self.make(k) for k in range(self.count)]
        for item in items:
            if isinstance(item, bytes):
                send_raw(item, self.port)
            else:
                self.bus.send(item)
            self.sent += 1
            if self.sent % self.burst == 0:
                time.sleep(self.burst / self.rate)


class Follower(_ThirdParty):
    """A spoofer that listens to the bus and answers what it hears: `answer(msg)` returns a
    frame (or a list of frames) to send at once, or None; it stops after `count` answers.
    `early`: it starts as soon as the bus has frames, in the plant's wait phase."""

    def __init__(self, port, out, answer, count, early=False):
        super().__init__(port, out)
        self.answer, self.count, self.early = answer, count, early

    def _run(self):
        started = (lambda: (self.out / "can.log").is_file()) if self.early else \
            (lambda: rig_running(self.out))
        assert wait_for(started)
        while self.bus.recv(0) is not None:        # what came before: it follows from now on
            pass
        end = time.monotonic() + 30
        while self.sent < self.count and time.monotonic() < end and not self.done.is_set():
            msg = self.bus.recv(0.1)
            spoof = self.answer(msg) if msg is not None else None
            if spoof is not None:
                for one in spoof if isinstance(spoof, list) else [spoof]:
                    self.bus.send(one)
                self.sent += 1


@functools.cache
def _raw_socket():
    import socket
    from suspension_hil.can.lean import multicast_interface
    index = multicast_interface()
    raw = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
    raw.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
    raw.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, index)
    return raw, index


def send_raw(payload: bytes, port: int) -> None:
    """A datagram that is no frame, to the tool's group of the rig's bus."""
    from suspension_hil.can.bus import LOOPBACK_GROUP
    from suspension_hil.can.lean import group_of
    raw, index = _raw_socket()
    raw.sendto(payload, (group_of(LOOPBACK_GROUP, "tool"), port, 0, index))


@functools.cache
def codec():
    from suspension_hil.can.codec import Codec
    from suspension_hil.dbc import SUSPENSION_DBC
    return Codec.from_file(SUSPENSION_DBC)


def frame(name, values, counter=None, corrupt=False):
    """A frame of the contract as a third party would make it: its counter given or the
    codec's own, its CRC right unless `corrupt`."""
    import can
    c = codec()
    if counter is not None:
        c._by_name[name].counter = counter
    enc = c.encode(name, values)
    data = bytearray(enc.data)
    if corrupt:
        data[0] ^= 0x5A
    return can.Message(arbitration_id=enc.frame_id, data=bytes(data), is_extended_id=False)


# rig vs hil sim is compared only on a quiet run: a stall of a few tens of ms while the bump
# passes changes the force's RMS by tens of per cent (seen in CI at 0.2 % misses)
MISS_BOUND = 0.02         # fewer misses than this
MISS_STREAK = 5           # and none longer in a row than the monitor's 5-cycle timeout
QUIET_TRIES = 5           # runs tried for a quiet one: this host stalls for seconds at times


def miss_rate(m) -> float:
    t = m["timing"]
    return t["plant_deadline_misses"] / t["plant_loop"]["cycles"]


def longest_miss_streak(out) -> int:
    import numpy as np
    miss = np.load(out / "plant_trace.npz")["deadline_miss"] > 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], miss.astype(int), [0]])))
    return int((edges[1::2] - edges[::2]).max()) if edges.size else 0


def quiet(m, streak) -> bool:
    return miss_rate(m) < MISS_BOUND and streak <= MISS_STREAK


def quiet_run(run_once):
    """`run_once(k)` -> (metrics, run folder), tried until a run is quiet (QUIET_TRIES at most);
    the last run's metrics and folder, and what each try missed (for the assertion's message)."""
    tries = []
    while not tries or (not quiet(*tries[-1][1:]) and len(tries) < QUIET_TRIES):
        m, out = run_once(len(tries))
        tries.append((out, m, longest_miss_streak(out)))
    out, m, streak = tries[-1]
    said = [f"{100 * miss_rate(x):.2f} % missed, {k} in a row" for _, x, k in tries]
    return m, out, quiet(m, streak), said

