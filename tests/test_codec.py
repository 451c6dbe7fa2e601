import pytest
from e2e.crc import calculate_crc8
from hypothesis import given, settings, strategies as st

from suspension_hil.can import e2e
from suspension_hil.can.codec import Codec, DecodeStatus

from suspension_hil.dbc import SUSPENSION_DBC as DBC

pytestmark = pytest.mark.unit
CODEC = Codec.from_file(DBC)
CONTROL_FRAMES = ("SensorFrame", "ForceCommand")


def physical_signals(name):
    m = CODEC.message(name)
    return [s for s in m.signals if s.scale != 1 or s.is_signed]


# AUTOSAR SWS CRC Library, CRC8 (SAE J1850) check values.
AUTOSAR_CRC8 = [("00000000", 0x59), ("F20183", 0x37), ("0FAA0055", 0x79), ("00FF5511", 0xB8),
                ("332255AABBCCDDEEFF", 0xCB), ("926B55", 0x8C), ("FFFFFFFF", 0x74),
                ("313233343536373839", 0x4B)]


@pytest.mark.parametrize("hexdata, crc", AUTOSAR_CRC8)
def test_crc8_known_answers(hexdata, crc):
    assert calculate_crc8(bytes.fromhex(hexdata)) == crc


def test_contract_loads_strictly_with_cycle_times_and_protection():
    for m in CODEC.db.messages:
        assert m.cycle_time and m.cycle_time > 0, m.name
        assert m.length <= 8                     # classic CAN
    for name in CONTROL_FRAMES:
        assert CODEC.message(name).cycle_time == 1
    for m in CODEC.db.messages:                  # every frame, status frames too
        assert CODEC.protected(m.name), m.name


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_round_trip_within_one_quantization_step_and_clamped_beyond(data):
    for name in CONTROL_FRAMES:
        values, expected = {}, {}
        for s in physical_signals(name):
            wide = (s.maximum - s.minimum)
            v = data.draw(st.floats(s.minimum - wide, s.maximum + wide, allow_nan=False),
                          label=s.name)
            values[s.name] = v
            expected[s.name] = min(max(v, s.minimum), s.maximum)
        enc = CODEC.encode(name, values)
        dec = CODEC.decode(enc.frame_id, enc.data)
        assert dec.status is DecodeStatus.OK
        for s in physical_signals(name):
            assert abs(dec.values[s.name] - expected[s.name]) <= s.scale / 2 + 1e-12, s.name
            outside = not (s.minimum <= values[s.name] <= s.maximum)
            assert (s.name in enc.clamped) == outside, s.name


def test_every_single_bit_corruption_is_rejected():
    for name in CONTROL_FRAMES:
        enc = CODEC.encode(name, {s.name: 0.3 * s.maximum for s in physical_signals(name)})
        assert CODEC.decode(enc.frame_id, enc.data).status is DecodeStatus.OK
        for bit in range(8 * len(enc.data)):
            bad = bytearray(enc.data)
            bad[bit // 8] ^= 1 << (bit % 8)
            assert CODEC.decode(enc.frame_id, bytes(bad)).status is DecodeStatus.BAD_CRC, (name, bit)


def test_every_double_bit_corruption_is_rejected_but_not_every_triple():
    """CRC8 SAE J1850 has Hamming distance 3 at this frame length: all 1- and 2-bit errors
    are caught, about 0.5 % of 3-bit errors are not. The README says so."""
    import itertools
    enc = CODEC.encode("SensorFrame", {"BodyAcc": 1.0, "SuspTravel": -0.01})

    def passes(bits):
        bad = bytearray(enc.data)
        for bit in bits:
            bad[bit // 8] ^= 1 << (bit % 8)
        return e2e.check(bytes(bad), enc.frame_id)
    assert not any(passes(b) for b in itertools.combinations(range(64), 2))
    missed = sum(passes(b) for b in itertools.combinations(range(64), 3))
    assert 0 < missed / 41664 < 0.01


def test_e2e_uses_data_id_mode_both():
    from e2e import p01
    data = bytearray(bytes.fromhex("00 05 11 22 33 44 55 66"))
    explicit = bytearray(data)
    e2e.protect(data, 0x101, 5)
    p01.e2e_p01_protect(explicit, 0x101, data_id_mode=p01.E2E_P01_DATAID_BOTH,
                        increment_counter=False)
    assert data == explicit and e2e.check(bytes(data), 0x101)


def test_frame_on_another_id_fails_its_check():
    enc = CODEC.encode("SensorFrame", {"BodyAcc": 1.0})
    assert CODEC.decode(CODEC.message("ForceCommand").frame_id, enc.data).status is DecodeStatus.BAD_CRC


def test_counters_run_0_to_14_and_gaps_are_measured():
    codec = Codec.from_file(DBC)
    frames = [codec.encode("SensorFrame", {}) for _ in range(32)]
    counters = [CODEC.decode(e.frame_id, e.data).counter for e in frames]
    assert counters[:16] == list(range(15)) + [0]
    assert [e.counter for e in frames] == counters          # what the sender is told it sent
    assert all(codec.protected(m.name) for m in codec.db.messages)   # status frames too
    assert e2e.counter_gap(14, 0) == 1 and e2e.counter_gap(3, 3) == 0
    assert e2e.counter_gap(3, 6) == 3


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8))
def test_malformed_input_never_raises(frame_id, payload):
    d = CODEC.decode(frame_id, payload)
    if frame_id not in {m.frame_id for m in CODEC.db.messages}:
        assert d.status is DecodeStatus.UNKNOWN_ID
    elif len(payload) != 8:
        assert d.status is DecodeStatus.BAD_LENGTH
    else:
        assert d.status in (DecodeStatus.OK, DecodeStatus.BAD_CRC)


