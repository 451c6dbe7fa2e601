"""The real SocketCAN path, in the VM that tools/vcan-vm boots (this machine's kernel has no
CAN): `hil rig` on socketcan/vcan0 with `candump -l vcan0` beside it; the FMU plant on a user's
DBC (examples/fmu-plant) against the skyhook ECU on vcan0, its candump log decoded with that
DBC and replayed into the plant on the host; a SecOC rig on CAN FD secured PDUs; and the
transport contract suite on socketcan. The emulated machine is ~13x slower, so the rig runs at 50 Hz there; its
physics are still checked against `hil sim` at the same rate. Never skipped: when the VM cannot
be set up, these tests fail with the tool's message."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.fmu.build import build_fmu, quarter_car_spec

pytestmark = pytest.mark.vm

ROOT = Path(__file__).resolve().parents[1]
VM = ROOT / "tools" / "vcan-vm"
RATE_HZ, DURATION_S = 50, 4
EXAMPLE = ROOT / "examples" / "fmu-plant"


@pytest.fixture(scope="module")
def vm(tmp_path_factory):
    share = tmp_path_factory.mktemp("vcan-vm")
    subprocess.run(["git", "init", "-q", str(share)], check=True)   # its files must stay ignored
    hil = Path(sys.prefix) / "bin" / "hil"
    # the emulated machine starts Python ~13x slower (more when the host is loaded): the nodes
    # get minutes to come up and meet, then run in real time; their emulated CPUs halt when
    # idle (an idle poller in the guest would keep a host core busy emulating it for nothing)
    slow = "startup_timeout_s = 900\npeer_timeout_s = 300\n"
    (share / "slow_start.toml").write_text(f"[link]\n{slow}[timing]\nidle = \"os\"\n")
    (share / "secoc.toml").write_text(f"[link]\n{slow}secoc_key_file = \"{share}/key.hex\"\n"
                                      f"secoc_store_dir = \"{share}/stores\"\n"
                                      "[timing]\nidle = \"os\"\n")
    # the example's FMU plant on chassis.dbc; its messages at the VM's 50 Hz, not the DBC's 1 ms
    fmu = build_fmu(quarter_car_spec(), share / "quarter_car.fmu", "2.0")
    (share / "map.toml").write_text(
        (EXAMPLE / "map.toml").read_text().replace('path = "quarter_car.fmu"', f'path = "{fmu}"')
        .replace('counter = "SensCnt"', 'counter = "SensCnt"\ncycle_ms = 20.0')
        .replace('counter = "DemCnt"', 'counter = "DemCnt"\ncycle_ms = 20.0'))
    ecu = ROOT / "examples" / "external-ecu" / "skyhook_ecu.py"
    # what a machine that has run the rig before holds, filled here on the host (the VM's HOME
    # is new at each boot, and designing or building a font cache there takes minutes): the
    # designs of the VM's runs, matplotlib's font cache, the project's bytecode
    cache, mpl = share / "designs", share / "mpl"
    env = {**os.environ, "SUSPENSION_HIL_CACHE": str(cache), "MPLCONFIGDIR": str(mpl)}
    subprocess.run([str(hil), "sim", "--scenario", str(share / "slow_start.toml"), "--rate",
                    str(RATE_HZ), "--duration", str(DURATION_S), "--controller", "lqr-comfort",
                    "--road", "bump"], env=env, check=True, capture_output=True, timeout=600)
    subprocess.run([sys.executable, "-c", "import matplotlib.pyplot"], env=env, check=True,
                   timeout=600)
    # the SecOC rig's key and stores, made here too (cryptography's import alone takes the
    # emulated machine some 30 s; the key is a file the run reads, wherever it was made)
    subprocess.run([str(hil), "secoc", "init", str(share / "key.hex"), "--store-dir",
                    str(share / "stores")], env=env, check=True, capture_output=True,
                   timeout=600)
    subprocess.run([sys.executable, "-m", "compileall", "-q", "suspension_hil", "plant_rt",
                    "controller_rt", "tests"], cwd=ROOT, check=True, capture_output=True,
                   timeout=600)
    # no numba compilation in the emulated machine (minutes there, and nothing to cache it in):
    # the rig's hil sim reference of 200 cycles runs its kernel as plain Python
    (share / "vm.sh").write_text(f"""
