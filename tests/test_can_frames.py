"""DBC frames, E2E counter + CRC, quantisation and saturation (no bus)."""

import math
import random

import numpy as np
import pytest
from crccheck.crc import Crc8SaeJ1850
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.dbc_gen import generated_frames
from drivers.e2e import E2EReceiver, E2EStatus, crc8_sae_j1850, frame_crc
from drivers.frames import DBC_DIR, load_dbc, network_frame_ids
from plants.registry import PLANT_TYPES, generated_frame_index, plant_dbc, plant_frames
from rtctl.errors import ConfigError
from rtctl.rig.scenario import PlantSection, build_plant


def test_crc8_matches_the_catalogue_check_value_and_crccheck():
    assert crc8_sae_j1850(b"123456789") == 0x4B  # CRC-8/SAE-J1850 catalogue check value
    rng = random.Random(1)
    for n in range(0, 12):
        for _ in range(50):
            data = bytes(rng.randrange(256) for _ in range(n))
            assert crc8_sae_j1850(data) == Crc8SaeJ1850.calc(data)


def test_frame_crc_covers_data_id_and_payload_except_the_crc_byte():
    rng = random.Random(2)
    for _ in range(200):
        fid = rng.randrange(0x800)
        payload = bytearray(rng.randrange(256) for _ in range(8))
        crc_byte = rng.randrange(8)
        ref = Crc8SaeJ1850.calc(bytes([fid & 0xFF, fid >> 8]) + bytes(payload[:crc_byte] + payload[crc_byte + 1:]))
        assert frame_crc(fid, payload, crc_byte) == ref
        payload[crc_byte] ^= 0x5A  # the CRC byte itself is not covered
        assert frame_crc(fid, payload, crc_byte) == ref


def test_e2e_receiver_classifies_counter_sequences():
    r = E2EReceiver()
    seq = [(3, True), (4, True), (4, True), (7, True), (8, False), (8, True), (2, True), (9, True)]
    got = [r.check(c, ok, now_s=0.001 * i, timeout_s=1.0) for i, (c, ok) in enumerate(seq)]
    assert got == [
        (E2EStatus.INITIAL, 0), (E2EStatus.OK, 0), (E2EStatus.REPEATED, 0), (E2EStatus.OK_SOME_LOST, 2),
        (E2EStatus.BAD_CRC, 0), (E2EStatus.OK, 0), (E2EStatus.WRONG_SEQUENCE, 0), (E2EStatus.OK, 0),
    ]
    # a wrong-sequence frame does not move the reference: 9 follows 8
    # after a silence longer than the time-out any counter is accepted again
    # (and the counter difference 9 -> 12 still counts the 2 frames missing in the gap)
    assert r.check(12, True, now_s=5.0, timeout_s=1.0) == (E2EStatus.INITIAL, 2)
    # wrap-around 15 -> 0 is in sequence
    assert r.check(13, True, 5.001, 1.0)[0] is E2EStatus.OK
    r.check(14, True, 5.002, 1.0), r.check(15, True, 5.003, 1.0)
    assert r.check(0, True, 5.004, 1.0)[0] is E2EStatus.OK


def test_every_shipped_dbc_loads_with_unique_ids_and_e2e_fields():
    files = sorted(DBC_DIR.glob("*.dbc"))
    assert {p.name for p in files} >= {"clutch_ecu.dbc", "hydrostat_ecu.dbc", "dnmpc_agents.dbc"}
    ids = []
    for p in files:
        fs = load_dbc(p)
        for f in fs.frames:
            ids.append(f.frame_id)
            names = {s.name for s in f.message.signals}
            assert {"counter", "crc"} <= names, f.name
            assert f.frame_id <= 0x7FF
            if f.name != "RTCTL_LOCKSTEP":
                assert f.cycle_s is not None and f.cycle_s > 0, f.name
            for s in f.signals:
                assert s.minimum <= s.start_value <= s.maximum, s.name
                assert s.timeout_s > 0
    assert len(ids) == len(set(ids)) == len(network_frame_ids())


def test_dbcs_carry_the_agreed_signal_names():
    """SIGNALS.md: the clutch and hydrostat contracts are carried by their ECU frames."""
    clutch = load_dbc("clutch_ecu.dbc")
    assert set(clutch.signals) == {"clutch.i_cmd[A]", "clutch.bench_reset[1]", "clutch.load_scale[1]", "clutch.p[bar]",
                                   "clutch.w_in[rpm]", "clutch.w_out[rpm]", "clutch.torque[Nm]"}
    hydro = load_dbc("hydrostat_ecu.dbc")
    assert set(hydro.signals) == {"hydro.stroke1[%]", "hydro.stroke2[%]", "hydro.load1[Nm]", "hydro.load2[Nm]",
                                  "hydro.w1[rpm]", "hydro.w2[rpm]", "hydro.p_hp[bar]", "hydro.p_lp[bar]",
                                  "hydro.load1_meas[Nm]", "hydro.load2_meas[Nm]"}
    # rate-monotonic priorities: the 1 ms clutch frames win arbitration over everything else
    assert max(f.frame_id for f in clutch.frames) < min(f.frame_id for f in hydro.frames)
    assert clutch.signal("clutch.i_cmd[A]").timeout_s == pytest.approx(2.5e-3)


