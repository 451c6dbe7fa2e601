"""docker-compose.yml without Docker: its structure, the Dockerfile's sources, and the very
commands of both services run here as two processes, so they are known to work."""
import json
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_both_services_share_the_host_network_and_build_this_repository():
    services = COMPOSE["services"]
    assert set(services) >= {"plant", "controller"}
    for name in ("plant", "controller"):
        s = services[name]
        assert s["network_mode"] == "host" and s["build"] == "."
        assert s["command"][:4] == ["python", "-m", "rig.nodes", name]
    dockerfile = (ROOT / "Dockerfile").read_text().splitlines()
    for line in dockerfile:
        if line.startswith("COPY "):
            for src in line.split()[1:-1]:
                assert (ROOT / src).exists(), src


def test_the_services_commands_run_the_rig(tmp_path):
    procs = {}
    for name in ("controller", "plant"):                 # the order compose starts them
        cmd = list(COMPOSE["services"][name]["command"])
        cmd[0] = sys.executable                          # the image's python
        cmd[cmd.index("--out") + 1] = str(tmp_path)     # instead of ./runs/compose
        procs[name] = subprocess.Popen(cmd + ["--duration", "2"], cwd=ROOT,
                                       stderr=subprocess.PIPE, text=True)
    for name, p in procs.items():
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, (name, err)
    plant = json.loads((tmp_path / "plant.json").read_text())
    ctrl = json.loads((tmp_path / "controller.json").read_text())
    assert plant["cycles"] == 2000 and plant["stopped_by"] == "end of run"
    assert ctrl["frames_answered"] >= 2000 and ctrl["stopped_by"] == "plant stopped"
