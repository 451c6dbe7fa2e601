import pytest

from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.can.busload import (CyclicFrame, bus_load, contract_frames, fd_frame_bits,
                                         frame_bits)
from suspension_hil.can.codec import Codec

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("dlc, extended, bits", [
    (8, False, 135), (0, False, 55), (1, False, 65),   # Davis et al. 2007: 55 + 10 n
    (8, True, 160), (0, True, 80),                      # 80 + 10 n with a 29-bit ID
])
def test_worst_case_frame_lengths_match_the_published_formula(dlc, extended, bits):
    assert frame_bits(dlc, extended) == bits


def test_dlc_beyond_classic_can_is_refused():
    with pytest.raises(ValueError, match="dlc = 9"):
        frame_bits(9)


def test_contract_load_at_500_kbit():
    load = bus_load(contract_frames(Codec.from_file(SUSPENSION_DBC)), 500_000)
    # two 8-byte frames at 1 kHz, the preview frame at 250 Hz, the speed at 100 Hz and two
    # status frames at 10 Hz, 135 bits each: at most 70 % with the preview and the speed
    assert load["bit_s"] == pytest.approx(135 * (2 * 1000 + 250 + 100 + 2 * 10))
    assert load["load"] == pytest.approx(0.6399) and load["load"] <= 0.70
    assert load["frames"]["VehicleSpeed"]["load"] == pytest.approx(0.027)
    assert load["frames"]["SensorFrame"]["load"] == pytest.approx(0.27)
    assert load["frames"]["PreviewFrame"]["load"] == pytest.approx(0.0675)


def test_rates_follow_the_control_rate_when_given():
    frames = contract_frames(Codec.from_file(SUSPENSION_DBC),
                             {"SensorFrame": 500.0, "ForceCommand": 500.0, "PreviewFrame": 0,
                              "VehicleSpeed": 0})
    assert bus_load(frames, 250_000)["load"] == pytest.approx(135 * 1020 / 250_000)
    assert bus_load([CyclicFrame("x", 8, 4000.0)], 500_000)["load"] > 1   # overloaded


@pytest.mark.parametrize("length, extended, phases", [
    # nominal: 17 arbitration bits (SOF, ID, RRS, IDE, FDF, res, BRS) + 4 stuff + 13 tail;
    # data: ESI + DLC + 8n, the dynamic stuff bits past arbitration, stuff count 4, CRC and
    # its fixed stuff bits (CRC17: 6; CRC21: 7)
    (16, False, (34, 5 + 128 + (149 // 4 - 4) + 4 + 17 + 6)),
    (64, False, (34, 5 + 512 + (533 // 4 - 4) + 4 + 21 + 7)),
    (8, True, (36 + 8 + 13, 5 + 64 + (104 // 4 - 8) + 4 + 17 + 6)),
])
def test_can_fd_frames_count_both_phases_with_worst_case_stuffing(length, extended, phases):
    assert fd_frame_bits(length, extended) == phases
    with pytest.raises(ValueError, match="length = 13"):
        fd_frame_bits(13)


def test_the_secured_contract_fits_500k_with_a_2m_data_phase_and_not_without():
    """SecOC's 16-byte CAN FD frames: 39 % of a 500 kbit/s bus with the data phase at 2 Mbit/s
    (the target is 70 %); without the bit-rate switch the same frames would overload it."""
    frames = contract_frames(Codec.from_file(SUSPENSION_DBC), secured=True)
    assert {f.dlc for f in frames} == {16} and all(f.fd for f in frames)
    load = bus_load(frames, 500_000, 2_000_000)
    per_frame_s = 34 / 500_000 + 193 / 2_000_000
    assert load["load"] == pytest.approx(per_frame_s * (2 * 1000 + 250 + 100 + 2 * 10))
    assert load["load"] <= 0.70 and load["frames"]["SensorFrame"]["us"] == pytest.approx(164.5)
    assert bus_load(frames, 500_000, None)["load"] > 1
