"""The precomputed frame codec (drivers.codec) against cantools, bit for bit.

Every frame of every DBC file in drivers/dbc/, the generated frames of every registered plant,
and a test DBC with the layouts the shipped files do not use (big-endian, float64, offsets,
integer scaling, choices, unaligned fields). Values are drawn by hypothesis: inside the range,
outside it (saturation, counted), NaN and +-inf (start value, counted), missing (start value),
the bounds themselves and rounding ties (k + 1/2) * scale.
"""

import math
import struct

import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.codec import FrameCodec
from drivers.frames import DBC_DIR, FrameSet, _frame_from_message, load_dbc
from plants.registry import PLANT_TYPES, plant_dbc, plant_frames
from rtctl.errors import ConfigError
from rtctl.rig.scenario import PlantSection, build_plant

_TEST_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 100 BIG: 8 A
 SG_ be16 : 7|16@0- (0.01,-3.5) [-300|300] "V" B
 SG_ be11 : 19|11@0+ (2,5) [5|4000] "V" B
 SG_ le5 : 34|5@1- (1,0) [-16|15] "1" B
 SG_ counter : 40|4@1+ (1,0) [0|15] "" B
 SG_ crc : 56|8@1+ (1,0) [0|255] "" B
BO_ 102 F64S: 8 A
 SG_ counter : 0|4@1+ (1,0) [0|15] "" B
 SG_ crc : 8|8@1+ (1,0) [0|255] "" B
 SG_ f : 16|32@1- (0.5,2) [-1e30|1e30] "m" B
 SG_ ch : 51|3@1+ (1,0) [0|7] "1" B
BO_ 103 BIGF: 6 A
 SG_ bf : 7|32@0- (1,0) [-1e30|1e30] "m" B
 SG_ counter : 35|4@0+ (1,0) [0|15] "" B
 SG_ crc : 40|8@1+ (1,0) [0|255] "" B