export NUMBA_DISABLE_JIT=1 SUSPENSION_HIL_CACHE={cache} MPLCONFIGDIR={mpl}
cd {share}
phase() {{ echo "$1 $(cat /proc/uptime | cut -d' ' -f1)" >> {share}/phases; }}
phase rig
candump -l vcan0 & CD=$!
{hil} rig --scenario slow_start.toml -i socketcan -c vcan0 --rate {RATE_HZ} \\
    --duration {DURATION_S} --controller lqr-comfort \\
    --road bump --no-trace --quiet --out rig > rig.out 2>&1
echo $? > rig.status
sleep 0.5; kill -INT $CD; wait $CD
phase fmu
mkdir -p fmu; cd fmu
candump -l vcan0 & CD=$!
{sys.executable} {ecu} --dbc {EXAMPLE / "chassis.dbc"} --interface socketcan --channel vcan0 \
    --sensor ChassisSensors:BodyAccel --command DamperDemand:ForceDemand --echo '' \
    --set DemandMode=1 --status '' --plant-status '' --wait-s 900 > ecu.out 2>&1 & ECU=$!
{hil} rig --scenario {share}/slow_start.toml -i socketcan -c vcan0 --rate {RATE_HZ} \
    --duration {DURATION_S} --road bump --dbc {EXAMPLE / "chassis.dbc"} --map {share}/map.toml \
    --controller external --no-trace --quiet --out rig > rig.out 2>&1
echo $? > rig.status
wait $ECU
sleep 0.5; kill -INT $CD; wait $CD
cd {share}
phase secoc
mkdir -p secoc; cd secoc
candump -l vcan0 & CD=$!
{hil} rig --scenario {share}/secoc.toml -i socketcan -c vcan0 --rate {RATE_HZ} \
    --duration {DURATION_S} --controller lqr-comfort --road bump --no-trace --quiet \
    --out rig > rig.out 2>&1
echo $? > rig.status
sleep 0.5; kill -INT $CD; wait $CD
cd {ROOT}
phase transport
{sys.executable} -m pytest -v -p no:cacheprovider -p no:hypothesispytest --assert=plain \\
    tests/test_transport.py --transports socketcan -m vm > {share}/transport.out 2>&1