@settings(max_examples=200, deadline=None)
@given(p=st.floats(-30, 30), w=st.floats(-4000, 4000), counter=st.integers(0, 15))
def test_quantisation_error_is_at_most_half_a_step_and_the_frame_round_trips(p, w, counter):
    fs = load_dbc("clutch_ecu.dbc")
    f = fs.by_name["CLUTCH_SENSORS"]
    payload, sat = fs.encode(f, {"clutch.p[bar]": p, "clutch.w_in[rpm]": w, "clutch.w_out[rpm]": -w}, counter)
    assert sat == 0 and len(payload) == 8
    values, c, crc_ok = fs.decode(f, payload)
    assert crc_ok and c == counter
    assert abs(values["clutch.p[bar]"] - p) <= 0.0005 + 1e-12
    assert abs(values["clutch.w_in[rpm]"] - w) <= 0.0625 + 1e-9
    assert fs.quantise(f, {"clutch.p[bar]": p}) ["clutch.p[bar]"] == values["clutch.p[bar]"]


def test_out_of_range_values_saturate_instead_of_wrapping_and_are_counted():
    fs = load_dbc("clutch_ecu.dbc")
    f = fs.by_name["CLUTCH_CMD"]
    payload, sat = fs.encode(f, {"clutch.i_cmd[A]": 1.7, "clutch.bench_reset[1]": -3.0}, 0)
    values, _, _ = fs.decode(f, payload)
    assert sat == 2 and values["clutch.i_cmd[A]"] == pytest.approx(0.8) and values["clutch.bench_reset[1]"] == 0.0
    payload, sat = fs.encode(f, {"clutch.i_cmd[A]": math.nan}, 0)
    assert sat == 1 and fs.decode(f, payload)[0]["clutch.i_cmd[A]"] == 0.0  # start value


def test_every_single_bit_error_is_detected_by_the_crc():
    fs = load_dbc("hydrostat_ecu.dbc")
    f = fs.by_name["HYDRO_SPEEDS"]
    payload, _ = fs.encode(f, {"hydro.w1[rpm]": 1234.5, "hydro.w2[rpm]": -321.25}, 9)
    for bit in range(8 * len(payload)):
        bad = bytearray(payload)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert not fs.decode(f, bad)[2], bit
    assert fs.decode(f, payload[:5])[1] == -1  # wrong length


def test_every_registered_plant_has_ecu_frames_carrying_all_its_inputs():
    for model in sorted(PLANT_TYPES):
        plant = build_plant(PlantSection(name="p", model=model, period_ms=10.0))
        fs = plant_frames(model, plant.inputs, plant.outputs, 0.01)
        assert set(plant.inputs) <= set(fs.signals), model
        if not plant_dbc(model):  # generated float32 frames: exact float32 round trip
            f = fs.by_signal[plant.outputs[0]]
            v = 0.123456789
            assert fs.quantise(f, {plant.outputs[0]: v})[plant.outputs[0]] == float(np.float32(v))


def test_generated_frames_need_a_whole_millisecond_period_and_dbc_units_must_match():
    with pytest.raises(ConfigError, match="whole-millisecond"):
        generated_frames("car_on_hill", ("car.u[N]",), ("car.y[m]",), 0.0005, generated_frame_index("car_on_hill"))
    text = (DBC_DIR / "msd_ecu.dbc").read_text().replace('"msd.y[mm]"', '"msd.y[m]"')
    import cantools

    from drivers.frames import _frame_from_message

    db = cantools.database.load_string(text, database_format="dbc")
    with pytest.raises(ConfigError, match="unit 'mm' but carries 'msd.y\\[m\\]'"):
        [_frame_from_message(m, "x.dbc") for m in db.messages]


def test_a_frame_cycle_must_be_a_whole_number_of_periods():
    fs = load_dbc("clutch_ecu.dbc")
    assert fs.by_name["CLUTCH_TORQUE"].cycle_steps(1e-3) == 10
    with pytest.raises(ConfigError, match="not a whole multiple"):
        fs.by_name["CLUTCH_SENSORS"].cycle_steps(2e-3)


def test_the_dnmpc_exchange_frames_carry_the_agent_messages():
    """Contract with rtctl.apps.hydrostat.tasks: agents dnmpc1/dnmpc2 with Nu <= 2."""
    from rtctl.apps.hydrostat.tasks import message_signals

    fs = load_dbc("dnmpc_agents.dbc")
    for agent in ("dnmpc1", "dnmpc2"):
        m = message_signals(agent, 2)
        want = {*m["U"], m["n"], m["yhat"], m["theta"], m["seq"]}
        assert want <= set(fs.signals), want - set(fs.signals)
        seq = fs.signal(m["seq"])
        assert seq.maximum >= 2**20 - 1  # 29 h of 100 ms samples before the index wraps
    assert {"hydro.w1_ref[rpm]", "hydro.w2_ref[rpm]"} <= set(fs.signals)
