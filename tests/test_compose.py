"""docker-compose.yml for real, as a user without an image registry runs it: the base image made
from Debian's packages (tools/base-image), the packages from a wheelhouse built on the host
(tools/wheelhouse), the image built and the compose file brought up by Docker Compose against
podman's API (tools/compose-podman). Both nodes run a short scenario in containers of their own
over the host's bus, a listener on the host decodes their frames with the DBC, the viewer
listens on 127.0.0.1 only, and `down` leaves no container behind."""
import csv
import json
import os
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import cantools
import yaml

import pytest

from helpers.rig import PORT, wait_for

pytestmark = pytest.mark.container

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
DBC = cantools.database.load_file(str(ROOT / "dbc" / "suspension.dbc"))
VIEWER_PORTS = (9876, 9090)


def test_services_share_the_host_network_and_build_this_repository():
    services = COMPOSE["services"]
    assert set(services) == {"rerun", "plant", "controller", "dask-scheduler", "dask-worker",
                             "campaign"}
    assert {n for n, s in services.items() if s.get("profiles") == ["dask"]} == \
        {"dask-scheduler", "dask-worker", "campaign"}     # a plain `up` is the rig alone
    for s in services.values():
        assert s["network_mode"] == "host" and s["build"]["context"] == "."
        assert set(s["build"]["args"]) == {"BASE_IMAGE", "PACKAGE_SOURCE"}
    for name in ("plant", "controller"):
        assert services[name]["command"][:4] == ["python", "-m", "suspension_hil.rig.nodes", name]
    viewer = services["rerun"]["command"][-1]
    assert "--bind 127.0.0.1" in viewer and "analytics disable" in viewer
    for line in (ROOT / "Dockerfile").read_text().splitlines():
        if line.startswith("COPY ") and "--from=" not in line:
            for src in line.split()[1:-1]:
                assert (ROOT / src).exists(), src


def _run(cmd, env, timeout=900):
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(cmd)} exited {r.returncode}:\n{r.stdout[-3000:]}\n" \
                              f"{r.stderr[-3000:]}"
    return r.stdout


class Listener:
    """The host's view of the bus: every frame the containers send, decoded with the DBC."""

    def __init__(self, port):
        from suspension_hil.can.bus import BusConfig, open_bus
        self.bus = open_bus(BusConfig("hil_udp", port=port, sender="tool"))
        self.names, self.undecodable, self.peak_force = Counter(), 0, 0.0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self._stop.is_set():
            msg = self.bus.recv(0.2)
            if msg is None:
                continue
            try:
                m = DBC.get_message_by_frame_id(msg.arbitration_id)
                values = m.decode(msg.data)
                self.names[m.name] += 1
                if m.name == "ForceCommand":
                    self.peak_force = max(self.peak_force, abs(values["Force"]))
            except (KeyError, ValueError, cantools.database.DecodeError):
                self.undecodable += 1

    def close(self):
        self._stop.set()
        self.thread.join(10)
        self.bus.shutdown()


LOOPBACK = {"0100007F", "00000000000000000000000001000000"}   # as /proc/net/tcp{,6} write them


