"""SecOC on every frame (suspension_hil.can.secoc): AES-128-CMAC against RFC 4493's vectors,
secured PDUs across every freshness wrap, losses bridged, forged, replayed and other rigs'
frames refused, freshness stores that survive a restart and refuse to be lost, key files per
message and per node, and a lockstep run that a key leaves unchanged."""
import json

import can
import numpy as np
import pytest

from tests.helpers.spoof import spoof_command

from suspension_hil.can.codec import Codec, DecodeStatus
from suspension_hil.can.monitor import Receiver
from suspension_hil.can.secoc import (SECURED_BYTES, FreshnessStore, SecOC, aes_cmac,
                                      init_stores, load_keys)
from suspension_hil.config import ConfigError
from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.scenario import resolve
from suspension_hil.sim.linked import lockstep, rows

pytestmark = pytest.mark.unit
KEY = bytes(range(16))
RFC4493_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
RFC4493_M = bytes.fromhex("6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e51"
                          "30c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710")


@pytest.mark.parametrize("length, mac", [
    (0, "bb1d6929e95937287fa37d129b756746"), (16, "070a16b46b4d4144f79bdd9dd04a287c"),
    (40, "dfa66747de9ae63030ca32611497c827"), (64, "51f0bebf7e3b9d92fc49741779363cfe")])
def test_aes_cmac_gives_rfc_4493s_test_vectors(length, mac):
    assert aes_cmac(RFC4493_KEY, RFC4493_M[:length]).hex() == mac


def key_file(path, content=KEY.hex()):
    path.write_text(content)
    path.chmod(0o600)
    return path


@pytest.fixture
def keyed(tmp_path):
    """A key file with both nodes' freshness stores made, as `hil secoc init` makes them."""
    key = key_file(tmp_path / "key.hex")
    init_stores(load_keys(str(key)), tmp_path / "stores")
    return key, tmp_path / "stores"


def codec_of(key, stores, node):
    codec = Codec.from_file(SUSPENSION_DBC)
    return codec.secure(SecOC.open(load_keys(str(key)), stores, node, codec.db))


def command(codec, force=100.0):
    return codec.encode("ForceCommand", {"Force": force, "CmdMode": 2}).data


def test_every_frame_is_a_16_byte_secured_pdu_and_its_authentic_part_is_the_contracts(keyed):
    ctrl, plant = codec_of(*keyed, "CONTROLLER"), codec_of(*keyed, "PLANT")
    plain = Codec.from_file(SUSPENSION_DBC)
    for node, name, values in ((plant, "SensorFrame", {"BodyAcc": 1.5}),
                               (plant, "PlantStatus", {"PlantMode": 2}),
                               (plant, "PreviewFrame", {"PreviewValid": 1}),
                               (plant, "VehicleSpeed", {"VehicleSpeed": 50.0}),
                               (ctrl, "ForceCommand", {"Force": 10.0}),
                               (ctrl, "ControllerStatus", {"CtrlMode": 2})):
        secured = node.encode(name, values).data
        assert len(secured) == SECURED_BYTES
        assert secured[:8] == plain.encode(name, values).data      # counters move in step
        peer = ctrl if node is plant else plant
        got = peer.decode(plain.message(name).frame_id, secured)
        assert got.status is DecodeStatus.OK and got.data == secured[:8], name
    # an observer (the launcher, reports) reads the authentic part unverified; a node with no
    # key refuses the length, and a node with a key refuses a frame with no MAC
    watcher = Codec.from_file(SUSPENSION_DBC, observer=True)
    sensor = plant.encode("SensorFrame", {"BodyAcc": 2.0}).data
    assert watcher.decode(0x100, sensor).values["BodyAcc"] == 2.0
    assert plain.decode(0x100, sensor).status is DecodeStatus.BAD_LENGTH
    assert ctrl.decode(0x100, plain.encode("SensorFrame", {}).data).status is DecodeStatus.BAD_MAC


