"""SecOC live (issue 26): a keyed rig on CAN FD secured PDUs runs clean and replays exactly; an
earlier run's frames replayed right after the live ones, on ForceCommand and on SensorFrame,
never act; a second keyed rig on the same bus is another rig's to both nodes of the first; a
lost freshness store stops `hil rig` before anything starts. Each is two node processes and the
launcher, the attacker a third party on the bus."""
import json
import subprocess

import pytest

from suspension_hil.can.secoc import init_stores, load_keys
from tests.helpers.rig import (HIL, PORT, ROOT, Follower, iso_c_scenario, longest_miss_streak,
                               metrics, parse_log, quiet, rig, scenario_file, start_rig)

pytestmark = pytest.mark.rig
KEY = bytes(range(16))


@pytest.fixture
def keyed(tmp_path):
    """A key file and both nodes' freshness stores; the [link] lines that name them."""
    key = tmp_path / "key.hex"
    key.write_text(KEY.hex())
    key.chmod(0o600)
    init_stores(load_keys(str(key)), tmp_path / "stores")
    return (f'[link]\nsecoc_key_file = "{key}"\nsecoc_store_dir = "{tmp_path / "stores"}"\n')


def _counts(m, node, message):
    return m["link"][node]["received"][message]


def test_a_keyed_rig_runs_clean_on_secured_pdus_and_replays_exactly(tmp_path, keyed):
    r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, keyed, port=PORT + 120)),
                 "--no-trace")
    assert r.returncode == 0, r.stderr[-2000:]
    m = metrics(out)
    assert m["link_verdict"]["verdict"] == "clean" and m["failure"] is None
    lines = (out / "can.log").read_text().split()[2::3]
    assert lines and all("##1" in f and len(f.split("##1")[1]) == 32 for f in lines), lines[:3]
    plant, ctrl = m["link"]["plant"]["secoc"], m["link"]["controller"]["secoc"]
    assert plant["peer_trips"] == {"CONTROLLER": ctrl["trip"]}
    assert ctrl["peer_trips"] == {"PLANT": plant["trip"]}
    for node, message in (("plant", "ForceCommand"), ("controller", "SensorFrame")):
        c = _counts(m, node, message)
        assert c["accepted"] == c["frames"] and not c["bad_mac"] and not c["not_fresh"], c
    assert "**SecOC:** every frame a 16-byte CAN FD secured PDU" in (out / "report.md").read_text()
    replay = subprocess.run(HIL + ["replay", str(out / "can.log"), "--tolerance", "0"],
                            cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert replay.returncode == 0, (replay.stdout[-2000:], replay.stderr[-2000:])
    assert "recorded commands identical" in replay.stdout and "SecOC run" in replay.stderr


def _recorded(out, frame_id):
    """A run's frames of one ID from its can.log, as a third party would resend them."""
    import can
    return [can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_fd=True,
                        bitrate_switch=True)
            for fid, data in parse_log(out / "can.log") if fid == frame_id]


def test_an_earlier_runs_frames_replayed_after_the_live_ones_never_act(tmp_path, keyed):
    """The attack that passed before: a recording of an earlier run with the same key, each
    frame sent right after the live one it follows (its freshness one on). Run 2's nodes take
    none of them, on ForceCommand (the plant) and on SensorFrame (the controller); every
    genuine frame is taken; the run is within its bounds of `hil sim` and fails as
    compromised, since someone sent frames no node of this run made."""
    port = PORT + 121
    r, first = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, keyed, port=port)),
                   "--no-trace", name="first")
    assert r.returncode == 0, r.stderr[-2000:]
    old = {0x101: _recorded(first, 0x101), 0x100: _recorded(first, 0x100)}
    sent = {0x101: 0, 0x100: 0}

    def replay_next(msg):
        if msg.arbitration_id not in old or len(msg.data) != 16:
            return None
        frames = old[msg.arbitration_id]
        k = sent[msg.arbitration_id] + 400          # run 1's frames of the same moment
        if k >= len(frames):
            return None
        sent[msg.arbitration_id] += 1
        return frames[k]
    out = tmp_path / "second"
    with Follower(port, out, replay_next, 5000):
        r, out = rig(tmp_path, "--scenario", str(scenario_file(tmp_path, keyed, port=port)),
                     "--no-trace", name="second")
    m = metrics(out)
    assert sent[0x101] > 500 and sent[0x100] > 500, sent
    for node, message, fid in (("plant", "ForceCommand", 0x101),
                               ("controller", "SensorFrame", 0x100)):
        c = _counts(m, node, message)
        peer_sent = m["link"]["controller" if node == "plant" else "plant"]["sent"][message]
        assert c["not_fresh"] >= 0.9 * sent[fid], (c, sent)
        assert c["accepted"] <= peer_sent and c["bad_mac"] == 0, (c, peer_sent)
    assert m["link_verdict"]["verdict"] == "compromised: second sender", m["link_verdict"]
    assert r.returncode == 1 and "Traceback" not in r.stderr
    diff = m["rig_vs_sim"]
    # nothing the attacker sent acted (the counts above), so the physics are hil sim's, on a
    # quiet run: a host stall during the bump moves the force RMS by tens of per cent (CI saw
    # +31 %), which retrying a two-rig attack to find a quiet one would not be worth
    if quiet(m, longest_miss_streak(out)):
        assert abs(diff["body_acc_rms"]) < 0.1 and abs(diff["force_rms"]) < 0.1, diff