def _listeners():
    """(address, port) of every listening TCP socket, from /proc/net (IPv4 and IPv6)."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.rsplit(":", 1)
            if state == "0A":
                found.add((addr, int(p, 16)))
    return found


def _listening(port):
    return {addr for addr, p in _listeners() if p == port}


def _containers(env, project):
    ids = _run(["podman", "ps", "-a", "-q", "--filter",
                f"label=com.docker.compose.project={project}"], env).split()
    return {c["Config"]["Labels"]["com.docker.compose.service"]: c
            for c in json.loads(_run(["podman", "inspect", *ids], env))} if ids else {}


@pytest.fixture(scope="module")
def image():
    """The image, built as where no registry is reachable; the environment that built it."""
    env = dict(os.environ, HIL_PACKAGE_SOURCE="wheelhouse")
    t = time.monotonic()
    env["HIL_BASE_IMAGE"] = _run(["bash", "tools/base-image"], env).split()[-1]
    _run(["bash", "tools/wheelhouse"], env)
    took = {"base image and wheelhouse": time.monotonic() - t}
    t = time.monotonic()
    _run(["bash", "tools/compose-podman", "build", "plant"], env)   # one image for all services
    took["build"] = time.monotonic() - t
    print("compose image took", {k: f"{v:.0f} s" for k, v in took.items()})
    return env


def _udp6():
    """The host's IPv6 UDP counters (/proc/net/snmp6): how many datagrams the kernel took
    in, and dropped for want of buffer or memory."""
    try:
        rows = Path("/proc/net/snmp6").read_text().split("\n")
    except OSError:
        return {}
    return {k: int(v) for k, v in (r.split() for r in rows if r.startswith("Udp6"))}


def _link_summary(reports, udp_before=None):
    """What each node said of its run and link, and the host's UDP drops meanwhile, for a
    failure's message."""
    after = _udp6()
    udp = {k: v - (udp_before or {}).get(k, 0) for k, v in after.items()
           if k in ("Udp6InDatagrams", "Udp6InErrors", "Udp6RcvbufErrors", "Udp6MemErrors")}
    return {"udp6 during the run": udp} | {n: {"stopped": r.get("stop_detail"), "realtime": r.get("realtime"),
                "discarded_before_ready": r.get("discarded_before_ready"),
                "sent": r["link"].get("sent"), "transport": r["link"].get("transport"),
                "received": {m: v.get("frames") for m, v in r["link"]["received"].items()
                             if "frames" in v}}
            for n, r in reports.items()}


def test_compose_up_runs_both_nodes_in_containers_over_the_hosts_bus(image, tmp_path):
    project = f"hiltest{os.getpid()}"
    runs = tmp_path / "runs"
    runs.mkdir()
    scenario = (ROOT / "scenarios" / "rig_iso_c.toml").read_text()
    scenario = scenario.replace("duration_s = 10.0", "duration_s = 3.0")
    (runs / "scenario.toml").write_text(scenario + f"\n[link.bus]\nport = {PORT}\n")
    env = dict(image, HIL_RUNS=str(runs), HIL_SCENARIO="runs/scenario.toml")
    compose = ["bash", "tools/compose-podman", "-p", project]
    took = {}
    before = _listeners()
    udp_before = _udp6()
    listener = Listener(PORT)
    t = time.monotonic()
    try:
        _run(compose + ["up", "-d"], env)
        # the viewer's two ports, on loopback only, while the rig runs
        assert wait_for(lambda: all(_listening(p) for p in VIEWER_PORTS), 120), \
            "the rerun service never listened"
        listening = {p: _listening(p) for p in VIEWER_PORTS}
        opened = _listeners() - before
        for name in ("plant", "controller"):
            _run(["podman", "wait", f"{project}_{name}_1"], env, timeout=300)
        took["up to both nodes done"] = time.monotonic() - t
        containers = _containers(env, project)
        logs = {n: _run(["podman", "logs", c["Id"]], env) for n, c in containers.items()}
    finally:
        listener.close()
        _run(compose + ["down"], env)
    left = _containers(env, project)
    print("compose test took", {k: f"{v:.0f} s" for k, v in took.items()})

    for port, addrs in listening.items():       # 127.0.0.1 as /proc/net/tcp writes it
        assert addrs == {"0100007F"}, (port, addrs)
    assert {(a, p) for a, p in opened if a not in LOOPBACK} == set(), opened
    assert set(containers) == {"rerun", "plant", "controller"}
    assert len({c["Id"] for c in containers.values()}) == 3
    out = runs / "compose"
    reports = {n: json.loads(p.read_text()) for n in ("plant", "controller")
               if (p := out / f"{n}.json").is_file()}
    for name in ("plant", "controller"):
        c = containers[name]
        assert c["State"]["ExitCode"] == 0, (name, logs[name][-2000:],
                                             _link_summary(reports, udp_before))
        assert c["Config"]["Cmd"][3] == name and c["HostConfig"]["NetworkMode"] == "host"
    plant, ctrl = reports["plant"], reports["controller"]
    # the image carries numba's cache: neither node compiled (20 s here, each) as it started
    assert plant["compiled_code"]["compiled"] == ctrl["compiled_code"]["compiled"] == 0, \
        (plant["compiled_code"], ctrl["compiled_code"])
    assert plant["compiled_code"]["loaded"] > 0 and ctrl["compiled_code"]["loaded"] > 0
    assert plant["cycles"] == 3000 and plant["stopped_by"] == "end of run"
    assert ctrl["frames_answered"] >= 2990 and ctrl["stopped_by"] == "peer stopped", \
        _link_summary(reports, udp_before)
    if Path("/sys/fs/cgroup/cpu/cpu.rt_runtime_us").exists() and os.geteuid() == 0:
        # tools/compose-podman gave the containers a real-time budget: the loops got SCHED_FIFO
        assert plant["realtime"]["sched_fifo"] and ctrl["realtime"]["sched_fifo"]
        # each knows its share, and the controller's poll keeps to half of it
        assert plant["realtime"]["rt_share"] == ctrl["realtime"]["rt_share"] == 0.45
        assert "poll_us 300 capped to 225" in " ".join(ctrl["realtime"]["notes"])
    for name in ("plant", "controller"):
        assert (out / f"{name}.rrd").stat().st_size > 10_000
        assert (out / f"{name}_trace.npz").is_file()
    # the host heard both containers on its bus, every frame a frame of the contract
    heard = listener.names
    assert listener.undecodable == 0
    assert heard["SensorFrame"] >= 2990 and heard["ForceCommand"] >= 2990, heard
    assert heard["PlantStatus"] > 0 and heard["ControllerStatus"] > 0, heard
    assert 10 < listener.peak_force <= 3000        # the active law acted, within its limit
    assert left == {}, f"containers left after down: {sorted(left)}"