echo $? > {share}/transport.status
phase end
""")
    r = subprocess.run([str(VM), "--share", str(share), "--timeout", "1200", "--",
                        "sh", str(share / "vm.sh")], capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, f"vcan-vm failed ({r.returncode}):\n{r.stdout}\n{r.stderr}"
    print(r.stderr.strip().splitlines()[-1])
    if (share / "phases").exists():      # seconds of the VM's uptime at each phase's start
        print("vcan-vm phases:", (share / "phases").read_text().replace("\n", "; "))
    return share


def test_rig_on_socketcan_vcan0_matches_hil_sim(vm):
    assert (vm / "rig.status").read_text().strip() == "0", (vm / "rig.out").read_text()
    m = json.loads((vm / "rig/metrics.json").read_text())
    assert m["transport"] == {"interface": "socketcan", "channel": "vcan0"}
    assert m["complete"] and m["exit_codes"] == {"controller": 0, "plant": 0}
    t = m["timing"]
    miss_rate = t["plant_deadline_misses"] / t["plant_loop"]["cycles"]
    # the emulated machine is ~13x slower: 1-3 % of its 50 Hz deadlines go by on a quiet host
    assert miss_rate < 0.05, ("too many misses in the VM to compare with hil sim", t)
    for key, diff in m["rig_vs_sim"].items():
        assert abs(diff) <= 0.05, (key, diff, miss_rate)


def test_the_fmu_plant_on_a_users_dbc_runs_on_vcan0_against_an_ecu(vm):
    """examples/fmu-plant in the VM: the quarter car FMU mapped to chassis.dbc, the skyhook ECU
    on vcan0; candump's log holds both messages with continuous E2E counters, decodes with
    chassis.dbc, and the recorded ECU fed into the plant again gives its frames back."""
    import cantools
    rig = vm / "fmu"
    assert (rig / "rig.status").read_text().strip() == "0", (
        (rig / "rig.out").read_text(), (rig / "ecu.out").read_text())
    m = json.loads((rig / "rig/metrics.json").read_text())
    assert m["transport"] == {"interface": "socketcan", "channel": "vcan0"}
    assert m["complete"] and m["fmu"]["fmi_version"] == "2.0"
    assert m["bus"]["log"]["verdict"] == "complete", m["bus"]["log"]
    db = cantools.database.load_file(str(EXAMPLE / "chassis.dbc"))
    (log,) = rig.glob("candump-*.log")
    frames = [line.split()[2].split("#") for line in log.read_text().splitlines()]
    for name, counter in (("ChassisSensors", "SensCnt"), ("DamperDemand", "DemCnt")):
        msg = db.get_message_by_name(name)
        counters = [msg.decode(bytes.fromhex(d))[counter] for f, d in frames
                    if int(f, 16) == msg.frame_id]
        assert len(counters) >= RATE_HZ * DURATION_S, name
        assert np.all(np.diff(counters) % 15 == 1), name
    r = subprocess.run([sys.executable, "-m", "suspension_hil.cli", "replay",
                        str(rig / "rig/can.log"), "--tolerance", "0"], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr


def test_a_secoc_rig_runs_on_can_fd_secured_pdus_on_vcan0(vm):
    """With a key the rig's frames are 16-byte CAN FD secured PDUs; vcan0 (MTU 72) carries them:
    the run is clean, each node locked on the other's trip, candump logs only FD frames."""
    folder = vm / "secoc"
    assert (folder / "rig.status").read_text().strip() == "0", (folder / "rig.out").read_text()
    m = json.loads((folder / "rig/metrics.json").read_text())
    assert m["transport"] == {"interface": "socketcan", "channel": "vcan0", "fd": "True"}
    assert m["link_verdict"]["verdict"] == "clean", m["link_verdict"]
    plant, ctrl = m["link"]["plant"]["secoc"], m["link"]["controller"]["secoc"]
    assert plant["peer_trips"] == {"CONTROLLER": ctrl["trip"]}
    assert ctrl["peer_trips"] == {"PLANT": plant["trip"]}
    (dump,) = folder.glob("candump-*.log")
    frames = [line.split()[2] for line in dump.read_text().splitlines() if line.strip()]
    assert len(frames) >= 2 * RATE_HZ * DURATION_S
    assert all("##" in f and len(f.split("##")[1]) == 1 + 32 for f in frames), frames[:3]


def test_the_vms_working_files_stay_out_of_git(vm):
    r = subprocess.run(["git", "-C", str(vm), "check-ignore", "-q", ".vcan-vm/out"])
    assert r.returncode == 0, "tools/vcan-vm's folder is not ignored by git"


def test_candump_log_decodes_with_every_frame_type_and_continuous_counters(vm):
    logs = list(vm.glob("candump-*.log"))
    assert len(logs) == 1
    r = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                        str(SUSPENSION_DBC)], stdin=logs[0].open(), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for name in ("SensorFrame(", "ForceCommand(", "PlantStatus(", "ControllerStatus("):
        assert name in r.stdout, name
    assert "CmdMode: active" in r.stdout and "PlantMode: active" in r.stdout   # value tables
    frames = []
    for line in logs[0].read_text().splitlines():
        fid, data = line.split()[2].split("#")
        frames.append((int(fid, 16), bytes.fromhex(data)))
    for fid in (0x100, 0x101):
        counters = [d[1] & 0x0F for f, d in frames if f == fid]
        assert len(counters) >= RATE_HZ * DURATION_S
        assert np.all(np.diff(counters) % 15 == 1), hex(fid)


def test_transport_contract_suite_passes_on_socketcan(vm):
    out = (vm / "transport.out").read_text()
    assert (vm / "transport.status").read_text().strip() == "0", out
    assert "5 passed" in out and "on: socketcan" in out, out   # 4 contract tests, dlc x2


def test_a_vm_that_cannot_be_set_up_fails_clearly(tmp_path):
    env = {**os.environ, "VCAN_VM_QEMU": "/nonexistent/qemu-system-x86_64"}
    r = subprocess.run([str(VM), "--share", str(tmp_path), "--", "true"], env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 2
    assert "cannot set up the VM" in r.stderr and "qemu" in r.stderr
