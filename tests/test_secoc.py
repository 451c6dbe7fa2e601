"""The authenticated profile (SecOC style) of ForceCommand: a MAC over a freshness value that
only the key holders can make; forged and replayed commands never act, losses are bridged."""
import numpy as np
import pytest

from tests.helpers.spoof import spoof_command

from suspension_hil.can.codec import Codec, DecodeStatus
from suspension_hil.config import ConfigError
from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.scenario import resolve
from suspension_hil.sim.linked import lockstep, rows

pytestmark = pytest.mark.unit
KEY = bytes(range(16))


def command(codec, force=100.0):
    return codec.encode("ForceCommand", {"Force": force, "CmdMode": 2}).data


def test_commands_verify_across_losses_and_forged_or_replayed_ones_never_do():
    sender, receiver = Codec.from_file(SUSPENSION_DBC, KEY), Codec.from_file(SUSPENSION_DBC, KEY)
    forger = Codec.from_file(SUSPENSION_DBC)                 # the contract, without the key
    first = command(sender)
    assert receiver.decode(0x101, first).status is DecodeStatus.OK
    assert receiver.decode(0x101, first).status is DecodeStatus.BAD_MAC        # a replay
    for _ in range(40):                                      # 40 frames lost: bridged
        command(sender)
    assert receiver.decode(0x101, command(sender, 7.0)).values["Force"] == 7.0
    forger._by_name["ForceCommand"].counter = sender._by_name["ForceCommand"].counter
    forged = command(forger, 3000.0)                         # the right counter and CRC
    assert receiver.decode(0x101, forged).status is DecodeStatus.BAD_MAC
    assert receiver.decode(0x101, command(sender)).status is DecodeStatus.OK
    for _ in range(61):                                      # beyond 4 counter wraps: refused
        command(sender)
    assert receiver.decode(0x101, command(sender)).status is DecodeStatus.BAD_MAC
    # without a key the MAC bytes are 0 and nothing is checked (the default contract)
    plain = Codec.from_file(SUSPENSION_DBC)
    assert command(plain)[6:8] == b"\0\0" and plain.decode(0x101, forged).status is DecodeStatus.OK


def key_file(path, content):
    path.write_text(content)
    path.chmod(0o600)
    return path


@pytest.mark.parametrize("content, mode, why", [
    ("zz", 0o600, "not a readable hex key"), ("00" * 8, 0o600, "a key needs 16 or more"),
    (KEY.hex(), 0o644, "mode 0644: others may read it"),
    (KEY.hex(), 0o640, "mode 0640: others may read it")])
def test_a_bad_key_file_is_named_before_any_run(tmp_path, content, mode, why):
    key = key_file(tmp_path / "key.hex", content)
    key.chmod(mode)
    with pytest.raises(ConfigError, match=why) as err:
        resolve({"link": {"secoc_key_file": str(key)}})
    assert err.value.field == "link.secoc_key_file"
    with pytest.raises(ConfigError, match="not a readable hex key"):
        resolve({"link": {"secoc_key_file": str(tmp_path / "none.hex")}})


def test_with_a_key_a_counter_following_spoofer_never_acts_and_the_run_is_unchanged(tmp_path):
    key = key_file(tmp_path / "key.hex", KEY.hex())
    s = resolve({"run": {"duration_s": 1.2}, "plant": {"road": "iso8608:C"},
                 "controller": {"law": "lqr-comfort"}, "link": {"secoc_key_file": str(key)}})
    spoofer = Codec.from_file(SUSPENSION_DBC)

    def spoof(k, bus, plant, ctrl):         # from cycle 800, the next counter every cycle
        if k >= 800:
            spoof_command(spoofer, bus, plant, ctrl)
    plant, ctrl = lockstep(s, inject=spoof)
    clean, _ = lockstep(s)
    counts = plant.link.monitor("ForceCommand").counts
    # every spoof the plant read (all but the one sent after its last cycle) refused
    assert counts["bad_mac"] == counts["frames"] - counts["accepted"] == 399, counts
    assert counts["second_sender"] == 0, counts
    assert not plant.compromised and plant.events.fail_safe_engaged == 0
    np.testing.assert_array_equal(rows(plant)["force_used"], rows(clean)["force_used"])


def test_the_key_is_nowhere_in_a_run_folder(tmp_path):
    """The resolved scenario, metrics and report name the key file; the key's bytes appear in
    no file of the run folder, as hex or raw."""
    from suspension_hil.cli import main
    key = key_file(tmp_path / "key.hex", KEY.hex())
    out = tmp_path / "run"
    assert main(["sim", "--duration", "0.5", "--link", "--out", str(out), "--scenario",
                 str(key_file(tmp_path / "s.toml",
                              f'[link]\nsecoc_key_file = "{key}"\n'))]) == 0
    files = [p for p in out.rglob("*") if p.is_file()]
    assert files and str(key) in (out / "scenario.toml").read_text()
    for p in files:
        data = p.read_bytes()
        assert KEY.hex().encode() not in data.lower() and KEY not in data, p