def test_the_dask_profile_runs_a_campaign_with_the_local_executors_table(image, tmp_path):
    """`up dask-scheduler dask-worker campaign` with the dask profile: a scheduler and two
    worker processes in containers, the campaign service's table against the same spec run
    here with local processes, row by row; everything they listen on is loopback."""
    from suspension_hil.campaign import run as runner, spec
    project = f"dasktest{os.getpid()}"
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "campaign.toml").write_text(CAMPAIGN)
    env = dict(image, HIL_RUNS=str(runs), HIL_CAMPAIGN="runs/campaign.toml")
    compose = ["bash", "tools/compose-podman", "-p", project, "--profile", "dask"]
    before = _listeners()
    try:
        _run(compose + ["up", "-d", "dask-scheduler", "dask-worker", "campaign"], env)
        code = _run(["podman", "wait", f"{project}_campaign_1"], env, timeout=600).strip()
        opened = _listeners() - before
        containers = _containers(env, project)
        log = _run(["podman", "logs", f"{project}_campaign_1"], env)
    finally:
        _run(compose + ["down"], env)
    assert code == "0", log[-3000:]
    assert set(containers) == {"dask-scheduler", "dask-worker", "campaign"}
    assert ("0100007F", 8786) in opened
    assert {(a, p) for a, p in opened if a not in LOOPBACK} == set(), opened
    assert _containers(env, project) == {}
    with open(runs / "campaign" / "campaign.csv") as fh:
        table = list(csv.DictReader(fh))
    here = spec.load(_spec_here(tmp_path))
    local = runner.run(here, tmp_path / "local", workers=2)["rows"]
    assert [r["key"] for r in table] == [r["key"] for r in local]
    for row, ref in zip(table, local):
        for name, value in ref["metrics"].items():
            assert float(row[name]) == pytest.approx(value, rel=1e-9, nan_ok=True), name


CAMPAIGN = """
[campaign]
base = "../scenarios/rig_iso_c.toml"
duration_s = 2.0
seeds = 2
[grid]
controller = ["passive", "fapismc-designed"]
road_class = ["B", "C"]
"""


def _spec_here(tmp_path):
    """The same spec beside this checkout's scenarios, for the local run."""
    path = tmp_path / "here.toml"
    path.write_text(CAMPAIGN.replace("../scenarios", str(ROOT / "scenarios")))
    return path