def test_freshness_crosses_every_wrap_and_losses_are_bridged(keyed):
    """The E2E counter wraps every 15 frames, the frame's count every 65 536 and its trip every
    65 536 runs; the receiver rebuilds the full value across each, and across lost frames."""
    key, stores = keyed
    ring = load_keys(str(key))
    for node in ("CONTROLLER", "PLANT"):     # the controller's trip about to wrap its low bits
        FreshnessStore(ring, stores, node)._update(lambda b: b.update(trip=0xFFFE))
    FreshnessStore(ring, stores, "PLANT")._update(lambda b: b["peers"].update(CONTROLLER=0xFFFE))
    sender, receiver = codec_of(key, stores, "CONTROLLER"), codec_of(key, stores, "PLANT")
    assert sender.secoc.trip == 0xFFFF
    assert receiver.decode(0x101, command(sender)).status is DecodeStatus.OK
    sender, receiver = codec_of(key, stores, "CONTROLLER"), codec_of(key, stores, "PLANT")
    assert sender.secoc.trip == 0x10000 and command(sender)[8:10] == b"\0\0"   # low bits wrap
    assert receiver.decode(0x101, command(sender)).status is DecodeStatus.OK
    assert receiver.secoc.locked == {"CONTROLLER": 0x10000}
    sender.secoc._sent[0x101] = 0xFFF0                        # the count about to wrap
    for k in range(40):
        frame = command(sender, float(k))
        got = receiver.decode(0x101, frame)
        assert got.status is DecodeStatus.OK and got.values["Force"] == k, k
    assert receiver.secoc._accepted[0x101] == 0xFFF0 + 39
    for _ in range(60_000):                                   # 60 000 frames lost: bridged
        command(sender)
    assert receiver.decode(0x101, command(sender, 7.0)).values["Force"] == 7.0


def test_forged_replayed_and_unsecured_frames_never_verify(keyed, tmp_path):
    sender, receiver = codec_of(*keyed, "CONTROLLER"), codec_of(*keyed, "PLANT")
    first = command(sender)
    assert receiver.decode(0x101, first).status is DecodeStatus.OK
    assert receiver.decode(0x101, first).status is DecodeStatus.NOT_FRESH     # a replay
    later = [command(sender) for _ in range(20)]
    assert receiver.decode(0x101, later[-1]).status is DecodeStatus.OK
    assert receiver.decode(0x101, later[3]).status is DecodeStatus.NOT_FRESH  # older: spent
    other_key = key_file(tmp_path / "other.hex", bytes(range(1, 17)).hex())
    (tmp_path / "other").mkdir()
    init_stores(load_keys(str(other_key)), tmp_path / "other")
    forger = codec_of(other_key, tmp_path / "other", "CONTROLLER")
    forger._by_name["ForceCommand"].counter = sender._by_name["ForceCommand"].counter
    forger.secoc._sent[0x101], forger.secoc.trip = sender.secoc._sent[0x101], sender.secoc.trip
    forged = command(forger, 3000.0)            # the right counter, CRC, trip and count
    assert receiver.decode(0x101, forged).status is DecodeStatus.BAD_MAC
    genuine = command(sender)
    assert genuine[1] == forged[1] and genuine[8:12] == forged[8:12]   # only the MAC differs
    assert receiver.decode(0x101, genuine).status is DecodeStatus.OK
    flipped = bytearray(command(sender))
    flipped[15] ^= 1
    assert receiver.decode(0x101, bytes(flipped)).status is DecodeStatus.BAD_MAC
    assert receiver.decode(0x101, command(sender)).status is DecodeStatus.OK  # flipped bridged


def test_an_earlier_runs_frames_are_never_fresh_again_and_another_rigs_are_named(keyed):
    key, stores = keyed
    sender, receiver = codec_of(key, stores, "CONTROLLER"), codec_of(key, stores, "PLANT")
    recorded = [command(sender, float(k)) for k in range(30)]
    for frame in recorded:
        assert receiver.decode(0x101, frame).status is DecodeStatus.OK
    # the next run: both nodes restart; the recording replays before and after the genuine
    sender, receiver = codec_of(key, stores, "CONTROLLER"), codec_of(key, stores, "PLANT")
    assert receiver.decode(0x101, recorded[0]).status is DecodeStatus.NOT_FRESH   # not locked
    assert receiver.decode(0x101, command(sender)).status is DecodeStatus.OK
    assert all(receiver.decode(0x101, f).status is DecodeStatus.NOT_FRESH for f in recorded)
    # a second rig with the same key and store: its trip is later, its frames another rig's
    rival = codec_of(key, stores, "CONTROLLER")
    assert rival.secoc.trip > sender.secoc.trip
    assert receiver.decode(0x101, command(rival)).status is DecodeStatus.OTHER_RIG
    assert receiver.decode(0x101, command(sender)).status is DecodeStatus.OK
    monitor = Receiver(receiver, {"ForceCommand": 0.001}).monitors["ForceCommand"]
    monitor.on_frame(receiver.decode(0x101, command(rival)), b"", 0.0)
    assert monitor.foreign == 1 and monitor.foreign_word == "another rig's frames"
    # what the stores hold: each node's trip, and the trip it locked on per peer
    plant_store = json.loads((stores / f"{load_keys(str(key)).key_id}.PLANT.json").read_text())
    assert plant_store["trip"] == 2 and plant_store["peers"] == {"CONTROLLER": 2}
    assert KEY.hex() not in json.dumps(plant_store)