BA_DEF_ SG_ "rtctl_signal" STRING ;
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "rtctl_signal" "";
BA_DEF_DEF_ "GenMsgCycleTime" 10;
BA_ "rtctl_signal" SG_ 100 be16 "t.be16[V]";
BA_ "rtctl_signal" SG_ 100 be11 "t.be11[V]";
BA_ "rtctl_signal" SG_ 100 le5 "t.le5[1]";
BA_ "rtctl_signal" SG_ 102 f "t.f[m]";
BA_ "rtctl_signal" SG_ 102 ch "t.ch[1]";
BA_ "rtctl_signal" SG_ 103 bf "t.bf[m]";
VAL_ 102 ch 0 "off" 1 "on" ;
SIG_VALTYPE_ 102 f : 1;
SIG_VALTYPE_ 103 bf : 1;
"""


def _test_frames() -> FrameSet:
    db = cantools.database.load_string(_TEST_DBC, database_format="dbc", strict=True)
    return FrameSet([_frame_from_message(m, "<test>") for m in db.messages])


def _all_frames():
    out = []
    for p in sorted(DBC_DIR.glob("*.dbc")):
        out += [(f"{p.name}:{f.name}", f) for f in load_dbc(p).frames]
    for model in sorted(PLANT_TYPES):
        if plant_dbc(model):
            continue
        plant = build_plant(PlantSection(name="p", model=model, period_ms=10.0))
        out += [(f"gen:{model}:{f.name}", f) for f in plant_frames(model, plant.inputs, plant.outputs, 0.01).frames]
    out += [(f"test:{f.name}", f) for f in _test_frames().frames]
    return out


FRAMES = _all_frames()


def test_the_frame_list_covers_every_dbc_generated_frames_and_big_endian():
    names = [n for n, _ in FRAMES]
    for p in DBC_DIR.glob("*.dbc"):
        assert any(n.startswith(p.name + ":") for n in names), p.name
    assert any(n.startswith("gen:") for n in names)
    assert any(f.codec.fields and any(x.big_endian for x in f.codec.fields) for _, f in FRAMES)
    assert any(x.kind == "linear_int" for _, f in FRAMES for x in f.codec.fields)


def _bits(values: dict) -> list:
    """Values as (name, type, IEEE bits): 0.0 and -0.0 differ. A NaN is only "NaN": a float32
    NaN received in a payload widens to a float64 NaN whose payload bits differ between
    bitstruct (cantools) and struct (the codec); both are NaN, which is all a receiver sees."""
    return [(k, type(v), b"nan" if math.isnan(v) else struct.pack("<d", v)) for k, v in values.items()]


def _value(sig):
    lo, hi, scale = sig.minimum, sig.maximum, abs(sig.scale) or 1.0
    span = hi - lo if math.isfinite(hi - lo) else 1e30
    inside = st.floats(lo, hi, allow_nan=False)
    outside = st.one_of(
        st.floats(max_value=lo, allow_nan=False, allow_infinity=False).filter(lambda v: v < lo),
        st.floats(min_value=hi, allow_nan=False, allow_infinity=False).filter(lambda v: v > hi),
        st.floats(lo - span, lo, exclude_max=True, allow_nan=False) if math.isfinite(lo - span) else st.just(-math.inf),
        st.floats(hi, hi + span, exclude_min=True, allow_nan=False) if math.isfinite(hi + span) else st.just(math.inf),
    )
    k = st.integers(-(1 << 24), 1 << 24)
    ties = k.map(lambda n: (n + 0.5) * scale + sig.offset).filter(lambda v: lo <= v <= hi)
    exact = k.map(lambda n: n * scale + sig.offset)
    special = st.sampled_from([math.nan, -math.nan, math.inf, -math.inf, lo, hi, 0.0, -0.0, sig.start_value])
    ints = st.integers(int(max(lo, -(1 << 40))) - 3, int(min(hi, 1 << 40)) + 3)
    return st.one_of(inside, outside, ties, exact, special, ints)


@st.composite
def _values(draw, frame):
    out = {}
    for s in frame.signals:
        if draw(st.integers(0, 9)) == 0:
            continue  # missing: the start value, not counted
        out[s.name] = draw(_value(s))
    return out


@pytest.mark.parametrize("name,frame", FRAMES, ids=[n for n, _ in FRAMES])
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(data=st.data(), counter=st.integers(0, 255))
def test_codec_equals_cantools_bit_for_bit(name, frame, data, counter):
    values = data.draw(_values(frame))
    payload, sat = FrameSet.encode(frame, values, counter)
    ref_payload, ref_sat = FrameSet.encode_reference(frame, values, counter)
    assert type(payload) is bytearray and bytes(payload) == bytes(ref_payload)
    assert sat == ref_sat
    got, ref = FrameSet.decode(frame, payload), FrameSet.decode_reference(frame, payload)
    assert _bits(got[0]) == _bits(ref[0]) and got[1:] == ref[1:] == (counter & 0xF, True)
    # any received payload, corrupt ones included, decodes the same (values, counter, crc verdict)
    raw = data.draw(st.binary(min_size=frame.dlc, max_size=frame.dlc))
    got, ref = FrameSet.decode(frame, raw), FrameSet.decode_reference(frame, raw)
    assert _bits(got[0]) == _bits(ref[0]) and got[1:] == ref[1:]
    again = FrameSet.decode(frame, bytearray(raw))  # python-can hands over a bytearray
    assert _bits(again[0]) == _bits(got[0]) and again[1:] == got[1:]
    short = raw[: data.draw(st.integers(0, frame.dlc - 1))]
    assert FrameSet.decode(frame, short) == FrameSet.decode_reference(frame, short) == ({}, -1, False)


def test_saturation_and_nan_are_counted_as_before():
    fs = load_dbc("clutch_ecu.dbc")
    f = fs.by_name["CLUTCH_CMD"]
    payload, sat = fs.encode(f, {"clutch.i_cmd[A]": math.nan, "clutch.bench_reset[1]": 7.0}, 3)
    values, counter, ok = fs.decode(f, payload)
    assert (sat, counter, ok) == (2, 3, True)
    assert values == {"clutch.i_cmd[A]": 0.0, "clutch.bench_reset[1]": 1.0, "clutch.load_scale[1]": 1.0}
    payload, sat = fs.encode(f, {}, 0)  # missing signals: start values, not counted
    assert sat == 0 and fs.decode(f, payload)[0] == {"clutch.i_cmd[A]": 0.0, "clutch.bench_reset[1]": 0.0,
                                                     "clutch.load_scale[1]": 1.0}
    payload[0] ^= 1
    assert fs.decode(f, payload)[2] is False


def test_multiplexed_frames_are_refused_at_load():
    text = _TEST_DBC.replace(' SG_ le5 : 34|5@1- (1,0) [-16|15] "1" B', ' SG_ le5 M : 34|5@1- (1,0) [-16|15] "1" B')
    text = text.replace(' SG_ be11 : ', ' SG_ be11 m1 : ')
    db = cantools.database.load_string(text, database_format="dbc", strict=False)
    msg = db.get_message_by_name("BIG")
    assert msg.is_multiplexed()
    with pytest.raises(ConfigError, match="multiplexed"):
        FrameCodec(msg, msg.frame_id, msg.length, 7, ())


def test_frames_pickle_with_their_codec():
    import pickle

    fs = load_dbc("clutch_ecu.dbc")
    f = fs.by_name["CLUTCH_SENSORS"]
    g = pickle.loads(pickle.dumps(f))
    values = {"clutch.p[bar]": 4.321, "clutch.w_in[rpm]": 812.5, "clutch.w_out[rpm]": -99999.0}
    assert g.codec is not f.codec and g.codec.source == f.codec.source
    assert FrameSet.encode(g, values, 9) == FrameSet.encode(f, values, 9) == FrameSet.encode_reference(f, values, 9)