def test_nan_is_sent_as_zero_and_flagged():
    enc = CODEC.encode("ForceCommand", {"Force": float("nan")})
    assert "Force" in enc.clamped
    assert CODEC.decode(enc.frame_id, enc.data).values["Force"] == 0.0


def _signal_values(message):
    """A Hypothesis strategy of physical values for every signal of a cantools message, within
    its DBC range."""
    fields = {}
    for s in message.signals:
        lo = s.minimum if s.minimum is not None else s.conversion.raw_to_scaled(
            -(1 << (s.length - 1)) if s.is_signed else 0)
        hi = s.maximum if s.maximum is not None else s.conversion.raw_to_scaled(
            (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1)
        fields[s.name] = (st.integers(int(lo), int(hi)) if s.scale == 1 and s.offset == 0
                          else st.floats(lo, hi, allow_nan=False))
    return st.fixed_dictionaries(fields)


@pytest.mark.parametrize("name", [m.name for m in CODEC.db.messages])
def test_the_fast_layout_packs_and_unpacks_exactly_as_cantools(name):
    from suspension_hil.can.layout import Layout
    msg = CODEC.message(name)
    layout = Layout.of(msg)
    assert layout is not None, f"{name} left to cantools"

    @settings(max_examples=400, deadline=None)
    @given(_signal_values(msg), st.binary(min_size=msg.length, max_size=msg.length))
    def same(values, payload):
        assert bytes(layout.encode(values)) == msg.encode(values, scaling=True, strict=False)
        assert layout.decode(payload) == msg.decode(payload, decode_choices=False, scaling=True)
    same()


def test_the_layout_follows_the_dbc_file(tmp_path):
    """Move and rescale signals in a copy of the contract: the codec's bytes follow the file."""
    from suspension_hil.can.layout import Layout
    text = DBC.read_text()
    changed = (text.replace("SG_ BodyAcc : 16|16@1- (0.002,0) [-65.536|65.534]",
                            "SG_ BodyAcc : 48|16@1- (0.004,0.5) [-130.572|131.568]")
                   .replace("SG_ TyreDefl : 48|16@1- (5E-06,0) [-0.16384|0.163835]",
                            "SG_ TyreDefl : 16|12@1- (1E-04,0) [-0.2048|0.2047]"))
    assert changed != text
    path = tmp_path / "changed.dbc"
    path.write_text(changed)
    codec = Codec.from_file(path)
    msg = codec.message("SensorFrame")
    assert Layout.of(msg).fields != Layout.of(CODEC.message("SensorFrame")).fields
    values = {"BodyAcc": 12.3, "SuspTravel": -0.0123, "TyreDefl": 0.0456, "SensorClipFlags": 5}
    enc = codec.encode("SensorFrame", values)
    raw = bytearray(msg.encode({**values, "SensorCRC": 0, "SensorCounter": 0}, strict=False))
    e2e.protect(raw, msg.frame_id, 0)
    assert enc.data == bytes(raw)
    back = codec.decode(enc.frame_id, enc.data).values
    assert back == msg.decode(enc.data, decode_choices=False)
    assert back["BodyAcc"] == pytest.approx(12.3, abs=0.002)


_ODD_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 291 Odd: 8 A
 SG_ Wide : 0|8@1+ (1,0) [0|1000] "" B
 SG_ Absent : 8|12@1- (0.1,0) [0|0] "" B
 SG_ Fine : 24|16@1+ (0.5,10) [10|20] "" B
BO_ 2147483939 OddExt: 8 A
 SG_ Other : 0|8@1+ (1,0) [0|255] "" B
"""


def test_a_value_beyond_the_bit_field_is_clamped_to_it_never_wrapped(tmp_path):
    """Where the DBC range is absent (Absent) or wider than the field can hold (Wide), the
    codec clamps to the field and says so; cantools itself refuses such a value."""
    import cantools
    path = tmp_path / "odd.dbc"
    path.write_text(_ODD_DBC)
    codec = Codec.from_file(path)
    enc = codec.encode("Odd", {"Wide": 700, "Absent": -1e6, "Fine": 15.5})
    assert set(enc.clamped) == {"Wide", "Absent"}
    back = codec.decode(0x123, enc.data).values
    assert back["Wide"] == 255 and back["Absent"] == pytest.approx(-204.8) and back["Fine"] == 15.5
    msg = cantools.database.load_file(str(path)).get_message_by_name("Odd")
    with pytest.raises(Exception):
        msg.encode({"Wide": 700, "Absent": 0, "Fine": 15.5}, strict=False)


def test_a_standard_and_an_extended_id_of_one_number_are_two_messages(tmp_path):
    path = tmp_path / "odd.dbc"
    path.write_text(_ODD_DBC)
    codec = Codec.from_file(path)
    assert codec.decode(0x123, bytes(8)).name == "Odd"
    assert codec.decode(0x123, bytes(8), extended=True).name == "OddExt"
    assert codec.decode(0x124, bytes(8), extended=True).status is DecodeStatus.UNKNOWN_ID


def test_value_tables_name_the_modes_laws_and_flags_and_match_the_code():
    """VAL_ tables: cantools (and `cantools decode` of a candump log) shows names; they are
    the code's own (Mode, LAWS, the plugin index), and the codec keeps its fast path."""
    import cantools
    from controller_rt.controller import LAWS
    from controller_rt.node import PLUGIN_LAW_INDEX
    from suspension_hil.runtime.lifecycle import Mode
    db = cantools.database.load_file(str(DBC))
    law = db.get_message_by_name("ForceCommand").get_signal_by_name("CmdLaw").choices
    assert {int(k): str(v) for k, v in law.items()} == {**dict(enumerate(LAWS)),
                                                        PLUGIN_LAW_INDEX: "plugin"}
    for message, signal in (("ForceCommand", "CmdMode"), ("PlantStatus", "PlantMode"),
                            ("ControllerStatus", "CtrlMode")):
        choices = db.get_message_by_name(message).get_signal_by_name(signal).choices
        assert {int(k): str(v) for k, v in choices.items()} == {m.value: m.name.lower()
                                                                for m in Mode}, signal
    codec = Codec.from_file(DBC)
    assert all(codec._by_name[m.name].layout is not None for m in db.messages)
    enc = codec.encode("ForceCommand", {"CmdEchoCounter": 3, "Force": 12.4,
                                        "CmdMode": int(Mode.DEGRADED), "CmdFlags": 0,
                                        "CmdLaw": LAWS.index("skyhook")})
    named = db.decode_message(enc.frame_id, enc.data)
    assert (str(named["CmdMode"]), str(named["CmdLaw"])) == ("degraded", "skyhook")
    d = codec.decode(enc.frame_id, enc.data)           # the codec: numbers, as before
    assert d.values["CmdMode"] == 3 and d.values["CmdLaw"] == 3 and type(d.values["CmdLaw"]) is int