def test_a_lost_or_corrupt_freshness_store_stops_the_run_before_it_starts(keyed, tmp_path):
    key, stores = keyed
    ring = load_keys(str(key))
    data = {"link": {"secoc_key_file": str(key), "secoc_store_dir": str(stores)}}
    resolve(data).link.check_stores()
    codec_of(key, stores, "PLANT")                                  # a run: trip 1
    path = stores / f"{ring.key_id}.PLANT.json"
    body = json.loads(path.read_text())
    path.write_text(json.dumps({**body, "trip": 0}))                # a reset to zero, by hand
    with pytest.raises(ConfigError, match="fail their CMAC") as err:
        resolve(data).link.check_stores()
    assert err.value.field == "link.secoc_store_dir" and str(path) in str(err.value)
    path.write_text("{not json")
    with pytest.raises(ConfigError, match="corrupt freshness store"):
        codec_of(key, stores, "PLANT")
    path.unlink()
    with pytest.raises(ConfigError, match="lost, or never made.*make a new key"):
        resolve(data).link.check_stores(["PLANT"])
    with pytest.raises(ConfigError, match="a freshness store exists"):
        init_stores(ring, stores)                                   # never over one


def test_keys_per_message_and_per_node_as_the_key_file_says(tmp_path):
    plant_key, command_key = bytes(range(16, 32)), bytes(range(32, 48))
    key = key_file(tmp_path / "keys.toml", f'[keys]\ndefault = "{KEY.hex()}"\n'
                                           f'PLANT = "{plant_key.hex()}"\n'
                                           f'ForceCommand = "{command_key.hex()}"\n')
    ring = load_keys(str(key))
    assert ring.key_for("SensorFrame", "PLANT") == plant_key
    assert ring.key_for("ForceCommand", "CONTROLLER") == command_key
    assert ring.key_for("ControllerStatus", "CONTROLLER") == KEY
    init_stores(ring, tmp_path / "s")
    sender, receiver = codec_of(key, tmp_path / "s", "CONTROLLER"), codec_of(key, tmp_path / "s",
                                                                           "PLANT")
    assert receiver.decode(0x101, command(sender)).status is DecodeStatus.OK
    status = sender.encode("ControllerStatus", {"CtrlMode": 2}).data
    assert receiver.decode(0x201, status).status is DecodeStatus.OK
    # a key file that leaves a message without a key, or names what the contract has not
    for text, why in ((f'[keys]\nPLANT = "{KEY.hex()}"\n', "no key for ForceCommand"),
                      (f'[keys]\ndefault = "{KEY.hex()}"\nBRAKE = "{KEY.hex()}"\n',
                       "names 'BRAKE'"),
                      (f'[keys]\ndefault = "{KEY.hex()[:30]}"\n', "keys.default: 15 bytes")):
        with pytest.raises(ConfigError, match=why) as err:
            resolve({"link": {"secoc_key_file": str(key_file(tmp_path / "k.toml", text))}})
        assert err.value.field == "link.secoc_key_file" and KEY.hex() not in str(err.value)


@pytest.mark.parametrize("content, mode, why", [
    ("zz", 0o600, "not a hex key"), ("00" * 8, 0o600, "an AES-128 key has 16"),
    (KEY.hex(), 0o644, "mode 0644: others may read it"),
    (KEY.hex(), 0o640, "mode 0640: others may read it")])
def test_a_bad_key_file_is_named_before_any_run(tmp_path, content, mode, why):
    key = key_file(tmp_path / "key.hex", content)
    key.chmod(mode)
    with pytest.raises(ConfigError, match=why) as err:
        resolve({"link": {"secoc_key_file": str(key)}})
    assert err.value.field == "link.secoc_key_file"
    with pytest.raises(ConfigError, match="cannot be read"):
        resolve({"link": {"secoc_key_file": str(tmp_path / "none.hex")}})


def keyed_scenario(keyed, duration=1.2):
    key, stores = keyed
    return resolve({"run": {"duration_s": duration}, "plant": {"road": "iso8608:C"},
                    "controller": {"law": "lqr-comfort"},
                    "link": {"secoc_key_file": str(key), "secoc_store_dir": str(stores)}})


