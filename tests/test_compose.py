"""docker-compose.yml without Docker: its structure, the Dockerfile's sources, and the very
commands of its services run here as processes (the viewer first, then the two nodes), so they
are known to work; the nodes stream into the viewer and write their recordings."""
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import yaml

import pytest

pytestmark = pytest.mark.rig

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_services_share_the_host_network_and_build_this_repository():
    services = COMPOSE["services"]
    assert set(services) == {"rerun", "plant", "controller"}
    for name, s in services.items():
        assert s["network_mode"] == "host" and s["build"] == "."
    for name in ("plant", "controller"):
        assert services[name]["command"][:4] == ["python", "-m", "suspension_hil.rig.nodes", name]
    viewer = services["rerun"]["command"][-1]
    assert "--bind 127.0.0.1" in viewer and "analytics disable" in viewer
    for line in (ROOT / "Dockerfile").read_text().splitlines():
        if line.startswith("COPY "):
            for src in line.split()[1:-1]:
                assert (ROOT / src).exists(), src


def _python(cmd):
    return [sys.executable if c == "python" else c for c in cmd]


def test_the_services_commands_run_the_rig(tmp_path):
    viewer_cmd = COMPOSE["services"]["rerun"]["command"][-1].replace("python", sys.executable)
    viewer = subprocess.Popen(["sh", "-c", viewer_cmd], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", 9876), timeout=1).close()
                break
            except OSError:
                assert viewer.poll() is None, f"the rerun service exited ({viewer.returncode})"
                assert time.monotonic() < deadline, "the rerun service never listened on 9876"
                time.sleep(0.2)
        procs = {}
        for name in ("controller", "plant"):             # the order compose starts them
            cmd = _python(COMPOSE["services"][name]["command"])
            cmd[cmd.index("--out") + 1] = str(tmp_path)  # instead of ./runs/compose
            procs[name] = subprocess.Popen(cmd + ["--duration", "2"], cwd=ROOT,
                                           stderr=subprocess.PIPE, text=True)
        for name, p in procs.items():
            _, err = p.communicate(timeout=120)
            assert p.returncode == 0, (name, err)
    finally:
        os.killpg(viewer.pid, signal.SIGTERM)        # the shell, the wrapper and the binary
        viewer.wait(20)
    plant = json.loads((tmp_path / "plant.json").read_text())
    ctrl = json.loads((tmp_path / "controller.json").read_text())
    assert plant["cycles"] == 2000 and plant["stopped_by"] == "end of run"
    assert ctrl["frames_answered"] >= 2000 and ctrl["stopped_by"] == "peer stopped"
    assert (tmp_path / "plant.rrd").stat().st_size > 10_000
    assert (tmp_path / "controller.rrd").stat().st_size > 10_000