def test_a_second_keyed_rig_on_the_bus_is_another_rigs_to_both_nodes_of_the_first(tmp_path,
                                                                                keyed):
    """Two rigs with one key and one freshness store: the second starts while the first runs.
    Its nodes' trips are later than those the first rig's nodes locked on, so they are
    another rig's (`other_rig`) and the first rig holds its fail-safe and degraded state; the
    first rig's frames are spent for the second (`not_fresh`: its floors were raised when the
    first rig locked). Neither takes a frame of the other; both runs fail as compromised."""
    port = PORT + 122
    first, out1 = start_rig(tmp_path, 8, port=port, name="first", extra=keyed)
    second, out2 = start_rig(tmp_path, 3, port=port, name="second", wait=False, extra=keyed)
    results = {}
    for name, proc, out in (("first", first, out1), ("second", second, out2)):
        _, err = proc.communicate(timeout=180)
        results[name] = metrics(out)
        assert proc.returncode == 1 and "Traceback" not in err, (name, err[-2000:])
        assert results[name]["link_verdict"]["verdict"] == "compromised: second sender"
    m = results["first"]
    for node, message in (("plant", "ForceCommand"), ("controller", "SensorFrame")):
        c = _counts(m, node, message)
        peer = m["link"]["controller" if node == "plant" else "plant"]
        assert c["other_rig"] > 0 and c["accepted"] <= peer["sent"][message], c
    for node in ("plant", "controller"):
        report = json.loads((out1 / f"{node}.json").read_text())
        assert "another rig's frames of" in json.dumps(report["events"]), node
    second_counts = [_counts(results["second"], n, msg)["not_fresh"]
                     for n, msg in (("plant", "ForceCommand"), ("controller", "SensorFrame"))]
    assert all(n > 0 for n in second_counts), second_counts


def test_a_lost_freshness_store_stops_hil_rig_before_anything_starts(tmp_path, keyed):
    for store in (tmp_path / "stores").glob("*.PLANT.json"):
        store.unlink()
    out = tmp_path / "run"
    r = subprocess.run(HIL + ["rig", "--quiet", "--scenario",
                              str(scenario_file(tmp_path, keyed, port=PORT + 123)),
                              "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "no freshness store for PLANT" in r.stderr, r.stderr
    assert "make a new key" in r.stderr and not out.exists()
    assert KEY.hex() not in r.stderr


def test_forged_frames_on_every_message_never_act_and_spend_no_error_budget(tmp_path, keyed):
    """A forger without the key answers every frame it hears with one of the same message:
    the next counter, the CRC right, as a secured PDU with a made-up MAC, and as a plain
    8-byte frame. Every one that reaches a node is `bad_mac`, on every message either node
    receives; none acts, no monitor loses its validity, the run equals its `hil sim`, and the
    verdict says the bus was disturbed."""
    import can

    from suspension_hil.can.codec import Codec
    from suspension_hil.dbc import SUSPENSION_DBC
    port = PORT + 126
    forger = Codec.from_file(SUSPENSION_DBC, observer=True)
    names = {m.frame_id: m.name for m in forger.db.messages}
    sent = {}

    def forge(msg):
        name = names.get(msg.arbitration_id)
        if name is None or len(msg.data) != 16:
            return None
        forger._by_name[name].counter = ((msg.data[1] & 0x0F) + 1) % 15
        enc = forger.encode(name, {})
        sent[name] = sent.get(name, 0) + 1
        secured = bytes(enc.data) + msg.data[8:12] + bytes(4)   # its freshness, no MAC
        return [can.Message(arbitration_id=enc.frame_id, data=secured, is_extended_id=False,
                            is_fd=True, bitrate_switch=True),
                can.Message(arbitration_id=enc.frame_id, data=enc.data, is_extended_id=False)]
    path = iso_c_scenario(tmp_path, port, "lqr-preview", 3.0,
                          keyed + "[plant.preview]\nenabled = true\n")
    out = tmp_path / "run"
    with Follower(port, out, forge, 3000):
        r, out = rig(tmp_path, "--scenario", str(path), "--no-trace")
    m = metrics(out)
    assert r.returncode == 0, (m["failure"], r.stderr[-1500:])
    received = {"plant": ("ForceCommand", "ControllerStatus"),
                "controller": ("SensorFrame", "PreviewFrame", "VehicleSpeed", "PlantStatus")}
    for node, messages in received.items():
        peer = m["link"]["controller" if node == "plant" else "plant"]["sent"]
        for message in messages:
            c = _counts(m, node, message)
            assert sent.get(message) and c["bad_mac"] > 0, (node, message, c, sent)
            assert c["accepted"] <= peer[message] and not c["invalid_by_errors"], (message, c)
    assert m["link_verdict"]["verdict"] == "disturbed by frames nobody injected"
    assert max(abs(v) for v in m["rig_vs_sim"].values()) < 0.05, m["rig_vs_sim"]