def test_with_a_key_the_run_is_unchanged_and_a_counter_following_spoofer_never_acts(keyed):
    s = keyed_scenario(keyed)
    spoofer = Codec.from_file(SUSPENSION_DBC)                # the contract, without the key

    def spoof(k, bus, plant, ctrl):         # from cycle 800, the next counter every cycle
        if k >= 800:
            spoof_command(spoofer, bus, plant, ctrl)
    plant, ctrl = lockstep(s, inject=spoof)
    clean, _ = lockstep(resolve({"run": {"duration_s": 1.2}, "plant": {"road": "iso8608:C"},
                                 "controller": {"law": "lqr-comfort"}}))
    counts = plant.link.monitor("ForceCommand").counts
    # every spoof the plant read (all but the one sent after its last cycle) refused: it has
    # no MAC at all
    assert counts["bad_mac"] == counts["frames"] - counts["accepted"] == 399, counts
    assert counts["second_sender"] == 0, counts
    assert not plant.compromised and plant.events.fail_safe_engaged == 0
    np.testing.assert_array_equal(rows(plant)["force_used"], rows(clean)["force_used"])
    report = plant.link.report()["secoc"]
    assert report["trip"] >= 1 and report["peer_trips"] == {"CONTROLLER": report["trip"]}
    sensor = ctrl.link.monitor("SensorFrame").counts
    assert sensor["accepted"] == sensor["frames"] and sensor["bad_mac"] == 0


def test_a_second_rig_with_the_key_is_caught_on_every_message(keyed):
    """Another rig's plant on the same bus with the same key and store: its frames verify
    under its own, later trip; the controller takes none and holds its degraded state."""
    s = keyed_scenario(keyed, 0.6)
    rival = None

    def other_rig(k, bus, plant, ctrl):
        nonlocal rival
        if k == 300:
            rival = Codec.from_file(SUSPENSION_DBC).secure(
                SecOC.open(s.link.keys, s.link.store_dir, "PLANT", plant.link.codec.db))
        if rival is not None:
            enc = rival.encode("SensorFrame", {"BodyAcc": 30.0})
            bus.send(can.Message(arbitration_id=enc.frame_id, data=enc.data,
                                 is_extended_id=False, is_fd=True))
    plant, ctrl = lockstep(s, inject=other_rig)
    counts = ctrl.link.monitor("SensorFrame").counts
    assert counts["other_rig"] >= 290 and counts["accepted"] == counts["frames"] - counts["other_rig"], counts
    assert ctrl.compromised
    assert any("another rig's frames of SensorFrame" in e[1] for e in ctrl.events), \
        ctrl.events[-5:]


def test_the_key_is_nowhere_in_a_run_folder(keyed, tmp_path):
    """The resolved scenario, metrics and report name the key file; the key's bytes appear in
    no file of the run folder, as hex or raw."""
    from suspension_hil.cli import main
    key, stores = keyed
    out = tmp_path / "run"
    assert main(["sim", "--duration", "0.5", "--link", "--out", str(out), "--scenario",
                 str(key_file(tmp_path / "s.toml",
                              f'[link]\nsecoc_key_file = "{key}"\n'
                              f'secoc_store_dir = "{stores}"\n'))]) == 0
    files = [p for p in out.rglob("*") if p.is_file()]
    assert files and str(key) in (out / "scenario.toml").read_text()
    for p in files:
        data = p.read_bytes()
        assert KEY.hex().encode() not in data.lower() and KEY not in data, p


def test_hil_secoc_init_makes_a_key_only_its_owner_reads_and_both_stores(tmp_path, capsys):
    from suspension_hil.cli import main
    key = tmp_path / "new.key"
    assert main(["secoc", "init", str(key), "--store-dir", str(tmp_path / "st")]) == 0
    assert key.stat().st_mode & 0o777 == 0o600 and len(bytes.fromhex(key.read_text())) == 16
    ring = load_keys(str(key))
    assert sorted(p.name for p in (tmp_path / "st").glob("*.json")) == [
        f"{ring.key_id}.CONTROLLER.json", f"{ring.key_id}.PLANT.json"]
    assert key.read_text().strip() not in capsys.readouterr().out
    assert main(["secoc", "init", str(key), "--store-dir", str(tmp_path / "st")]) == 2
    assert "a freshness store exists" in capsys.readouterr().err


def test_a_store_that_cannot_keep_a_lock_refuses_the_frame_and_says_why(keyed, monkeypatch):
    """Inside the loop a store write that fails (a full disk, a lock the file system refuses)
    must not kill the node: the frame that would lock the trip is refused and the report says
    why; the next frame tries again."""
    sender, receiver = codec_of(*keyed, "CONTROLLER"), codec_of(*keyed, "PLANT")

    def broken(peer, trip):
        raise ConfigError("link.secoc_store_dir", "x", "the freshness store cannot be updated")
    monkeypatch.setattr(receiver.secoc.store, "lock_peer", broken)
    assert receiver.decode(0x101, command(sender)).status is DecodeStatus.BAD_MAC
    assert "cannot be updated" in receiver.secoc.report()["store_error"]
    monkeypatch.undo()
    assert receiver.decode(0x101, command(sender)).status is DecodeStatus.OK
